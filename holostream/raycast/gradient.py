"""Grey-level gradients (SPEC §2): plain kernels over a window of planes.

Gradients are in value per millimetre with components ordered ``(gx, gy, gz)``
(∂d/∂x, ∂d/∂y, ∂d/∂z). Borders use one-sided differences. Every kernel sees whole
planes and a fixed window, so results do not depend on how a volume is chunked.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import ndimage

METHODS = ("central", "forward")


def _inplane(plane: np.ndarray, axis: int, step: float, method: str) -> np.ndarray:
    n = plane.shape[axis]
    if n < 2:
        return np.zeros(plane.shape, np.float32)
    if method == "central":
        return np.gradient(plane, np.float32(step), axis=axis).astype(np.float32, copy=False)
    d = np.diff(plane, axis=axis)
    last = np.take(d, [-1], axis=axis)  # backward difference at the far border
    return (np.concatenate([d, last], axis=axis) / np.float32(step)).astype(np.float32,
                                                                             copy=False)


def gradient_plane(prev: np.ndarray, cur: np.ndarray, nxt: np.ndarray, k: int, nz: int,
                   spacing: Sequence[float], method: str = "central") -> np.ndarray:
    """The gradient of plane ``k`` of ``nz`` from planes ``k-1, k, k+1`` (clamped at the
    borders: pass ``cur`` again where a neighbour does not exist). Returns ``(Y, X, 3)``
    float32."""
    sz, sy, sx = (float(s) for s in spacing)
    c = cur.astype(np.float32, copy=False)  # exact for data of up to 24 bits
    out = np.empty((*cur.shape, 3), np.float32)
    out[..., 0] = _inplane(c, 1, sx, method)
    out[..., 1] = _inplane(c, 0, sy, method)
    if nz < 2:
        out[..., 2] = 0.0
    elif method == "central":
        lo, hi = max(k - 1, 0), min(k + 1, nz - 1)
        a = prev if k > 0 else cur
        b = nxt if k < nz - 1 else cur
        out[..., 2] = (b.astype(np.float32) - a) / np.float32((hi - lo) * sz)
    elif k < nz - 1:
        out[..., 2] = (nxt.astype(np.float32) - c) / np.float32(sz)
    else:
        out[..., 2] = (c - prev) / np.float32(sz)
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
    sizes = (size, size) + (1,) * (acc.ndim - 2)
    return ndimage.uniform_filter(acc, size=sizes, mode="nearest").astype(np.float32)


def magnitude(grad: np.ndarray) -> np.ndarray:
    """``|∇d|`` of ``(..., 3)`` gradients, float32."""
    g = grad.astype(np.float32, copy=False)
    return np.sqrt(g[..., 0] ** 2 + g[..., 1] ** 2 + g[..., 2] ** 2)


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
