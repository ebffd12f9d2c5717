"""Resampling along z by plane position, and within each plane, with a choice of
interpolation: ``nearest`` (label volumes), ``linear`` or ``cubic`` (the default when
upsampling; see :func:`default_interpolation`).

Sample-position convention (both stages): output sample ``i`` lies ``i * s_out`` mm from
the first input sample along its axis; the output stops at the last sample not beyond
the last input sample (what that leaves out of the acquired extent is noted). With
uniform input, at index coordinate ``u = i * s_out / s_in``:

- ``linear``: interpolation between the two bracketing samples; equals
  ``scipy.ndimage.map_coordinates(order=1)``.
- ``nearest``: the closest sample (ties to the lower index): never a value that is not
  in the input, so labels stay labels.
- ``cubic``: the cubic B-spline through the samples (Unser, "Splines: a perfect fit for
  signal and image processing", IEEE SPM 1999): coefficients ``c = h * v`` by the
  B-spline prefilter, whose impulse response is ``h[k] = sqrt(3) z1^|k|`` with
  ``z1 = sqrt(3) - 2``, then ``f(u) = sum_j beta3(u - j) c[j]`` over the 4 nearest ``j``;
  mirror boundaries. Equals ``map_coordinates(order=3, mode="mirror")``: in-plane
  exactly (``scipy.ndimage.spline_filter1d`` on whole rows and columns), along z with
  ``h`` truncated at ``|k| <= CUBIC_MARGIN`` planes, so that it streams with a window of
  ``2 * CUBIC_MARGIN + 1`` planes (relative error below ``|z1|^CUBIC_MARGIN``, 1.4e-7).
  Unevenly spaced planes (which have no uniform grid for a B-spline) are interpolated
  along z by the cubic Hermite spline with Catmull-Rom slopes
  ``m_i = (v[i+1] - v[i-1]) / (x[i+1] - x[i-1])`` (one-sided at the ends), which on a
  uniform grid is the Catmull-Rom spline.

The output origin is the input's.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
from scipy import ndimage

from holostream.errors import InputError, ParameterError
from holostream.store.limits import MAX_EXTENT
from holostream.store.preprocess.base import Stage, derive_provenance, input_name, work_dtype
from holostream.store.source import PlaneCache, PlaneSource

_EPS = 1e-9

#: the interpolations a resampling stage offers
INTERPOLATIONS = ("nearest", "linear", "cubic")
#: planes on either side whose prefilter terms a streamed cubic z resampling keeps
CUBIC_MARGIN = 12
_Z1 = math.sqrt(3.0) - 2.0


def default_interpolation(*, upsampling: bool, labels: bool) -> str:
    """The interpolation a resampling uses when the user names none.

    - ``nearest`` for a label volume: interpolating labels invents labels that are not
      in the source;
    - ``cubic`` when ``upsampling`` (the output step is smaller than the input's): the
      B-spline's derivative is continuous, so the gradients (and the shading made from
      them) do not show the source grid, as linear's piecewise-constant slopes do
      (issue 14; measured by ``scripts/bench_quality.py``);
    - ``linear`` otherwise (downsampling, or resampling at the same step): it never
      overshoots, and what downsampling needs is a low-pass (``--lowpass``), not a
      smoother interpolant.

    Cubic values can overshoot the input's range near sharp edges; an integer output is
    clipped to its dtype's range by the final cast
    (:class:`~holostream.store.preprocess.values.Cast`)."""
    if labels:
        return "nearest"
    return "cubic" if upsampling else "linear"


def check_interpolation(name: str) -> str:
    """``name`` if it is one of :data:`INTERPOLATIONS`, else :class:`ParameterError`."""
    if name not in INTERPOLATIONS:
        raise ParameterError(f"interpolation must be one of {', '.join(INTERPOLATIONS)}, "
                             f"not {name!r}")
    return name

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


def nearest_indices(positions: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """For each target, the index of the closest of the increasing ``positions``
    (ties to the lower index; targets outside clamp to the end samples)."""
    pos = np.asarray(positions, float)
    t = np.clip(np.asarray(targets, float), pos[0], pos[-1])
    if len(pos) == 1:
        return np.zeros(len(t), np.intp)
    i1 = np.clip(np.searchsorted(pos, t, side="left"), 1, len(pos) - 1)
    i0 = i1 - 1
    return np.where(t - pos[i0] <= pos[i1] - t, i0, i1).astype(np.intp)


def mirror_index(j: np.ndarray, n: int) -> np.ndarray:
    """Index ``j`` folded into ``0 .. n-1`` by whole-sample mirroring (period ``2n - 2``):
    scipy.ndimage's ``mode="mirror"``."""
    j = np.asarray(j, np.intp)
    if n == 1:
        return np.zeros_like(j)
    period = 2 * n - 2
    j = np.abs(j) % period
    return np.where(j >= n, period - j, j)


