"""Grey-level gradients (SPEC §2): plain kernels over a window of planes.

Gradients are in value per millimetre with components ordered ``(gx, gy, gz)``
(∂d/∂x, ∂d/∂y, ∂d/∂z). Borders use one-sided differences. Every kernel sees whole
planes and a fixed window, so results do not depend on how a volume is chunked.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np

METHODS = ("central", "forward")


@numba.njit(cache=True, inline="always")
def _diff(a: float, b: float, steps: int, h: float) -> float:
    return (a - b) / (steps * h) if steps > 0 else 0.0


@numba.njit(cache=True)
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


@numba.njit(cache=True)
def _magnitude_kernel(grad, out):  # noqa: ANN001
    ny, nx = out.shape
    for j in range(ny):
        for i in range(nx):
            gx, gy, gz = grad[j, i, 0], grad[j, i, 1], grad[j, i, 2]
            out[j, i] = np.sqrt(gx * gx + gy * gy + gz * gz)


def gradient_plane(prev: np.ndarray, cur: np.ndarray, nxt: np.ndarray, k: int, nz: int,
                   spacing: Sequence[float], method: str = "central") -> np.ndarray:
    """The gradient of plane ``k`` of ``nz`` from planes ``k-1, k, k+1`` (pass ``cur``
    again where a neighbour does not exist): central differences ½(d[i+1] − d[i−1]) (or
    forward d[i+1] − d[i]), one-sided at the borders, divided by the spacing. Returns
    ``(Y, X, 3)`` float32 ordered (gx, gy, gz); float32 arithmetic, exact differences for
    data of up to 24 bits."""
    if method not in METHODS:
        raise ValueError(f"unknown gradient method {method!r}")
    sz, sy, sx = (np.float32(s) for s in spacing)
    out = np.empty((*cur.shape, 3), np.float32)
    _gradient_kernel(prev, cur, nxt, int(k), int(nz), sz, sy, sx, method == "forward", out)
    return out


def box_plane(window: Sequence[np.ndarray], size: int) -> np.ndarray:
    """The 3-D box average (``size`` 3 or 5, border mode 'nearest') of the centre plane of
    ``window``: ``size`` planes already clamped at the volume's borders. Works on
    ``(Y, X)`` planes and on ``(Y, X, C)`` planes (each component separately)."""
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
    """``|∇d|`` of ``(..., Y, X, 3)`` gradients, float32."""
    g = np.ascontiguousarray(grad, dtype=np.float32)
    flat = g.reshape(-1, g.shape[-2], 3) if g.ndim >= 3 else g.reshape(1, -1, 3)
    out = np.empty(flat.shape[:2], np.float32)
    _magnitude_kernel(flat, out)
    return out.reshape(g.shape[:-1])


def gradient_volume(volume: np.ndarray, spacing: Sequence[float], method: str = "central",
                    smooth: int | None = None) -> np.ndarray:
    """The whole gradient volume in memory, plane by plane with the same kernels (small
    volumes and tests)."""
    nz = volume.shape[0]
    grads = [gradient_plane(volume[max(k - 1, 0)], volume[k], volume[min(k + 1, nz - 1)], k,
                            nz, spacing, method) for k in range(nz)]
    if not smooth:
        return np.stack(grads)
    r = smooth // 2
    return np.stack([box_plane([grads[min(max(j, 0), nz - 1)] for j in range(k - r, k + r + 1)],
                               smooth) for k in range(nz)])
