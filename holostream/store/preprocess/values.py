"""Value stages: the NaN/Inf check, the rescale to physical units, window clipping and
the output dtype cast."""

from __future__ import annotations

import math

import numpy as np

from holostream.errors import InputError, ParameterError
from holostream.store.preprocess.base import Stage, derive_provenance, input_name, work_dtype
from holostream.store.source import PlaneSource

# ---------------------------------------------------------------- kernels


def replace_nonfinite(plane: np.ndarray, value: float) -> np.ndarray:
    """``plane`` with every NaN, +Inf and -Inf set to ``value`` (in place when possible)."""
    bad = ~np.isfinite(plane)
    if bad.any():
        plane = np.array(plane, copy=True) if not plane.flags.writeable else plane
        plane[bad] = value
    return plane


def cast_plane(plane: np.ndarray, dtype: np.dtype | str) -> np.ndarray:
    """Convert to ``dtype``: integer output is rounded half to even and clipped to the
    dtype's range; float output is a plain conversion."""
    dt = np.dtype(dtype)
    if plane.dtype == dt:
        return plane
    if dt.kind in "iu":
        info = np.iinfo(dt)
        if plane.dtype.kind in "iu":  # bounds representable in both dtypes: no overflow
            src = np.iinfo(plane.dtype)
            return np.clip(plane, max(info.min, src.min), min(info.max, src.max)).astype(dt)
        out = np.rint(plane)
        np.clip(out, info.min, info.max, out=out)
        return out.astype(dt)
    return plane.astype(dt)


