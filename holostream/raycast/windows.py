"""Window kernels of the gradient and classify passes: plain numpy on a window of data
planes, no storage, no scheduling.

A slab task reads data planes ``a .. a + len(window)`` (its slab plus :func:`window_halo`
planes each side, clamped to the volume) and computes its planes ``k0:k1`` here. Every
output plane depends only on a fixed window of input planes, so results do not depend on
the slab size. Planes outside the volume are the edge planes repeated (clamped indices),
as in :func:`~holostream.raycast.gradient.gradient_plane` (SPEC §2).
"""

from __future__ import annotations

import numpy as np

from holostream.params import ClassifyParams, GradientParams
from holostream.raycast.gradient import box_plane, gradient_plane, magnitude
from holostream.raycast.opacity_kernel import has_table, opacity_from_gradient
from holostream.raycast.transfer import opacity_plane


def _clamp(k: int, nz: int) -> int:
    """Plane index ``k`` clamped to ``0 .. nz - 1``."""
    return min(max(k, 0), nz - 1)


def gradient_window(window: np.ndarray, a: int, k0: int, k1: int, nz: int,
                    spacing: tuple[float, float, float], params: GradientParams) -> np.ndarray:
    """Gradients of planes ``k0:k1`` from ``window`` = data planes ``a:a+len(window)``,
    which must hold planes ``k0 - 1 - r .. k1 + r`` (clamped to the volume; ``r`` the
    smoothing radius). ``(k1 - k0, Y, X, 3)`` float32."""
    r = (params.smooth or 1) // 2
    plane = lambda k: window[_clamp(k, nz) - a]  # noqa: E731
    raw = {k: gradient_plane(plane(k - 1), plane(k), plane(k + 1), k, nz, spacing,
                             params.method)
           for k in range(max(k0 - r, 0), min(k1 + r, nz))}
    if not params.smooth:
        return np.stack([raw[k] for k in range(k0, k1)])
    return np.stack([box_plane([raw[_clamp(j, nz)] for j in range(k - r, k + r + 1)],
                               params.smooth) for k in range(k0, k1)])


def opacity_window(window: np.ndarray, a: int, k0: int, k1: int, nz: int,
                   spacing: tuple[float, float, float], gparams: GradientParams,
                   params: ClassifyParams, g_ref: float | None) -> np.ndarray:
    """Opacities of planes ``k0:k1`` (smoothed if asked) from data planes ``a:...``."""
    ro = (params.smooth_opacity or 1) // 2
    lo, hi = max(k0 - ro, 0), min(k1 + ro, nz)
    grads = gradient_window(window, a, lo, hi, nz, spacing, gparams)
    if has_table(window, params.tf):  # the fused kernel: the same bits, no temporary planes
        ops = {k: opacity_from_gradient(window[k - a], grads[k - lo], params.tf, g_ref)
               for k in range(lo, hi)}
    else:
        mags = magnitude(grads)
        ops = {k: opacity_plane(window[k - a], mags[k - lo], params.tf, g_ref)
               for k in range(lo, hi)}
    if not params.smooth_opacity:
        return np.stack([ops[k] for k in range(k0, k1)])
    return np.stack([box_plane([ops[_clamp(j, nz)] for j in range(k - ro, k + ro + 1)],
                               params.smooth_opacity) for k in range(k0, k1)])


def window_halo(gparams: GradientParams, cparams: ClassifyParams | None = None) -> int:
    """Data planes needed on each side of a slab."""
    return 1 + (gparams.smooth or 0) // 2 + ((cparams.smooth_opacity or 0) // 2 if cparams else 0)
