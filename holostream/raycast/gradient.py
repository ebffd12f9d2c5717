"""Grey-level gradients (SPEC §2; thesis §3.2, Figure 4.3): plain kernels over planes.

The gradient ``∇d`` of the data serves as the surface normal for shading and its
magnitude as the measure of "surfaceness" that scales opacity (Levoy 1988). Gradients
are in value per millimetre with components ordered ``(gx, gy, gz)`` = (∂d/∂x, ∂d/∂y,
∂d/∂z), for a volume indexed ``d[k, j, i]`` (plane, row, column) with spacing
``(sz, sy, sx)`` mm. Borders use one-sided differences. Every kernel sees whole planes and
a fixed window, so results do not depend on how a volume is chunked.

References
----------
W. J. Plesniak, *Volumetric Rendering for Holographic Display of Medical Data*, MIT,
1988: §3.2 (gradients as surface normals), §6.3 and Figure 6.10 (3-D averaging filter).
M. Levoy, "Display of Surfaces from Volume Data", IEEE CG&A 8(3), 1988.
Trousset and Schmitt, 1987, as the thesis cites it in §6.3 for averaging gradients.
I. Sobel and G. Feldman, "A 3x3 isotropic gradient operator for image processing", 1968
(the ``sobel`` method; its 3-D form: S. W. Zucker and R. A. Hummel, "A three-dimensional
edge operator", IEEE PAMI 3(3), 1981).
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np

METHODS = ("central", "forward", "sobel")


@numba.njit(cache=True, inline="always")
def _diff(a: float, b: float, steps: int, h: float) -> float:
    """``(a − b) / (steps·h)``: a difference over ``steps`` samples of spacing ``h`` mm
    (0 where ``steps`` is 0: an axis of one sample has no gradient)."""
    return (a - b) / (steps * h) if steps > 0 else 0.0


@numba.njit(cache=True, nogil=True)
def _gradient_kernel(prev, cur, nxt, k, nz, sz, sy, sx, forward, out):  # noqa: ANN001
    """Central (or forward) differences of plane ``k`` into ``out`` (Y, X, 3), one-sided
    at the borders; float32 arithmetic, serial: Dask runs slabs in parallel."""
    ny, nx = cur.shape
    for j in range(ny):
        for i in range(nx):
            c = np.float32(cur[j, i])
            if forward:
                if i + 1 < nx:
                    gx = _diff(np.float32(cur[j, i + 1]), c, 1, sx)
                else:
                    gx = _diff(c, np.float32(cur[j, i - 1]), 1 if nx > 1 else 0, sx)
                if j + 1 < ny:
                    gy = _diff(np.float32(cur[j + 1, i]), c, 1, sy)
                else:
                    gy = _diff(c, np.float32(cur[j - 1, i]), 1 if ny > 1 else 0, sy)
                if k + 1 < nz:
                    gz = _diff(np.float32(nxt[j, i]), c, 1, sz)
                else:
                    gz = _diff(c, np.float32(prev[j, i]), 1 if nz > 1 else 0, sz)
            else:
                i0, i1 = max(i - 1, 0), min(i + 1, nx - 1)
                j0, j1 = max(j - 1, 0), min(j + 1, ny - 1)
                gx = _diff(np.float32(cur[j, i1]), np.float32(cur[j, i0]), i1 - i0, sx)
                gy = _diff(np.float32(cur[j1, i]), np.float32(cur[j0, i]), j1 - j0, sy)
                a = np.float32(prev[j, i]) if k > 0 else c
                b = np.float32(nxt[j, i]) if k < nz - 1 else c
                gz = _diff(b, a, min(k + 1, nz - 1) - max(k - 1, 0), sz)
            out[j, i, 0] = gx
            out[j, i, 1] = gy
            out[j, i, 2] = gz


@numba.njit(cache=True, nogil=True)
def _magnitude_kernel(grad, out):  # noqa: ANN001
    """``out[j, i] = sqrt(gx² + gy² + gz²)`` of ``grad`` (P, X, 3), in its dtype."""
    ny, nx = out.shape
    for j in range(ny):
        for i in range(nx):
            gx, gy, gz = grad[j, i, 0], grad[j, i, 1], grad[j, i, 2]
            out[j, i] = np.sqrt(gx * gx + gy * gy + gz * gz)


def gradient_plane(prev: np.ndarray, cur: np.ndarray, nxt: np.ndarray, k: int, nz: int,
                   spacing: Sequence[float], method: str = "central") -> np.ndarray:
    """The gradient of one plane by central (or forward) differences.

    Central differences (SPEC §2, thesis §3.2), for the voxel ``(k, j, i)``::

        gx = (d[k, j, i+1] − d[k, j, i−1]) / (2·sx)
        gy = (d[k, j+1, i] − d[k, j−1, i]) / (2·sy)
        gz = (d[k+1, j, i] − d[k−1, j, i]) / (2·sz)

    and at a border the one-sided difference over one spacing (``(d[i+1] − d[i]) / sx``
    at ``i = 0``). Forward differences use ``(d[i+1] − d[i]) / sx`` (backward at the last
    sample), the thesis's option for data that are already smooth.

    Parameters
    ----------
    prev, cur, nxt : ndarray
        Planes ``k − 1``, ``k``, ``k + 1`` (Y, X); pass ``cur`` again where a neighbour
        does not exist.
    k, nz : int
        The plane's index and the volume's number of planes (for the borders).
    spacing : (sz, sy, sx)
        Voxel spacing in mm.
    method : {"central", "forward", "sobel"}
        ``"sobel"``: :func:`sobel_plane`, smooth across voxel boundaries.

    Returns
    -------
    ndarray
        ``(Y, X, 3)`` float32 ``(gx, gy, gz)`` in data value per mm. The arithmetic is
        float32: differences are exact for data of up to 24 bits.

    Examples
    --------
    >>> ramp = np.arange(4, dtype=np.float32).reshape(1, 4) * 10  # 10 per column
    >>> gradient_plane(ramp, ramp, ramp, 0, 1, (1.0, 1.0, 2.0))[0, :, 0]
    array([5., 5., 5., 5.], dtype=float32)
    """
    if method not in METHODS:
        raise ValueError(f"unknown gradient method {method!r}")
    if method == "sobel":
        return sobel_plane(prev, cur, nxt, k, nz, spacing)
    sz, sy, sx = (np.float32(s) for s in spacing)
    out = np.empty((*cur.shape, 3), np.float32)
    _gradient_kernel(prev, cur, nxt, int(k), int(nz), sz, sy, sx, method == "forward", out)
    return out


def _smooth121(a: np.ndarray, axis: int) -> np.ndarray:
    """``(a[i−1] + 2·a[i] + a[i+1]) / 4`` along ``axis`` of a 2-D float32 array, the edge
    sample repeated at the borders (scipy.ndimage's mode ``"nearest"``)."""
    if a.shape[axis] == 1:
        return a
    p = np.concatenate([np.take(a, [0], axis), a, np.take(a, [-1], axis)], axis=axis)
    lo = np.take(p, range(0, a.shape[axis]), axis)
    mid = np.take(p, range(1, a.shape[axis] + 1), axis)
    hi = np.take(p, range(2, a.shape[axis] + 2), axis)
    return ((lo + hi) + np.float32(2) * mid) * np.float32(0.25)


def sobel_plane(prev: np.ndarray, cur: np.ndarray, nxt: np.ndarray, k: int, nz: int,
                spacing: Sequence[float]) -> np.ndarray:
    """The gradient of one plane by the 3-D Sobel (Sobel–Feldman) operator: the central
    difference along each axis, smoothed by ``[1, 2, 1] / 4`` along the other two::

        gx = S_z S_y D_x d,   gy = S_z S_x D_y d,   gz = S_y S_x D_z d
        D_x d = (d[i+1] − d[i−1]) / (2·sx),   S_y d = (d[j−1] + 2·d[j] + d[j+1]) / 4

    so in the interior ``gx = scipy.ndimage.sobel(d, axis=x) / (32·sx)``. The smoothing
    across the derivative's direction averages the slopes of neighbouring voxel rows,
    so the estimate varies smoothly across voxel boundaries where central differences
    of interpolated data step. ``D`` is :func:`gradient_plane`'s central difference (one-sided at a
    border); ``S`` repeats the edge sample; the neighbour planes of a border plane are
    the plane itself (``prev``/``nxt`` = ``cur``), as for the central differences. Same
    window of three planes, float32, the same for every chunking."""
    central = gradient_plane(prev, cur, nxt, k, nz, spacing)
    # in-plane differences of the neighbour planes (their z component is not used)
    below = gradient_plane(prev, prev, prev, 0, 1, spacing)
    above = gradient_plane(nxt, nxt, nxt, 0, 1, spacing)
    out = np.empty_like(central)
    for c, across in ((0, 0), (1, 1)):  # gx smoothed along y (rows), gy along x (columns)
        zs = (below[..., c] + above[..., c]) + np.float32(2) * central[..., c]
        out[..., c] = _smooth121(zs * np.float32(0.25), across)
    out[..., 2] = _smooth121(_smooth121(central[..., 2], 0), 1)
    return out


def box_plane(window: Sequence[np.ndarray], size: int) -> np.ndarray:
    """The 3-D box average of the centre plane of a window (thesis §6.3, Figure 6.10).

    ``out[j, i] = (1/n³)·Σ_{|dk|,|dj|,|di| ≤ n//2} p[k+dk, j+dj, i+di]`` for ``n = size``,
    the averaging filter the thesis applies to gradients (after Trousset and Schmitt
    1987) or, better for surface detail, to opacities. Borders repeat the edge sample
    (scipy.ndimage's mode ``"nearest"``).

    Parameters
    ----------
    window : sequence of ndarray
        ``size`` planes ``k − n//2 … k + n//2``, already clamped at the volume's borders;
        ``(Y, X)`` planes or ``(Y, X, C)`` (each component averaged separately).
    size : {3, 5}

    Returns
    -------
    ndarray
        The averaged centre plane, float32 (summed in float64, planes in a fixed order, so
        the result does not depend on chunking).
    """
    if len(window) != size:
        raise ValueError("box window must hold `size` planes")
    acc = np.zeros(window[0].shape, np.float64)
    for p in window:  # fixed order: independent of chunking
        acc += p
    acc /= size
    from scipy import ndimage  # only smoothing needs it (~25 MiB of imports)

    sizes = (size, size) + (1,) * (acc.ndim - 2)
    return ndimage.uniform_filter(acc, size=sizes, mode="nearest").astype(np.float32)


def magnitude(grad: np.ndarray) -> np.ndarray:
    """The gradient magnitude ``|∇d| = sqrt(gx² + gy² + gz²)``, value per mm.

    ``grad`` is ``(..., 3)`` (any leading shape, e.g. ``(Y, X, 3)``); returns float32 of
    ``grad.shape[:-1]``, computed in float32.

    Examples
    --------
    >>> magnitude(np.array([[3.0, 4.0, 0.0]], np.float32))
    array([5.], dtype=float32)
    """
    g = np.ascontiguousarray(grad, dtype=np.float32)
    flat = g.reshape(-1, g.shape[-2], 3) if g.ndim >= 3 else g.reshape(1, -1, 3)
    out = np.empty(flat.shape[:2], np.float32)
    _magnitude_kernel(flat, out)
    return out.reshape(g.shape[:-1])


def gradient_volume(volume: np.ndarray, spacing: Sequence[float], method: str = "central",
                    smooth: int | None = None) -> np.ndarray:
    """The gradient of a whole volume held in memory: :func:`gradient_plane` for every
    plane, then, if ``smooth`` (3 or 5) is given, :func:`box_plane` over the gradient
    planes (clamped at the borders). Returns ``(Z, Y, X, 3)`` float32, value per mm; the
    same kernels as the out-of-core pass, for small volumes and tests."""
    nz = volume.shape[0]
    grads = [gradient_plane(volume[max(k - 1, 0)], volume[k], volume[min(k + 1, nz - 1)], k,
                            nz, spacing, method) for k in range(nz)]
    if not smooth:
        return np.stack(grads)
    r = smooth // 2
    return np.stack([box_plane([grads[min(max(j, 0), nz - 1)] for j in range(k - r, k + r + 1)],
                               smooth) for k in range(nz)])