def clip_plane(plane: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """``plane`` clipped to ``[lo, hi]``, keeping its dtype when the bounds fit it."""
    if plane.dtype.kind in "iu":
        info = np.iinfo(plane.dtype)
        if float(lo).is_integer() and float(hi).is_integer():
            ilo = int(min(max(lo, info.min), info.max))
            ihi = int(min(max(hi, info.min), info.max))
            return np.clip(plane, ilo, ihi)
        plane = plane.astype(work_dtype(plane.dtype))
    return np.clip(plane, plane.dtype.type(lo), plane.dtype.type(hi))


def check_fill_value(value: float, dtype: np.dtype | str | None,
                     where: str | None = None, option: str = "nan_to (--nan-to)") -> float:
    """``value`` as a float if it is finite and (when ``dtype`` is given) within the
    range of ``dtype``, else :class:`ParameterError` naming ``where``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{option} must be a number, not {value!r}", where) from None
    if not math.isfinite(v):
        raise ParameterError(f"{option} must be a finite number, not {value!r}", where)
    if dtype is None:
        return v
    dt = np.dtype(dtype)
    info = np.finfo(dt) if dt.kind == "f" else np.iinfo(dt) if dt.kind in "iu" else None
    if info is not None and not float(info.min) <= v <= float(info.max):
        raise ParameterError(f"{option} {v:g} is outside the range of {dt.name} "
                             f"({float(info.min):g} .. {float(info.max):g})", where)
    return v


# ---------------------------------------------------------------- stages


class NanCheck(Stage):
    """Refuse (default) or replace non-finite values of a float source, plane by plane.

    Without ``nan_to`` the first plane holding NaN or ±Inf raises :class:`InputError`
    naming it; with ``nan_to`` every NaN/±Inf becomes that value. Integer sources pass
    through unchanged.
    """

    def __init__(self, source: PlaneSource, nan_to: float | None = None) -> None:
        super().__init__(source)
        self.active = self.dtype.kind in "fc"
        if nan_to is not None:
            check_fill_value(nan_to, self.dtype if self.active else None, input_name(source))
        self.nan_to = None if nan_to is None else float(nan_to)
        action = ("rejected" if self.nan_to is None
                  else f"replaced by {self.nan_to:g}")
        self.provenance = derive_provenance(
            source, "nan_check", {"nan_to": self.nan_to},
            f"non-finite values {action}" if self.active else "integer data: no NaN check")

    def _read(self, k: int) -> np.ndarray:
        plane = self.source.read_plane(k)
        if not self.active:
            return plane
        if self.nan_to is None:
            if not np.isfinite(plane).all():
                raise InputError(f"plane {k} holds NaN/Inf values; use --nan-to VALUE")
            return plane
        return replace_nonfinite(plane, self.nan_to)


#: integer types a whole-number rescale may produce, smallest first
RESCALE_INTS = (np.int16, np.int32)


def rescale_dtype(dtype: np.dtype | str, slope: float, intercept: float) -> np.dtype:
    """The dtype of ``v * slope + intercept`` for ``dtype`` input: the smallest of
    :data:`RESCALE_INTS` holding the mapped range of ``dtype`` when the input is an
    integer and slope and intercept whole numbers, else the working float."""
    dt = np.dtype(dtype)
    if dt.kind in "iu" and float(slope).is_integer() and float(intercept).is_integer():
        info = np.iinfo(dt)
        ends = [info.min * slope + intercept, info.max * slope + intercept]
        for cand in RESCALE_INTS:
            ci = np.iinfo(cand)
            if ci.min <= min(ends) and max(ends) <= ci.max:
                return np.dtype(cand)
    return np.dtype(np.float64) if dt.itemsize > 4 or dt == np.float64 else np.dtype(np.float32)


class Rescale(Stage):
    """``v * slope + intercept`` (e.g. ``1, -1024`` for a CT stored with an offset),
    the result in :data:`~holostream.store.units.HU` (``--rescale``). Integer input with
    whole-number slope and intercept stays exact (see :func:`rescale_dtype`)."""

    def __init__(self, source: PlaneSource, slope: float, intercept: float,
                 units: str) -> None:
        super().__init__(source)
        self.slope, self.intercept = float(slope), float(intercept)
        self.dtype = rescale_dtype(source.dtype, self.slope, self.intercept)
        self.units = units
        self.provenance = derive_provenance(
            source, "rescale", {"slope": self.slope, "intercept": self.intercept,
                                "units": units},
            f"values rescaled to {units}: v * {self.slope:g} "
            f"{'-' if self.intercept < 0 else '+'} {abs(self.intercept):g}")

    def _read(self, k: int) -> np.ndarray:
        plane = self.source.read_plane(k)
        if self.dtype.kind in "iu":
            out = plane.astype(self.dtype)
            if self.slope != 1:
                out *= self.dtype.type(self.slope)
            out += self.dtype.type(self.intercept)
            return out
        out = plane.astype(np.float64) * self.slope + self.intercept
        return out.astype(self.dtype)


class Window(Stage):
    """Clip values to the window ``[lo, hi]`` (contrast window/level)."""

    def __init__(self, source: PlaneSource, lo: float, hi: float) -> None:
        super().__init__(source)
        if not (math.isfinite(lo) and math.isfinite(hi)) or lo >= hi:
            raise ParameterError(f"window needs finite lo < hi, not ({lo}, {hi})")
        self.lo, self.hi = float(lo), float(hi)
        probe = clip_plane(np.zeros((1, 1), self.dtype), self.lo, self.hi)
        self.dtype = probe.dtype
        self.provenance = derive_provenance(
            source, "window", {"lo": self.lo, "hi": self.hi},
            f"values clipped to the window [{self.lo:g}, {self.hi:g}]")

    def _read(self, k: int) -> np.ndarray:
        return clip_plane(self.source.read_plane(k), self.lo, self.hi)


class Cast(Stage):
    """Convert to the output dtype (integers: round half to even, clip to range)."""

    def __init__(self, source: PlaneSource, dtype: np.dtype | str) -> None:
        super().__init__(source)
        self.dtype = np.dtype(dtype)
        rule = ("rounded half to even and clipped to its range" if self.dtype.kind in "iu"
                else "converted")
        self.provenance = derive_provenance(
            source, "cast", {"from": np.dtype(source.dtype).name, "to": self.dtype.name},
            f"values {rule}: {np.dtype(source.dtype).name} -> {self.dtype.name}")

    def _read(self, k: int) -> np.ndarray:
        return cast_plane(self.source.read_plane(k), self.dtype)