def bspline3(x: np.ndarray) -> np.ndarray:
    """The cubic B-spline ``beta3(x)``: ``2/3 - x^2 + |x|^3/2`` for ``|x| < 1``,
    ``(2 - |x|)^3 / 6`` for ``1 <= |x| < 2``, else 0."""
    a = np.abs(np.asarray(x, float))
    return np.where(a < 1, 2.0 / 3.0 - a * a + 0.5 * a ** 3,
                    np.where(a < 2, (2.0 - a) ** 3 / 6.0, 0.0))


def bspline_taps(u: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(indices, weights)``, each ``(4, len(u))``: the B-spline coefficients (mirrored
    into ``0 .. n-1``) and ``beta3`` weights that evaluate the spline at coordinates ``u``."""
    u = np.clip(np.asarray(u, float), 0.0, n - 1.0)
    base = np.floor(u).astype(np.intp)
    j = base[None, :] + np.arange(-1, 3)[:, None]
    return mirror_index(j, n), bspline3(u[None, :] - j)


def prefilter_weights(margin: int = CUBIC_MARGIN) -> np.ndarray:
    """The cubic B-spline prefilter's impulse response ``h[k] = sqrt(3) z1^|k|`` for
    ``k = -margin .. margin`` (``z1 = sqrt(3) - 2``; Unser 1999, eq. 9)."""
    k = np.arange(-margin, margin + 1)
    return math.sqrt(3.0) * _Z1 ** np.abs(k)


def spline_coefficients(a: np.ndarray, axis: int) -> np.ndarray:
    """Cubic B-spline coefficients of ``a`` along ``axis`` (float64, mirror boundary)."""
    return ndimage.spline_filter1d(np.asarray(a, np.float64), order=3, axis=axis,
                                   mode="mirror")


def hermite_taps(positions: np.ndarray, targets: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``(indices, weights)``, each ``(4, len(targets))``: the cubic Hermite spline with
    Catmull-Rom slopes through samples at increasing ``positions``, as weights of the
    samples. On ``[x_i, x_{i+1}]``, ``s = (t - x_i) / h``::

        f = h00(s) v_i + h10(s) h m_i + h01(s) v_{i+1} + h11(s) h m_{i+1}
        m_i = (v[hi] - v[lo]) / (x[hi] - x[lo]),  lo = max(i-1, 0), hi = min(i+1, n-1)
    """
    x = np.asarray(positions, float)
    n = len(x)
    m = len(targets)
    idx = np.zeros((4, m), np.intp)
    w = np.zeros((4, m))
    if n == 1:
        w[0] = 1.0
        return idx, w
    t = np.clip(np.asarray(targets, float), x[0], x[-1])
    i = np.clip(np.searchsorted(x, t, side="right") - 1, 0, n - 2)
    h = x[i + 1] - x[i]
    s = np.clip((t - x[i]) / h, 0.0, 1.0)
    h00, h10 = 2 * s ** 3 - 3 * s ** 2 + 1, s ** 3 - 2 * s ** 2 + s
    h01, h11 = -2 * s ** 3 + 3 * s ** 2, s ** 3 - s ** 2
    for col in range(m):
        acc: dict[int, float] = {}
        k = int(i[col])
        terms = [(k, h00[col]), (k + 1, h01[col])]
        for node, basis in ((k, h10[col]), (k + 1, h11[col])):
            lo, hi = max(node - 1, 0), min(node + 1, n - 1)
            g = h[col] * basis / (x[hi] - x[lo])
            terms += [(hi, g), (lo, -g)]
        for j, v in terms:
            acc[j] = acc.get(j, 0.0) + float(v)
        for r, (j, v) in enumerate(sorted(acc.items())):
            idx[r, col], w[r, col] = j, v
    return idx, w


def apply_taps(a: np.ndarray, axis: int, idx: np.ndarray, w: np.ndarray,
               dtype: np.dtype) -> np.ndarray:
    """``sum_r w[r] * a[idx[r]]`` along ``axis`` (the evaluation of a tap kernel)."""
    shape = [1] * a.ndim
    shape[axis] = idx.shape[1]
    out = np.zeros(a.shape[:axis] + (idx.shape[1],) + a.shape[axis + 1:], np.float64)
    for r in range(idx.shape[0]):
        out += np.take(a, idx[r], axis=axis) * w[r].reshape(shape)
    return out.astype(dtype, copy=False)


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

    ``interpolation`` is one of :data:`INTERPOLATIONS` (see the module doc). Reads a
    sliding window of input planes: two (linear), one (nearest), four (cubic Hermite of
    unevenly spaced planes) or ``2 * CUBIC_MARGIN + 1`` (cubic B-spline). ``spacing=None``
    uses the smallest input step. Output: ``positions=None``, ``spacing[0] = spacing``,
    values in the working float dtype (see
    :func:`~holostream.store.preprocess.base.work_dtype`), the input's dtype for nearest.
    When the grid stops short of the last input plane, a note says what it left out.
    """

    def __init__(self, source: PlaneSource, spacing: float | None = None,
                 reason: str = "requested", interpolation: str = "linear") -> None:
        super().__init__(source)
        self.interpolation = check_interpolation(interpolation)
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
        self.dtype = work_dtype(source.dtype)
        self._taps: tuple[np.ndarray, np.ndarray] | None = None
        self._bspline = False
        window = 2
        even = len(steps) == 0 or bool(np.allclose(steps, steps.mean(), rtol=1e-6, atol=1e-9))
        if self.interpolation == "linear":
            self.i0, self.i1, self.w = linear_weights(self.input_positions, targets)
        elif self.interpolation == "nearest":
            self._nearest = nearest_indices(self.input_positions, targets)
            self.dtype = np.dtype(source.dtype)
            window = 1
        elif even:  # cubic B-spline in the index coordinate
            step = float(steps.mean()) if len(steps) else 1.0
            self._taps = bspline_taps(targets / step, nz)
            self._bspline = True
            self._h = prefilter_weights()
            self._coefs: OrderedDict[int, np.ndarray] = OrderedDict()
            window = 2 * CUBIC_MARGIN + 2
        else:
            self._taps = hermite_taps(self.input_positions, targets)
            window = 4
        #: input planes held between reads (the memory planner's model)
        self.window = window
        self.shape = (n_out, source.shape[1], source.shape[2])
        sz, sy, sx = source.geometry.spacing
        self.geometry = source.geometry.with_(spacing=(self.spacing, sy, sx), positions=None)
        self._cache = PlaneCache(source, size=window)
        uniform = source.geometry.is_uniform()
        steps_txt = (f"{steps.min():g}-{steps.max():g} mm apart" if len(steps) else "one plane")
        kind = ("cubic B-spline" if self._bspline else "cubic Hermite, Catmull-Rom slopes"
                if self.interpolation == "cubic" else self.interpolation)
        extent = float(self.input_positions[-1])
        left_out = extent - (n_out - 1) * self.spacing
        self.provenance = derive_provenance(
            source, "z_resample",
            {"spacing": self.spacing, "reason": reason, "automatic": reason == "non-uniform",
             "input_planes": nz, "output_planes": n_out, "input_uniform": uniform,
             "interpolation": self.interpolation,
             "left_out_mm": left_out if left_out > _EPS * max(extent, 1.0) else 0.0,
             **({} if uniform else
                {"input_positions": [float(p) for p in self.input_positions]})},
            f"resampled along z by position ({reason}): {nz} planes {steps_txt} -> "
            f"{n_out} planes {self.spacing:g} mm apart ({kind})")
        if left_out > 1e-6 * max(self.spacing, 1.0):
            self.provenance.notes.append(left_out_note(
                self.input_positions, n_out, self.spacing, "z"))

    def _plane(self, j: int) -> np.ndarray:
        return self._cache.get(j)

    def _coefficient(self, j: int) -> np.ndarray:
        """B-spline coefficient plane ``j``: ``sum_k h[k] v[mirror(j + k)]``."""
        got = self._coefs.get(j)
        if got is not None:
            self._coefs.move_to_end(j)
            return got
        nz = self.source.shape[0]
        acc = np.zeros(self.source.shape[1:], np.float64)
        tmp = np.empty_like(acc)
        js = mirror_index(np.arange(j - CUBIC_MARGIN, j + CUBIC_MARGIN + 1), nz)
        for jj, h in zip(js, self._h, strict=True):
            acc += np.multiply(self._plane(int(jj)), h, out=tmp)
        del tmp
        while len(self._coefs) >= 4:  # evict first: at most four are ever held
            self._coefs.popitem(last=False)
        self._coefs[j] = acc
        return acc

    def _read(self, k: int) -> np.ndarray:
        if self.interpolation == "nearest":
            return np.array(self._plane(int(self._nearest[k])), copy=True)
        if self._taps is not None:
            idx, w = self._taps
            get = self._coefficient if self._bspline else self._plane
            out = np.zeros(self.shape[1:], np.float64)
            for r in range(idx.shape[0]):
                if w[r, k] != 0.0:
                    out += w[r, k] * get(int(idx[r, k]))
            return out.astype(self.dtype)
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


def left_out_note(positions: np.ndarray, n_out: int, spacing: float, axis: str) -> str:
    """What a grid of ``n_out`` samples ``spacing`` mm apart leaves out of input samples at
    ``positions`` (mm from the first), and the spacing that would keep all of it."""
    extent = float(positions[-1])
    end = (n_out - 1) * spacing
    lost = [float(p) for p in positions if p > end + 1e-9]
    whole = max(1, math.ceil(extent / spacing - 1e-9))
    shown = ", ".join(f"{p:g}" for p in lost[:4]) + (" ..." if len(lost) > 4 else "")
    return (f"{axis} grid of {n_out} samples {spacing:g} mm apart ends at {end:g} mm: the "
            f"last {extent - end:.4g} mm of the acquired {extent:g} mm "
            f"(input sample(s) at {shown} mm) is left out, as {extent:g} mm is not a whole "
            f"number of {spacing:g} mm steps; a spacing of {extent / whole:.6g} mm keeps all "
            "of it")


class InplaneResample(Stage):
    """Resampling of every plane to a pixel ``spacing`` ``(sy, sx)`` mm or to a ``size``
    ``(Y, X)``, with ``interpolation`` one of :data:`INTERPOLATIONS` (linear: bilinear;
    cubic: the B-spline of the whole plane, as ``map_coordinates(order=3,
    mode="mirror")``; nearest: the closest pixel, the input's dtype).

    With ``spacing`` the output covers the input's extent in whole steps; with ``size``
    the first and last samples of each axis coincide with the input's (so the spacing
    becomes ``(n_in - 1) * s_in / (n_out - 1)``).
    """

    def __init__(self, source: PlaneSource, spacing: tuple[float, float] | None = None,
                 size: tuple[int, int] | None = None, interpolation: str = "linear") -> None:
        super().__init__(source)
        self.interpolation = check_interpolation(interpolation)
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
        self.dtype = work_dtype(source.dtype)
        if self.interpolation == "linear":
            self._wy = linear_weights(np.arange(ny), self.ys)
            self._wx = linear_weights(np.arange(nx), self.xs)
        elif self.interpolation == "nearest":
            self._iy = nearest_indices(np.arange(ny), self.ys)
            self._ix = nearest_indices(np.arange(nx), self.xs)
            self.dtype = np.dtype(source.dtype)
        else:
            self._ty = bspline_taps(self.ys, ny)
            self._tx = bspline_taps(self.xs, nx)
        self.shape = (nz, oy, ox)
        self.geometry = source.geometry.with_(spacing=(sz, ty, tx))
        how = {"linear": "bilinearly", "nearest": "to the nearest pixel",
               "cubic": "by cubic B-spline"}[self.interpolation]
        self.provenance = derive_provenance(
            source, "inplane_resample",
            {"spacing": [ty, tx], "size": [oy, ox], "input_size": [ny, nx],
             "input_spacing": [float(sy), float(sx)],
             "mode": "size" if size is not None else "spacing",
             "interpolation": self.interpolation},
            f"planes resampled {how} from {ny} x {nx} at {sy:g} x {sx:g} mm "
            f"to {oy} x {ox} at {ty:g} x {tx:g} mm")
        if spacing is not None:
            for axis, n_in, s_in, n_out, s_out in (("y", ny, sy, oy, ty), ("x", nx, sx, ox, tx)):
                if (n_in - 1) * s_in - (n_out - 1) * s_out > 1e-6 * max(s_out, 1.0):
                    self.provenance.notes.append(left_out_note(
                        np.arange(n_in) * float(s_in), n_out, s_out, axis))

    def _read(self, k: int) -> np.ndarray:
        plane = self.source.read_plane(k)
        if self.interpolation == "nearest":
            return np.ascontiguousarray(plane[np.ix_(self._iy, self._ix)])
        if self.interpolation == "cubic":
            c = spline_coefficients(spline_coefficients(plane, 0), 1)
            out = apply_taps(c, 0, *self._ty, np.dtype(np.float64))
            return apply_taps(out, 1, *self._tx, self.dtype)
        out = interp_axis(plane, 0, *self._wy, self.dtype)
        return interp_axis(out, 1, *self._wx, self.dtype)
