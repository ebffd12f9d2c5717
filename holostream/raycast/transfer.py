"""Transfer functions (SPEC §3; thesis §3.3, §3.4, Figure 4.4): grey level → opacity,
scaled by gradient magnitude.

The opacity of a voxel with data value ``d`` and gradient magnitude ``|∇d|`` is

    α = clamp(min(1, |∇d| / g_ref) · α_tf(d), 0, 1)

where ``α_tf`` is a piecewise-linear mapping through user breakpoints (the thesis's
grey-level → opacity table) and the gradient factor, after Levoy 1988 ("Display of
Surfaces from Volume Data", IEEE CG&A 8(3)), shows tissue boundaries and hides the
interiors of homogeneous tissue. ``g_ref`` defaults to a high percentile of ``|∇d|`` over
the voxels with ``α_tf > 0``, from a histogram accumulated while the gradients are
computed (:func:`gmag_histogram`, :func:`percentile_from_histogram`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from holostream.config import PRESET_NAMES, preset_table
from holostream.errors import ParameterError


@dataclass(frozen=True)
class TransferFunction:
    """Piecewise-linear ``value → opacity`` through increasing breakpoints, 0 outside
    their range. ``colors`` optionally gives a tissue colour per value range
    ``(lo, hi, (r, g, b))`` for the shader.

    With ``percentiles`` the breakpoints' positions are percentiles (0 … 100) of a store's
    value histogram (``"p60:0,p90:1"``), for data without an absolute scale (MR); such a
    mapping is resolved to values by :func:`holostream.raycast.fit.fit_mapping` before it
    is evaluated."""

    points: tuple[tuple[float, float], ...]
    colors: tuple[tuple[float, float, tuple[float, float, float]], ...] = field(default=())
    percentiles: bool = False

    def __post_init__(self) -> None:
        if not self.points:
            raise ParameterError("the transfer function is empty: give value:opacity pairs")
        values = [p[0] for p in self.points]
        for a, b in zip(values, values[1:], strict=False):
            if not b > a:
                raise ParameterError(f"transfer function breakpoints must increase: {a:g} is "
                                     f"followed by {b:g}")
        for v, a in self.points:
            if not (np.isfinite(v) and 0.0 <= a <= 1.0):
                raise ParameterError(f"transfer function opacity {a:g} at value {v:g} is "
                                     "outside [0, 1]")
            if self.percentiles and not 0.0 <= v <= 100.0:
                raise ParameterError(f"transfer function percentile p{v:g} is outside "
                                     "0 … 100")
        for lo, hi, rgb in self.colors:
            if not hi > lo or len(rgb) != 3 or not all(0.0 <= c <= 1.0 for c in rgb):
                raise ParameterError(f"tissue colour range {lo:g}..{hi:g} {rgb} is invalid "
                                     "(need lo < hi and three components in [0, 1])")

    @classmethod
    def parse(cls, text: str) -> TransferFunction:
        """``"0:0,1200:0,1300:1,3000:1,4000:0"``, percentiles of the store's histogram
        ``"p60:0,p90:1"`` (all breakpoints or none), or the name of a shipped preset (its
        ``[classify] tf``)."""
        if text.strip() in PRESET_NAMES:
            return cls.from_value(preset_table(text.strip(), "classify.tf"))
        pts, kinds = [], set()
        for part in filter(None, (p.strip() for p in text.split(","))):
            try:
                v, a = part.split(":")
                kinds.add(v.strip().lower().startswith("p"))
                pts.append((float(v.strip().lstrip("pP")), float(a)))
            except ValueError:
                raise ParameterError(f"transfer function: cannot read {part!r} as "
                                     "value:opacity or pPERCENTILE:opacity") from None
        if len(kinds) > 1:
            raise ParameterError(f"transfer function {text!r} mixes values and percentiles "
                                 "(pQ): give all breakpoints one way")
        return cls(tuple(pts), percentiles=kinds == {True})

    @classmethod
    def from_value(cls, value: Any, colors: Any = None) -> TransferFunction:
        """From a string, a preset name, or a TOML list of ``[value, opacity]`` pairs."""
        tf = cls.parse(value) if isinstance(value, str) else cls(
            tuple((float(v), float(a)) for v, a in _pairs(value)))
        if colors:
            try:
                cols = tuple((float(lo), float(hi), tuple(float(c) for c in rgb))
                             for lo, hi, rgb in colors)
            except (TypeError, ValueError):
                raise ParameterError("tissue colours must be [lo, hi, [r, g, b]] triples") from None
            tf = cls(tf.points, cols, tf.percentiles)  # type: ignore[arg-type]
        return tf

    def __call__(self, values: np.ndarray) -> np.ndarray:
        """``α_tf(d)`` of an array of data values, float32.

        Between breakpoints ``(d_n, α_n)`` and ``(d_{n+1}, α_{n+1})`` (SPEC §3)::

            α_tf(d) = α_n·(d_{n+1} − d)/(d_{n+1} − d_n) + α_{n+1}·(d − d_n)/(d_{n+1} − d_n)

        and 0 outside ``[d_0, d_last]``. 8- and 16-bit integer data go through a lookup
        table of the same values (one evaluation per possible value).

        Examples
        --------
        >>> TransferFunction.parse("0:0,100:1")(np.array([50.0, 100.0, 150.0]))
        array([0.5, 1. , 0. ], dtype=float32)
        """
        if self.percentiles:
            raise ParameterError(f"the mapping {self.text()} is in percentiles: resolve it "
                                 "against a store's histogram first")
        v = np.asarray(values)
        if v.dtype.kind in "ui" and v.dtype.itemsize <= 2:
            lut = self.lookup_table(v.dtype)
            return lut[v.astype(np.int32) - int(np.iinfo(v.dtype).min)] if v.dtype.kind == "i" \
                else lut[v]
        return self._evaluate(v)

    def lookup_table(self, dtype: np.dtype) -> np.ndarray:
        """``α_tf`` of every value of an 8- or 16-bit integer ``dtype``, float32, indexed
        by ``value − dtype.min`` (computed once per dtype)."""
        if self.percentiles:
            raise ParameterError(f"the mapping {self.text()} is in percentiles: resolve it "
                                 "against a store's histogram first")
        cache = self.__dict__.setdefault("_luts", {})
        if dtype.str not in cache:
            info = np.iinfo(dtype)
            cache[dtype.str] = self._evaluate(np.arange(info.min, info.max + 1))
        return cache[dtype.str]

    def _evaluate(self, values: np.ndarray) -> np.ndarray:
        xs = np.array([p[0] for p in self.points])
        ys = np.array([p[1] for p in self.points])
        v = np.asarray(values, np.float64)
        out = np.interp(v, xs, ys, left=0.0, right=0.0)
        out[(v < xs[0]) | (v > xs[-1])] = 0.0
        return out.astype(np.float32)

    def to_attrs(self) -> dict[str, Any]:
        out: dict[str, Any] = {"points": [list(p) for p in self.points],
                               "colors": [[lo, hi, list(rgb)] for lo, hi, rgb in self.colors]}
        if self.percentiles:
            out["percentiles"] = True
        return out

    def text(self) -> str:
        p = "p" if self.percentiles else ""
        return ",".join(f"{p}{v:g}:{a:g}" for v, a in self.points)


def _pairs(value: Any) -> Sequence[Sequence[float]]:
    try:
        pairs = [tuple(p) for p in value]
        if not all(len(p) == 2 for p in pairs):
            raise ValueError
        return pairs
    except (TypeError, ValueError):
        raise ParameterError("transfer function: expected a list of [value, opacity] "
                             "pairs") from None


def gradient_scale(gmag: np.ndarray, g_ref: float | None) -> np.ndarray:
    """Levoy's gradient factor ``g = min(1, |∇d| / g_ref)``, float32.

    ``gmag`` is ``|∇d|`` in value per mm and ``g_ref`` the magnitude (same unit) from
    which a voxel counts as fully a surface; ``None`` turns gradient scaling off (ones).
    """
    if g_ref is None:
        return np.ones(gmag.shape, np.float32)
    return np.minimum(np.float32(1.0), gmag / np.float32(g_ref))


def opacity_plane(values: np.ndarray, gmag: np.ndarray, tf: TransferFunction,
                  g_ref: float | None) -> np.ndarray:
    """The opacity of one plane, ``α = clamp(min(1, |∇d|/g_ref) · α_tf(d), 0, 1)``.

    Parameters
    ----------
    values : ndarray
        Data values ``d`` (Y, X).
    gmag : ndarray
        Gradient magnitudes ``|∇d|`` (Y, X), value per mm.
    tf : TransferFunction
        The mapping ``α_tf``.
    g_ref : float or None
        See :func:`gradient_scale`.

    Returns
    -------
    ndarray
        float32 (Y, X) opacities in [0, 1] (per unit sample step: the renderer corrects
        them for its sampling rate).

    Examples
    --------
    >>> tf = TransferFunction.parse("0:0,100:1")
    >>> opacity_plane(np.array([[100.0, 100.0]]), np.array([[5.0, 20.0]]), tf, 10.0)
    array([[0.5, 1. ]], dtype=float32)
    """
    return np.clip(gradient_scale(gmag, g_ref) * tf(values), 0.0, 1.0).astype(np.float32)


def occupancy_rows(opacity: np.ndarray) -> np.ndarray:
    """Per row of an opacity plane (Y, X), the first and last column with opacity > 0,
    or ``(-1, -1)`` for an empty row: int32 ``(Y, 2)``. The sweep kernel skips the rows
    and columns outside these ranges.

    Examples
    --------
    >>> occupancy_rows(np.array([[0, 0.5, 0, 0.2], [0, 0, 0, 0]]))
    array([[ 1,  3],
           [-1, -1]], dtype=int32)
    """
    nz = opacity > 0
    any_ = nz.any(axis=1)
    first = np.where(any_, nz.argmax(axis=1), -1)
    last = np.where(any_, opacity.shape[1] - 1 - nz[:, ::-1].argmax(axis=1), -1)
    return np.stack([first, last], axis=1).astype(np.int32)


#: log-spaced bins of |∇d| for the g_ref percentile: 0.2 % wide, 1e-6 .. 1e9, after a
#: first bin [0, 1e-6)
_LOG_LO, _LOG_HI, _NBINS = -6.0, 9.0, 16000
GMAG_EDGES = np.concatenate([[0.0], np.logspace(_LOG_LO, _LOG_HI, _NBINS + 1)])


def gmag_histogram(values: np.ndarray, gmag: np.ndarray, tf: TransferFunction) -> np.ndarray:
    """Counts of ``|∇d|`` in the bins :data:`GMAG_EDGES` over the voxels with ``α_tf > 0``.

    The bins are ``[0, 1e-6)`` and then 16 000 logarithmic bins from 1e-6 to 1e9 (each
    about 0.2 % wide); a magnitude ``m`` falls into bin
    ``1 + floor((log10 m + 6) · 16000/15)``, clipped to the last bin. Histograms of slabs
    add up to the histogram of the volume. Returns int64 ``(16001,)``.
    """
    return magnitude_histogram(gmag[tf(values) > 0])


def magnitude_histogram(gmag: np.ndarray) -> np.ndarray:
    """Counts of the magnitudes ``gmag`` (any shape) in the bins :data:`GMAG_EDGES`, as
    :func:`gmag_histogram` bins them. Returns int64 ``(16001,)``."""
    sel = np.asarray(gmag).ravel().astype(np.float64)
    with np.errstate(divide="ignore"):
        pos = (np.log10(sel) - _LOG_LO) * (_NBINS / (_LOG_HI - _LOG_LO))
    idx = np.clip(np.floor(np.nan_to_num(pos, neginf=-1.0)), -1, _NBINS - 1).astype(np.int64) + 1
    return np.bincount(idx, minlength=_NBINS + 1).astype(np.int64)


def percentile_from_histogram(counts: np.ndarray, q: float) -> float | None:
    """The ``q``-th percentile (0 … 100) of magnitudes histogrammed by
    :func:`gmag_histogram`; ``None`` when the histogram is empty.

    The bin ``[lo, hi)`` holding the ``q/100·N``-th of ``N`` counts is found from the
    cumulative counts, and the position ``φ ∈ [0, 1]`` of that count within the bin gives
    ``lo·(hi/lo)^φ`` (log-linear, as the bins are), or ``hi·φ`` in the first bin
    ``[0, 1e-6)``. The result is within one bin (0.2 %) of the exact percentile.
    """
    total = int(counts.sum())
    if total == 0:
        return None
    cum = np.cumsum(counts)
    target = q / 100.0 * total
    i = int(np.searchsorted(cum, target, side="left"))
    i = min(i, len(counts) - 1)
    before = cum[i - 1] if i > 0 else 0
    frac = (target - before) / max(counts[i], 1)
    lo, hi = GMAG_EDGES[i], GMAG_EDGES[i + 1]
    if lo <= 0:
        return float(hi * frac)
    return float(lo * (hi / lo) ** frac)
