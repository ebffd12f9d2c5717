"""Linear resampling: along z by plane position, and within each plane (bilinear).

Sample-position convention (both stages): output sample ``i`` lies ``i * s_out`` mm from
the first input sample along its axis; the output stops at the last sample not beyond
the last input sample. Value at a position = linear interpolation between the two
bracketing input samples. This equals ``scipy.ndimage.map_coordinates(order=1)`` at
coordinates ``i * s_out / s_in`` (uniform input), so the output origin is the input's.
"""

from __future__ import annotations

import math

import numpy as np

from holostream.errors import InputError, ParameterError
from holostream.store.limits import MAX_EXTENT
from holostream.store.preprocess.base import Stage, derive_provenance, input_name, work_dtype
from holostream.store.source import PlaneCache, PlaneSource

_EPS = 1e-9

# ---------------------------------------------------------------- kernels


def sample_count(extent: float, step: float, where: str | None = None) -> int:
    """Samples at ``0, step, 2 step ...`` not beyond ``extent`` (with rounding slack);
    refuses more than :data:`~holostream.store.limits.MAX_EXTENT` before anything is
    allocated for them. ``where`` (the input's name) prefixes the messages."""
    if step <= 0 or not math.isfinite(step):
        raise ParameterError(f"resampling step must be a positive number of mm, not {step}",
                             where)
    n = extent / step * (1 + _EPS) + _EPS
    if n >= MAX_EXTENT:
        raise ParameterError(f"resampling {extent:g} mm in steps of {step:g} mm would make "
                             f"{math.floor(n) + 1:.0f} samples, more than {MAX_EXTENT} a side",
                             where)
    return int(math.floor(n)) + 1


