"""The voxel-shading arithmetic of :mod:`holostream.raycast.shading` as numba functions.

These are the formulas of :mod:`holostream.raycast.shading`'s docstring (SPEC §4, Levoy
1988, after Phong 1975), evaluated per voxel and view by the sweep kernel
(:mod:`holostream.raycast.kernel`), which inlines them. They live apart from the
parameter classes so that reading parameters (:mod:`holostream.params`) does not load
numba.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from holostream.raycast.shading import GRADIENT_EPSILON

# --------------------------------------------------------------------------- voxel shading
# Plain numba functions, inlined into the sweep kernel (holostream.raycast.kernel), which
# keeps, per voxel, the view-independent terms in three arrays indexed ``[..., s, col]``
# (``s`` a plane slot, ``col`` a column) and evaluates the view-dependent rest per view.
# numba's cache does not notice edits here (its documented limit: changes to symbols
# defined in another file do not invalidate a cached function): after changing these
# functions, clear holostream/raycast/__pycache__ (or touch kernel.py).


class PhongCoefficients(NamedTuple):
    """The scalar coefficients of :class:`PackedShading`, for :func:`phong_colour` (a
    record without arrays: one of arrays passed to an inlined numba function in a loop
    costs reference-count updates of each array)."""

    k_d: float
    """Diffuse coefficient ``K_D``."""
    k_s: float
    """Specular coefficient ``K_S``."""
    n: float
    """Specular exponent ``n``."""
    n_int: int
    """``n`` when it is a whole number ≤ 1024 (power by squaring), else −1."""
    has_head: bool
    """Whether there is a headlight."""
    head: tuple[float, float, float]
    """Summed RGB colour of the headlights."""


class PackedShading(NamedTuple):
    """A :class:`Shading` flattened for the sweep kernel (built by the kernel's wrapper).

    Lights other than headlights are listed in ``kind``, ``rgb``, ``vector``: kind 0 is a
    directional light whose ``vector`` is the unit vector toward it; kind 1 a point light
    whose ``vector`` is its position in volume millimetres (origin at voxel (0, 0, 0)).
    Headlights (``L = V``) are summed into ``head``.
    """

    ambient: np.ndarray
    """``I_A·K_A`` per channel, (3,) float64."""
    head: np.ndarray
    """Summed RGB colour of the headlights, (3,) float64."""
    kind: np.ndarray
    """(L,) int64: 0 directional, 1 point."""
    rgb: np.ndarray
    """(L, 3) float64 light colours ``c_l``."""
    vector: np.ndarray
    """(L, 3) float64: unit direction toward the light, or the light's position in mm."""
    k_d: float
    """Diffuse coefficient ``K_D``."""
    k_s: float
    """Specular coefficient ``K_S``."""
    n: float
    """Specular exponent ``n``."""
    n_int: int
    """``n`` when it is a whole number ≤ 1024 (power by squaring), else −1."""
    has_head: bool
    """Whether there is a headlight."""
    depth_cue: bool
    """Whether depth cueing is on."""
    cue_scale: float
    """``D + K`` (viewing distance plus the depth-cue constant), mm."""
    cue_k: float
    """The depth-cue constant ``K``, mm (0 when depth cueing is off)."""


@njit(cache=True, inline="always")
def specular_power(x: float, n: float, n_int: int) -> float:
    """``x**n`` for ``x ≥ 0``, by repeated squaring when ``n`` is a whole number.

    Parameters
    ----------
    x : float
        The base, ``max(0, R·V)`` (dimensionless, in [0, 1]).
    n : float
        The specular exponent (Phong 1975's shininess).
    n_int : int
        ``n`` as an integer when it is a whole number, else −1 (then ``x**n``).

    Returns
    -------
    float
        ``x**n``; ``0**0`` is 1. For whole ``n`` the product of squarings can differ from
        ``pow`` in the last bit, so the kernel and its tests use this one function.

    Examples
    --------
    >>> specular_power(0.5, 3.0, 3)
    0.125
    """
    if n_int < 0:
        return x**n
    result = 1.0
    base = x
    e = n_int
    while e > 0:
        if e & 1:
            result *= base
        base *= base
        e >>= 1
    return result


@njit(cache=True, inline="always")
def light_direction(kind: int, lx: float, ly: float, lz: float, px: float, py: float,
                    pz: float) -> tuple[float, float, float]:
    """The unit vector ``L`` from the voxel at ``(px, py, pz)`` mm toward a light.

    ``kind`` and ``(lx, ly, lz)`` are one row of :class:`PackedShading`'s ``kind`` and
    ``vector``: a directional light's vector is returned as it is (already unit length);
    for a point light at ``p_l``, ``L = (p_l − p) / |p_l − p|`` (``p_l − p`` where that is
    0). Scalars only: see :class:`PhongCoefficients` on arrays in inlined functions.
    """
    if kind != 0:  # a point light
        lx -= px
        ly -= py
        lz -= pz
        ll = math.sqrt(lx * lx + ly * ly + lz * lz)
        if ll > 0.0:
            lx, ly, lz = lx / ll, ly / ll, lz / ll
    return lx, ly, lz


@njit(cache=True, inline="always")
def unit_normal(gx: float, gy: float, gz: float) -> tuple[bool, float, float, float]:
    """The surface normal ``N = ∇d / |∇d|`` of a voxel (thesis §3.2, after Levoy 1988).

    ``(gx, gy, gz)`` is the gradient in value per mm. Returns ``(True, nx, ny, nz)``, or
    ``(False, 0, 0, 0)`` where ``|∇d| < GRADIENT_EPSILON`` (or is NaN): such a voxel is
    not a surface and gets the ambient term alone.

    Examples
    --------
    >>> unit_normal(0.0, 3.0, 4.0)
    (True, 0.0, 0.6, 0.8)
    """
    mag = math.sqrt(gx * gx + gy * gy + gz * gz)
    if mag >= GRADIENT_EPSILON:
        return True, gx / mag, gy / mag, gz / mag
    return False, 0.0, 0.0, 0.0


@njit(cache=True, inline="always")
def phong_terms(nx: float, ny: float, nz: float, px: float, py: float, pz: float,
                kind: np.ndarray, rgb: np.ndarray, vector: np.ndarray, k_d: float,
                normal: np.ndarray, diffuse: np.ndarray, reflect: np.ndarray, s: int,
                col: int) -> None:
    """The view-independent Phong terms of one voxel, shared by every view.

    With the unit normal ``N`` (:func:`unit_normal`) and, per light ``l``, ``L_l`` from
    :func:`light_direction`, this stores

    - ``normal[s, col] = N``;
    - ``diffuse[0, s, col] = Σ_l c_l·K_D·max(0, N·L_l)`` (the normal as is) and
      ``diffuse[1, s, col] = Σ_l c_l·K_D·max(0, −N·L_l)`` (the normal flipped, for the
      two-sided lighting of :func:`phong_colour`);
    - ``reflect[s, col, l] = R_l = 2(N·L_l)N − L_l``, the mirror direction of ``L_l``.

    Parameters
    ----------
    nx, ny, nz : float
        The unit normal ``N``.
    px, py, pz : float
        The voxel's position in mm (``(col·sx, row·sy, plane·sz)``), for point lights.
    kind, rgb, vector : ndarray
        The lights, as in :class:`PackedShading`.
    k_d : float
        The diffuse coefficient ``K_D``.
    normal, diffuse, reflect : ndarray
        float64 outputs, shapes ``(S, X, 3)``, ``(2, S, X, 3)``, ``(S, X, L, 3)``.
    s, col : int
        The slot and column written.
    """
    normal[s, col, 0] = nx
    normal[s, col, 1] = ny
    normal[s, col, 2] = nz
    for ch in range(3):
        diffuse[0, s, col, ch] = 0.0
        diffuse[1, s, col, ch] = 0.0
    for li in range(kind.shape[0]):
        lx, ly, lz = light_direction(kind[li], vector[li, 0], vector[li, 1], vector[li, 2],
                                     px, py, pz)
        nl = nx * lx + ny * ly + nz * lz
        reflect[s, col, li, 0] = 2.0 * nl * nx - lx
        reflect[s, col, li, 1] = 2.0 * nl * ny - ly
        reflect[s, col, li, 2] = 2.0 * nl * nz - lz
        for ch in range(3):
            if nl > 0.0:
                diffuse[0, s, col, ch] += rgb[li, ch] * k_d * nl
            elif nl < 0.0:
                diffuse[1, s, col, ch] -= rgb[li, ch] * k_d * nl


@njit(cache=True, inline="always")
def phong_colour(normal: np.ndarray, diffuse: np.ndarray, reflect: np.ndarray, s: int,
                 col: int, vx: float, vy: float, vz: float, rgb: np.ndarray,
                 phong: PhongCoefficients) -> tuple[float, float, float]:
    """The lit part of a voxel's Phong colour for one view, before depth cueing.

    From the terms of :func:`phong_terms`, the unit vector ``V = (vx, vy, vz)`` toward the
    eye, the light colours ``rgb`` (L, 3) and the coefficients ``phong`` (with the summed
    headlight colour ``c_head``),

    ``I_lit = Σ_l c_l·(K_D·max(0, N'·L_l) + K_S·max(0, R_l·V)^n)``
    ``      + c_head·(K_D·|N·V| + K_S·max(0, 2(N·V)² − 1)^n)``

    with ``N' = N`` where ``N·V ≥ 0`` and ``−N`` otherwise (two-sided lighting, SPEC §4),
    and a headlight's ``L = V``, whose reflection gives ``R·V = 2(N·V)² − 1``. Phong's
    model (B. T. Phong, "Illumination for computer generated pictures", CACM 18(6),
    1975) as the thesis applies it per voxel (§3.5), after Levoy 1988 (whose shading
    formula writes the specular term with a half-way vector ``H``; the thesis, and
    this code, use ``R·V``).

    ``R_l·V`` does not change with the flip, so the specular term is the same on both
    sides. Returns the RGB triple (float64, light-colour units); the caller adds the
    ambient term ``I_A·K_A`` after the depth cue (:func:`depth_cue`).
    """
    nv = normal[s, col, 0] * vx + normal[s, col, 1] * vy + normal[s, col, 2] * vz
    side = 1 if nv < 0.0 else 0  # two-sided: N faces the eye
    d0 = diffuse[side, s, col, 0]
    d1 = diffuse[side, s, col, 1]
    d2 = diffuse[side, s, col, 2]
    spec_at_zero = phong.n == 0.0  # max(0, R·V)^0 = 1 even where R·V ≤ 0
    for li in range(rgb.shape[0]):
        rv = (reflect[s, col, li, 0] * vx + reflect[s, col, li, 1] * vy
              + reflect[s, col, li, 2] * vz)
        if rv > 0.0 or spec_at_zero:
            sp = phong.k_s * specular_power(max(rv, 0.0), phong.n, phong.n_int)
            d0 += rgb[li, 0] * sp
            d1 += rgb[li, 1] * sp
            d2 += rgb[li, 2] * sp
    if phong.has_head:  # L = V
        rv = 2.0 * nv * nv - 1.0
        sp = phong.k_d * abs(nv)
        if rv > 0.0 or spec_at_zero:
            sp += phong.k_s * specular_power(max(rv, 0.0), phong.n, phong.n_int)
        d0 += phong.head[0] * sp
        d1 += phong.head[1] * sp
        d2 += phong.head[2] * sp
    return d0, d1, d2


@njit(cache=True, inline="always")
def depth_cue(d_eye: float, cue_scale: float, cue_k: float) -> float:
    """The depth-cue factor ``f_dc = (D + K) / (d_eye + K)`` (see the module docstring).

    ``d_eye`` is the voxel's distance from the eye along the view's rays, mm; ``D`` the
    viewing distance and ``K = cue_k`` the depth-cue constant, ``cue_scale = D + K``
    (SPEC §4's ``1/(d_eye + K)``,
    normalised to 1 at ``d_eye = D``). The kernel checks beforehand that
    ``d_eye + K > 0`` over the whole volume.

    Examples
    --------
    With ``D = 500`` and ``K = 0``, a voxel 550 mm from the eye gets 500/550 ≈ 0.909.
    """
    return cue_scale / (d_eye + cue_k)