def linear_weights(positions: np.ndarray, targets: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each target position, the bracketing sample indices ``i0, i1`` and the weight
    ``w`` of ``i1`` (value = ``(1 - w) * v[i0] + w * v[i1]``). ``positions`` increase;
    targets outside their range clamp to the end samples."""
    pos = np.asarray(positions, float)
    t = np.clip(np.asarray(targets, float), pos[0], pos[-1])
    n = len(pos)
    if n == 1:
        zeros = np.zeros(len(t), np.intp)
        return zeros, zeros, np.zeros(len(t))
    i0 = np.clip(np.searchsorted(pos, t, side="right") - 1, 0, n - 2)
    i1 = i0 + 1
    w = (t - pos[i0]) / (pos[i1] - pos[i0])
    w = np.clip(w, 0.0, 1.0)
    # land exactly on a sample whenever a target coincides with one (exact copies)
    tol = 1e-9 * max(1.0, abs(pos[-1]))
    w[np.isclose(t, pos[i0], rtol=0, atol=tol)] = 0.0
    w[np.isclose(t, pos[i1], rtol=0, atol=tol)] = 1.0
    return i0.astype(np.intp), i1.astype(np.intp), w


def interp_axis(a: np.ndarray, axis: int, i0: np.ndarray, i1: np.ndarray, w: np.ndarray,
                dtype: np.dtype) -> np.ndarray:
    """Linear interpolation of ``a`` along ``axis`` with weights from :func:`linear_weights`."""
    a0 = np.take(a, i0, axis=axis).astype(dtype, copy=False)
    a1 = np.take(a, i1, axis=axis).astype(dtype, copy=False)
    shape = [1] * a.ndim
    shape[axis] = len(w)
    wt = w.astype(dtype).reshape(shape)
    return a0 + wt * (a1 - a0)


def resample_plane(plane: np.ndarray, ys: np.ndarray, xs: np.ndarray,
                   dtype: np.dtype) -> np.ndarray:
    """Bilinear resampling of one plane at fractional row / column coordinates."""
    ny, nx = plane.shape
    out = interp_axis(plane, 0, *linear_weights(np.arange(ny), ys), dtype)
    return interp_axis(out, 1, *linear_weights(np.arange(nx), xs), dtype)


def check_positions(positions: np.ndarray, nz: int) -> None:
    """Refuse plane positions that cannot be interpolated between."""
    if len(positions) != nz:
        raise InputError(f"geometry lists {len(positions)} plane positions for {nz} planes")
    if not np.all(np.isfinite(positions)):
        raise InputError("plane positions are not all finite numbers")
    steps = np.diff(positions)
    if len(steps) and steps.min() <= 0:
        k = int(np.argmin(steps))
        raise InputError(f"plane positions do not increase at planes {k} and {k + 1} "
                         f"({positions[k]:g} mm, {positions[k + 1]:g} mm)")


# ---------------------------------------------------------------- stages


class ZResample(Stage):
    """Resample along z, by plane position, to uniform planes ``spacing`` mm apart.

    Reads a sliding window of two input planes. ``spacing=None`` uses the smallest input
    step. Output: ``positions=None``, ``spacing[0] = spacing``, values in the working
    float dtype (see :func:`~holostream.store.preprocess.base.work_dtype`).
    """

    def __init__(self, source: PlaneSource, spacing: float | None = None,
                 reason: str = "requested") -> None:
        super().__init__(source)
        nz = source.shape[0]
        pos = source.geometry.plane_positions(nz)
        check_positions(pos, nz)
        self.input_positions = pos - pos[0]
        steps = np.diff(self.input_positions)
        if spacing is None:
            spacing = float(steps.min()) if len(steps) else float(source.geometry.spacing[0])
        self.spacing = float(spacing)
        n_out = sample_count(float(self.input_positions[-1]), self.spacing,
                             input_name(source))
        targets = np.arange(n_out) * self.spacing
        self.i0, self.i1, self.w = linear_weights(self.input_positions, targets)
        self.dtype = work_dtype(source.dtype)
        self.shape = (n_out, source.shape[1], source.shape[2])
        sz, sy, sx = source.geometry.spacing
        self.geometry = source.geometry.with_(spacing=(self.spacing, sy, sx), positions=None)
        self._cache = PlaneCache(source, size=2)
        uniform = source.geometry.is_uniform()
        steps_txt = (f"{steps.min():g}-{steps.max():g} mm apart" if len(steps) else "one plane")
        self.provenance = derive_provenance(
            source, "z_resample",
            {"spacing": self.spacing, "reason": reason, "automatic": reason == "non-uniform",
             "input_planes": nz, "output_planes": n_out, "input_uniform": uniform,
             **({} if uniform else
                {"input_positions": [float(p) for p in self.input_positions]})},
            f"resampled along z by position ({reason}): {nz} planes {steps_txt} -> "
            f"{n_out} planes {self.spacing:g} mm apart (linear)")

    def _read(self, k: int) -> np.ndarray:
        i0, i1, w = int(self.i0[k]), int(self.i1[k]), float(self.w[k])
        if w == 0.0:
            return self._cache.get(i0).astype(self.dtype)
        if w == 1.0:
            return self._cache.get(i1).astype(self.dtype)
        a = self._cache.get(i0).astype(self.dtype)
        b = self._cache.get(i1).astype(self.dtype)
        b -= a
        b *= self.dtype.type(w)
        b += a
        return b


class InplaneResample(Stage):
    """Bilinear resampling of every plane to a pixel ``spacing`` ``(sy, sx)`` mm or to a
    ``size`` ``(Y, X)``.

    With ``spacing`` the output covers the input's extent in whole steps; with ``size``
    the first and last samples of each axis coincide with the input's (so the spacing
    becomes ``(n_in - 1) * s_in / (n_out - 1)``).
    """

    def __init__(self, source: PlaneSource, spacing: tuple[float, float] | None = None,
                 size: tuple[int, int] | None = None) -> None:
        super().__init__(source)
        if (spacing is None) == (size is None):
            raise ParameterError("in-plane resampling needs exactly one of spacing or size")
        nz, ny, nx = source.shape
        sz, sy, sx = source.geometry.spacing
        if spacing is not None:
            ty, tx = (float(s) for s in spacing)
            where = input_name(source)
            oy = sample_count((ny - 1) * sy, ty, where)
            ox = sample_count((nx - 1) * sx, tx, where)
            self.ys = np.minimum(np.arange(oy) * (ty / sy), ny - 1.0)
            self.xs = np.minimum(np.arange(ox) * (tx / sx), nx - 1.0)
        else:
            oy, ox = (int(n) for n in size)  # type: ignore[union-attr]
            if oy < 1 or ox < 1:
                raise ParameterError(f"in-plane size must be positive, not {size}")
            if max(oy, ox) > MAX_EXTENT:
                raise ParameterError(f"in-plane size {oy} x {ox} is more than {MAX_EXTENT} "
                                     "a side", input_name(source))
            ty = (ny - 1) * sy / (oy - 1) if oy > 1 else sy
            tx = (nx - 1) * sx / (ox - 1) if ox > 1 else sx
            # endpoints exactly on the input's first and last samples
            self.ys = np.linspace(0.0, ny - 1.0, oy) if oy > 1 else np.zeros(1)
            self.xs = np.linspace(0.0, nx - 1.0, ox) if ox > 1 else np.zeros(1)
        self._wy = linear_weights(np.arange(ny), self.ys)
        self._wx = linear_weights(np.arange(nx), self.xs)
        self.dtype = work_dtype(source.dtype)
        self.shape = (nz, oy, ox)
        self.geometry = source.geometry.with_(spacing=(sz, ty, tx))
        self.provenance = derive_provenance(
            source, "inplane_resample",
            {"spacing": [ty, tx], "size": [oy, ox], "input_size": [ny, nx],
             "input_spacing": [float(sy), float(sx)],
             "mode": "size" if size is not None else "spacing"},
            f"planes resampled bilinearly from {ny} x {nx} at {sy:g} x {sx:g} mm "
            f"to {oy} x {ox} at {ty:g} x {tx:g} mm")

    def _read(self, k: int) -> np.ndarray:
        plane = self.source.read_plane(k)
        out = interp_axis(plane, 0, *self._wy, self.dtype)
        return interp_axis(out, 1, *self._wx, self.dtype)
