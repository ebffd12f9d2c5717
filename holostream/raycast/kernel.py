"""The sweep kernel: advance the rays of a group of views through a slab of planes.

This is the numerical core of the renderer (SPEC §5, DESIGN "The sweep"): plain
functions over arrays, no storage and no scheduling.

Sampling. A volume of ``Z`` planes has the global samples ``j = 0 … (Z − 1)·S``
(``S`` = samples per voxel) at depths ``t_j = j / S`` plane units, ``z = t_j·sz``. Sample
``j`` lies in the plane pair ``k = j // S`` with fraction ``w = (j − k·S) / S``; the last
sample (``k = Z − 1``) uses plane ``Z − 1`` alone. A call of :func:`sweep_slab` with the
planes ``[k0, k0 + P)`` processes the samples of the pairs ``k0 … k0 + P − 2`` (plus the
last sample if the slab holds the last plane) that also lie in ``sample_range``; a
whole render therefore visits slabs that overlap by one plane, front to back. Every
position is computed from global indices, and state is rounded to float32 after every
sample, so results are bit-identical however the work is split (views, rows, slabs,
sample ranges).

Per sample: the ray's ``x = x0 + col·dx + (z − z_c)·dxdz`` gives column ``i = floor(x/sx)``
and fraction ``f``; opacity and colour are bilinear in ``(x, z)`` over the voxels
``a1, a2`` (plane ``k``, columns ``i, i + 1``) and ``b1, b2`` (plane ``k + 1``); columns
outside ``[0, X − 1]`` have opacity 0 and colour 0. With opacity correction
``α_s = 1 − (1 − α)^(path/S)`` (``path`` = ray length per unit depth, so the exponent is
``ℓ/sz`` for the segment ``ℓ = (sz/S)·path`` of one sample step); without it ``α_s = α``.
Compositing is front to back, ``C ← C + (1 − A)·α_s·c``, ``A ← A + (1 − A)·α_s``, and a ray
is left alone once ``A ≥ a_max``.

Work skipped without changing any result: rows and plane pairs that occupancy shows
empty (occupancy must include every column with opacity > 0; wider is safe), columns
whose rays pass no run of non-empty voxels, terminated rays (a union-find over live
columns), and samples whose four voxels have zero opacity. Voxel colours
(:mod:`holostream.raycast.shading`) are computed on demand, per view, for the voxels that
live rays sample, and kept while the view's rays are near that plane (never as a
volume); the view-independent part (normal, diffuse sums, reflection vectors) is shared
by all views of a group. See ``docs/perf-notes.md`` ("Sweep kernel") for measurements.

Parallelism: items are (row, group of views), dealt cyclically to blocks run by numba's
``prange``. A worker's scratch is about ``COLOUR_CACHE_BYTES`` plus ``O(X + W)`` per
view; run one call at a time per process (the call itself uses every numba thread).

Structure: :func:`sweep_slab` checks and packs its arguments into small records
(``_Slab``, ``_Rays``, ``_March`` and :class:`~holostream.raycast.phong.PackedShading`)
for ``_sweep`` (the ``prange`` over blocks), whose ``_block`` loops over items, plane
pairs, views and sample depths. Per plane pair: the occupied columns
(``_occupied_columns``), the runs of non-empty voxels (``_nonempty_runs``) and, once per
row, the live-ray union-find (``_init_live_rays``, ``_next_live``). Each depth then has
three passes: the live rays near the runs and their corrected opacities
(``_live_samples``, ``_interpolated_opacity``; :mod:`~holostream.raycast.opacity_correction`
in a loop LLVM vectorises), the view's
colours of the voxels they sample, cached per plane (``unit_normal`` and
``phong_terms`` once for all views, ``_lit_colour`` with ``phong_colour`` and
``depth_cue`` per view), and compositing (``_composite``). Helpers are inlined by numba
(``inline="always"``); see ``_block`` on why they take arrays one by one.

References
----------
W. J. Plesniak, *Volumetric Rendering for Holographic Display of Medical Data*, MIT,
1988: §4.2 (ray tracing, the sweep, Figures 4.6 and 4.7: bilinear interpolation),
§4.3 (views for the stereogram). M. Levoy, "Display of Surfaces from Volume Data", IEEE
CG&A 8(3), 1988 (front-to-back compositing, ray termination). The opacity correction is
not in the thesis (SPEC §5).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from typing import NamedTuple

import numba
import numpy as np
from numba import njit, prange

from holostream.errors import ParameterError
from holostream.params import A_MAX, SLAB_PLANES
from holostream.raycast.camera import Camera
from holostream.raycast.opacity_correction import corrected_opacity
from holostream.raycast.phong import (
    PackedShading,
    PhongCoefficients,
    depth_cue,
    phong_colour,
    phong_terms,
    unit_normal,
)
from holostream.raycast.shading import Shading

COLOUR_CACHE_BYTES = 4 << 20
"""Bound on a worker's per-view colour cache; it limits how many views share one pass."""


def sample_count(planes: int, samples_per_voxel: int) -> int:
    """The number of global sample depths of a volume, ``(Z − 1)·S + 1``.

    Samples ``j = 0 … (Z − 1)·S`` lie at depths ``j / S`` plane units: ``S`` per plane
    interval plus the last plane.

    Examples
    --------
    >>> sample_count(174, 2)
    347
    """
    return (planes - 1) * samples_per_voxel + 1


def occupancy_of(opacity: np.ndarray) -> np.ndarray:
    """Per plane and row of an opacity volume ``(Z, Y, X)``, the first and last column with
    opacity > 0, or ``(−1, −1)`` for an empty row: int32 ``(Z, Y, 2)``.

    The kernel skips the rows of a plane pair that are empty in both planes and the
    columns outside these ranges; :func:`holostream.raycast.transfer.occupancy_rows` is
    the same per plane.
    """
    nonzero = np.asarray(opacity) > 0
    found = nonzero.any(axis=2)
    first = np.where(found, nonzero.argmax(axis=2), -1)
    last = np.where(found, nonzero.shape[2] - 1 - nonzero[:, :, ::-1].argmax(axis=2), -1)
    return np.stack([first, last], axis=-1).astype(np.int32)


# --------------------------------------------------------------------------- kernel
# The sweep is ``_sweep`` (a prange over blocks) → ``_block`` (the items of one block),
# whose loops over rows, plane pairs, views and sample depths call the helpers below. The
# helpers are inlined into ``_block`` by numba (``inline="always"``): an array passed to
# a function numba does not inline costs two atomic reference-count updates per call,
# which once took 70 % of the sweep's time (docs/perf-notes.md, "Sweep kernel").


class _Slab(NamedTuple):
    """The planes of one :func:`sweep_slab` call and where they lie in the volume."""

    opacity: np.ndarray  # (P, H, X) float32
    gradient: np.ndarray  # (P, H, X, 3) float32, value per mm
    occupancy: np.ndarray  # (P, H, 2) int32: first and last column with opacity > 0
    tissue: np.ndarray  # (P, H, X) int32 index into tissue_rgb, or (1, 1, 1) unused
    tissue_rgb: np.ndarray  # (m, 3) float64
    use_tissue: bool
    first_plane: int  # k0: global index of plane 0 of the slab
    first_row: int  # r0: global index of row 0
    planes: int  # Z, the volume's planes
    sz: float  # spacing, mm
    sy: float
    sx: float


class _Rays(NamedTuple):
    """Per view ``v``, the straight rays of :class:`~holostream.raycast.camera.Camera`."""

    x0: np.ndarray  # (V,) x of column 0's ray at z = z_c, mm
    dx: np.ndarray  # (V,) x step between columns, mm
    dxdz: np.ndarray  # (V,) the rays' slope dx/dz
    to_eye: np.ndarray  # (V, 3) unit vector toward the eye
    eye_plane: np.ndarray  # (V, 3) d_eye = e0 + e1·(x − x_c) + e2·(z − z_c)
    path: np.ndarray  # (V,) ray length per unit depth
    z_c: float
    x_c: float


class _March(NamedTuple):
    """What to sample and how to composite."""

    samples_per_voxel: int  # S
    correct: bool  # opacity correction
    a_max: float  # a ray stops once its coverage reaches a_max
    j_start: int  # the global samples [j_start, j_stop) of this call
    j_stop: int


class _Pair(NamedTuple):
    """The plane pair ``k, k + 1`` a sample depth lies in (``single``: plane ``k`` alone)."""

    k: int  # global index of the front plane
    ka: int  # slab index of the front plane
    kb: int  # slab index of the back plane (= ka when single)
    k_b: int  # global index of the back plane (= k when single)
    slot_a: int  # cache slot of the front plane: k & 1
    slot_b: int  # cache slot of the back plane
    single: bool  # the last plane of the volume: no back plane


@njit(cache=True, inline="always")
def _occupied_columns(occ: np.ndarray, pair: _Pair, r: int) -> tuple[int, int]:
    """The first and last column with opacity > 0 in either plane of the pair (row ``r``),
    from the occupancy; ``(−1, −1)`` if both planes are empty in that row."""
    lo_col, hi_col = occ[pair.ka, r, 0], occ[pair.ka, r, 1]
    if not pair.single and occ[pair.kb, r, 0] >= 0:
        if lo_col < 0:
            lo_col, hi_col = occ[pair.kb, r, 0], occ[pair.kb, r, 1]
        else:
            lo_col = min(lo_col, occ[pair.kb, r, 0])
            hi_col = max(hi_col, occ[pair.kb, r, 1])
    return lo_col, hi_col


@njit(cache=True, inline="always")
def _nonempty_runs(opac: np.ndarray, pair: _Pair, r: int, lo_col: int, hi_col: int,
                   sx: float, run_lo: np.ndarray, run_hi: np.ndarray) -> int:
    """The runs of columns with opacity > 0 in either plane of the pair (gaps ≤ 2 columns
    merged), as x ranges in mm widened by one column each side: a sample sees a run only
    while its x lies inside ``[run_lo, run_hi]``. Returns the number of runs."""
    n_runs = 0
    last_nz = -10
    for ii in range(lo_col, hi_col + 1):
        if opac[pair.ka, r, ii] > 0 or (not pair.single and opac[pair.kb, r, ii] > 0):
            if n_runs > 0 and ii - last_nz <= 3:
                run_hi[n_runs - 1] = (ii + 1) * sx
            else:
                run_lo[n_runs] = (ii - 1) * sx
                run_hi[n_runs] = (ii + 1) * sx
                n_runs += 1
            last_nz = ii
    return n_runs


@njit(cache=True, inline="always")
def _init_live_rays(nxt: np.ndarray, coverage: np.ndarray, va: int, vb: int, r: int,
                    a_max: float) -> None:
    """The "next live ray" union-find of row ``r`` for views ``va … vb − 1``: column ``c``
    points to itself while its ray is live (coverage < a_max), else to ``c + 1``; the
    sentinel ``nxt[·, W] = W`` ends every chain."""
    width = nxt.shape[1] - 1
    for v in range(va, vb):
        for c in range(width):
            nxt[v - va, c] = c if coverage[v, r, c] < a_max else c + 1
        nxt[v - va, width] = width


@njit(cache=True, inline="always")
def _next_live(nxt: np.ndarray, vl: int, c: int) -> int:
    """The first live ray at or right of column ``c`` (``W`` if none), halving the path."""
    while nxt[vl, c] != c:
        nxt[vl, c] = nxt[vl, nxt[vl, c]]
        c = nxt[vl, c]
    return c


@njit(cache=True, inline="always")
def _interpolated_opacity(a1: float, a2: float, b1: float, b2: float, f: float, w: float,
                          one: bool) -> float:
    """Opacity bilinear in ``(x, z)`` (SPEC §5; thesis Figure 4.7): ``f`` between the
    columns ``i, i + 1`` (voxels ``a1, a2`` of the front plane, ``b1, b2`` of the back),
    ``w`` between the planes; ``one``: on a plane, ``b1, b2`` unused. 0 where all the
    voxels used are 0, which lets the caller skip the sample."""
    if one:
        if a1 == 0.0 and a2 == 0.0:
            return 0.0
        return (1.0 - f) * a1 + f * a2
    if a1 == 0.0 and a2 == 0.0 and b1 == 0.0 and b2 == 0.0:
        return 0.0
    return (1.0 - w) * ((1.0 - f) * a1 + f * a2) + w * ((1.0 - f) * b1 + f * b2)


@njit(cache=True, inline="always")
def _live_samples(nxt, vl, run_lo, run_hi, n_runs, base, step, opac, pair, r, w, one, sx,
                  expo, correct, hit_c, hit_i, hit_f, hit_a) -> int:  # noqa: ANN001
    """Pass 1 of a sample depth: the live rays of view ``vl`` near a non-empty run whose
    sample has opacity > 0. Column ``c``'s ray is at ``x = base + c·step`` mm. Writes each
    hit's column, voxel column ``i``, fraction ``f`` and corrected opacity ``α_s`` to
    ``hit_c, hit_i, hit_f, hit_a`` and returns their number. The correction
    (:func:`~holostream.raycast.opacity_correction.corrected_opacity`) is a loop of its
    own over the hits, which LLVM vectorises."""
    width = nxt.shape[1] - 1
    nx_vox = opac.shape[2]
    inv_step = 1.0 / step
    n_hit = 0
    c_done = 0
    for run in range(n_runs):
        c_a = max(c_done, math.floor((run_lo[run] - base) * inv_step) - 1)
        c_b = min(width - 1, math.ceil((run_hi[run] - base) * inv_step) + 1)
        if c_b >= c_a:
            c_done = c_b + 1
            nc = _next_live(nxt, vl, c_a)
            while nc <= c_b:
                c = nc
                nc = _next_live(nxt, vl, c + 1)
                fx = (base + c * step) / sx
                i = math.floor(fx)
                f = fx - i
                in1 = 0 <= i < nx_vox  # columns outside the volume have opacity 0
                in2 = 0 <= i + 1 < nx_vox
                a1 = np.float64(opac[pair.ka, r, i]) if in1 else 0.0
                a2 = np.float64(opac[pair.ka, r, i + 1]) if in2 else 0.0
                b1 = b2 = 0.0
                if not one:
                    b1 = np.float64(opac[pair.kb, r, i]) if in1 else 0.0
                    b2 = np.float64(opac[pair.kb, r, i + 1]) if in2 else 0.0
                alpha = _interpolated_opacity(a1, a2, b1, b2, f, w, one)
                if alpha > 0.0:
                    hit_c[n_hit] = c
                    hit_i[n_hit] = i
                    hit_f[n_hit] = f
                    hit_a[n_hit] = alpha
                    n_hit += 1
    if correct:
        for h in range(n_hit):
            hit_a[h] = corrected_opacity(hit_a[h], expo)
    return n_hit


@njit(cache=True, inline="always")
def _lit_colour(normal, diffuse, reflect, lrgb, sl, col, view, phong, ambient, cue, x_rel,
                z_rel) -> tuple[float, float, float]:  # noqa: ANN001
    """One view's colour of a voxel with a normal, ``I = I_A·K_A + f_dc·I_lit`` (SPEC §4,
    thesis §3.5); a voxel without one gets ``I_A·K_A`` alone.

    ``I_lit`` is :func:`~holostream.raycast.phong.phong_colour` of the voxel's terms in
    slot ``sl``, column ``col``; ``f_dc`` is :func:`~holostream.raycast.phong.depth_cue`
    of the eye distance ``d_eye = e0 + e1·x_rel + e2·z_rel`` when ``cue = (on, D + K, K)``
    is on, else 1. ``view`` is ``(vx, vy, vz, e0, e1, e2)``: the unit vector toward the
    eye and the view's eye-distance plane; ``x_rel, z_rel`` are the voxel's ``x − x_c``,
    ``z − z_c`` in mm; ``ambient`` is ``I_A·K_A``. Tissue colours are the caller's.
    """
    d0, d1, d2 = phong_colour(normal, diffuse, reflect, sl, col, view[0], view[1], view[2],
                              lrgb, phong)
    if cue[0]:
        fdc = depth_cue(view[3] + view[4] * x_rel + view[5] * z_rel, cue[1], cue[2])
        d0, d1, d2 = d0 * fdc, d1 * fdc, d2 * fdc
    return ambient[0] + d0, ambient[1] + d1, ambient[2] + d2


@njit(cache=True, inline="always")
def _composite(n_hit, hit_c, hit_i, hit_f, hit_a, one, w, pair, cc, color, coverage, nxt,
               v, vl, r, a_max) -> None:  # noqa: ANN001
    """Pass 3 of a sample depth: composite the hits front to back (SPEC §5; Levoy 1988),
    ``C ← C + (1 − A)·α_s·c``, ``A ← A + (1 − A)·α_s``, with ``c`` bilinear in the
    colours ``cc`` of the pair's voxels, rounding the state to float32; a ray whose
    coverage reaches ``a_max`` leaves the live-ray union-find."""
    nx_vox = cc.shape[2]
    slot_a, slot_b = pair.slot_a, pair.slot_b
    for h in range(n_hit):
        c = hit_c[h]
        i = hit_i[h]
        f = hit_f[h]
        in1 = 0 <= i < nx_vox
        in2 = 0 <= i + 1 < nx_vox
        acc_a = np.float64(coverage[v, r, c])
        t = (1.0 - acc_a) * hit_a[h]
        for ch in range(3):
            ca1 = cc[vl, slot_a, i, ch] if in1 else 0.0
            ca2 = cc[vl, slot_a, i + 1, ch] if in2 else 0.0
            if one:
                cs = (1.0 - f) * ca1 + f * ca2
            else:
                cb1 = cc[vl, slot_b, i, ch] if in1 else 0.0
                cb2 = cc[vl, slot_b, i + 1, ch] if in2 else 0.0
                cs = ((1.0 - w) * ((1.0 - f) * ca1 + f * ca2)
                      + w * ((1.0 - f) * cb1 + f * cb2))
            color[v, r, c, ch] = np.float32(color[v, r, c, ch] + t * cs)
        new_a = np.float32(acc_a + t)
        coverage[v, r, c] = new_a
        if new_a >= a_max:
            nxt[vl, c] = c + 1  # the ray terminates


@njit(cache=True, error_model="numpy")
def _block(b, n_blocks, color, coverage, slab, rays, sh, march, vchunk):  # noqa: ANN001
    """The items ``b, b + n_blocks, …`` of a sweep (an item: one row, a group of views).

    The records are unpacked here once and the helpers take arrays one by one. numba
    inlines the helpers but gives each array argument an atomic reference-count
    increment and decrement, which LLVM's reference-count pruning removes only where no
    exception path lies between them: a record of arrays, or a float division (which may
    raise ZeroDivisionError under the default ``error_model="python"``) inside a helper,
    left them in the inner loops, +14 % CPU on the bench (docs/perf-notes.md). Hence
    ``error_model="numpy"``: no division here can be by zero (spacings, column steps and
    S are positive), so results are unchanged.
    """
    opac, grad, occ = slab.opacity, slab.gradient, slab.occupancy
    t_idx, t_rgb, use_tissue = slab.tissue, slab.tissue_rgb, slab.use_tissue
    nz, k0, r0, sz, sy, sx = (slab.planes, slab.first_plane, slab.first_row, slab.sz, slab.sy,
                              slab.sx)
    x0, dxc, dxdz, veye, eplane, path = (rays.x0, rays.dx, rays.dxdz, rays.to_eye,
                                         rays.eye_plane, rays.path)
    z_c, x_c = rays.z_c, rays.x_c
    amb, head, lkind, lrgb, lvec = sh.ambient, sh.head, sh.kind, sh.rgb, sh.vector
    # scalars in tuples (arrays in records passed to helpers cost reference counts)
    phong = PhongCoefficients(sh.k_d, sh.k_s, sh.n, sh.n_int, sh.has_head,
                              (head[0], head[1], head[2]))
    ambient = (amb[0], amb[1], amb[2])
    cue = (sh.depth_cue, sh.cue_scale, sh.cue_k)
    s_per, correct, a_max = march.samples_per_voxel, march.correct, march.a_max
    n_views, n_rows, width = color.shape[0], color.shape[1], color.shape[2]
    nx_vox = opac.shape[2]
    n_lights = lkind.shape[0]
    n_groups = (n_views + vchunk - 1) // vchunk
    n_items = n_rows * n_groups
    k_first = march.j_start // s_per
    k_last = (march.j_stop - 1) // s_per
    # view-independent shading terms of the two planes' voxels of the row (normal,
    # diffuse sums as is [0] and flipped [1], reflection vectors; shading.phong_terms),
    # valid where t_stamp = the plane; lit = 0 where only the ambient term applies
    normal = np.zeros((2, nx_vox, 3))
    diffuse = np.zeros((2, 2, nx_vox, 3))
    reflect = np.zeros((2, nx_vox, max(n_lights, 1), 3))
    lit = np.zeros((2, nx_vox), dtype=np.int8)
    t_stamp = np.empty((2, nx_vox), dtype=np.int64)
    # each view's colours of the two planes' voxels, valid where c_stamp = key of the plane
    cc = np.empty((vchunk, 2, nx_vox, 3))
    c_stamp = np.full((vchunk, 2, nx_vox), -1, dtype=np.int64)
    # per view, the union-find "next live ray" over columns (nxt[·, W] = W is a sentinel)
    nxt = np.empty((vchunk, width + 1), dtype=np.int64)
    # runs of non-empty voxels of the current plane pair, as x ranges (mm)
    run_lo = np.empty(nx_vox + 1)
    run_hi = np.empty(nx_vox + 1)
    # the samples of one depth that will be composited: column, voxel column, f, α_s
    hit_c = np.empty(width, dtype=np.int64)
    hit_i = np.empty(width, dtype=np.int64)
    hit_f = np.empty(width)
    hit_a = np.empty(width)
    count = 0
    for item in range(b, n_items, n_blocks):
        r = item // n_groups
        va = (item % n_groups) * vchunk
        vb = min(n_views, va + vchunk)
        y = (r0 + r) * sy
        t_stamp[:, :] = -1
        key0 = item * (nz + 1)  # colour keys are unique per item and plane
        ready = False  # nxt is built from coverage when the row first has work
        for k in range(k_first, k_last + 1):
            ka = k - k0
            single = k == nz - 1
            pair = _Pair(k, ka, ka if single else ka + 1, k if single else k + 1, k & 1,
                         (k & 1) if single else (k + 1) & 1, single)
            lo_col, hi_col = _occupied_columns(occ, pair, r)
            if lo_col < 0:
                continue  # both planes empty in this row
            n_runs = _nonempty_runs(opac, pair, r, lo_col, hi_col, sx, run_lo, run_hi)
            j_start = max(march.j_start, k * s_per)
            j_stop = min(march.j_stop, (k + 1) * s_per)
            if not ready:
                ready = True
                _init_live_rays(nxt, coverage, va, vb, r, a_max)
            for v in range(va, vb):
                vl = v - va
                if _next_live(nxt, vl, 0) >= width:
                    continue  # every ray of this view and row has terminated
                # toward the eye, and the eye-distance plane (SPEC §6) of this view
                view = (veye[v, 0], veye[v, 1], veye[v, 2], eplane[v, 0], eplane[v, 1],
                        eplane[v, 2])
                expo = path[v] / s_per
                step = dxc[v]
                for j in range(j_start, j_stop):
                    w = (j - k * s_per) / s_per
                    one = single or w == 0.0  # on a plane: that plane alone
                    z = (j / s_per) * sz
                    base = x0[v] + (z - z_c) * dxdz[v]
                    # 1. opacity of the live rays near the runs
                    n_hit = _live_samples(nxt, vl, run_lo, run_hi, n_runs, base, step, opac,
                                          pair, r, w, one, sx, expo, correct, hit_c, hit_i,
                                          hit_f, hit_a)
                    # 2. this view's colours of the hits' voxels, computed once per plane
                    for h in range(n_hit):
                        for q in range(2 if one else 4):
                            col = hit_i[h] + (q & 1)
                            sl = pair.slot_a if q < 2 else pair.slot_b
                            kg = k if q < 2 else pair.k_b
                            if col < 0 or col >= nx_vox or c_stamp[vl, sl, col] == key0 + kg:
                                continue
                            c_stamp[vl, sl, col] = key0 + kg
                            kl = ka if q < 2 else pair.kb
                            if t_stamp[sl, col] != kg:  # the view-independent terms
                                t_stamp[sl, col] = kg
                                has, nx, ny, nz_ = unit_normal(np.float64(grad[kl, r, col, 0]),
                                                               np.float64(grad[kl, r, col, 1]),
                                                               np.float64(grad[kl, r, col, 2]))
                                lit[sl, col] = has
                                if has:
                                    phong_terms(nx, ny, nz_, col * sx, y, kg * sz, lkind, lrgb,
                                                lvec, phong.k_d, normal, diffuse, reflect, sl,
                                                col)
                            c0, c1, c2 = ambient  # where the voxel is no surface
                            if lit[sl, col]:
                                c0, c1, c2 = _lit_colour(normal, diffuse, reflect, lrgb, sl,
                                                         col, view, phong, ambient, cue,
                                                         col * sx - x_c, kg * sz - z_c)
                            if use_tissue:
                                tt = t_idx[kl, r, col]
                                c0, c1, c2 = c0 * t_rgb[tt, 0], c1 * t_rgb[tt, 1], c2 * t_rgb[tt, 2]
                            cc[vl, sl, col, 0] = c0
                            cc[vl, sl, col, 1] = c1
                            cc[vl, sl, col, 2] = c2
                    # 3. composite front to back
                    _composite(n_hit, hit_c, hit_i, hit_f, hit_a, one, w, pair, cc, color,
                               coverage, nxt, v, vl, r, a_max)
                    count += n_hit
    return count


@njit(cache=True, parallel=True)
def _sweep(color, coverage, slab, rays, sh, march, vchunk, n_blocks):  # noqa: ANN001
    """Advance ``color``/``coverage`` through the slab; returns the samples composited."""
    counts = np.zeros(n_blocks, dtype=np.int64)
    for b in prange(n_blocks):
        counts[b] = _block(b, n_blocks, color, coverage, slab, rays, sh, march, vchunk)
    return counts.sum()


# --------------------------------------------------------------------------- wrappers


def _f32(name: str, array: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    out = np.ascontiguousarray(array, dtype=np.float32)
    if out.shape != shape:
        raise ParameterError(f"{name} must have shape {shape}, not {out.shape}")
    return out


def _state(name: str, array: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    if not isinstance(array, np.ndarray) or array.dtype != np.float32:
        raise ParameterError(f"{name} state must be a float32 array")
    if array.shape != shape or not array.flags.c_contiguous or not array.flags.writeable:
        raise ParameterError(f"{name} state must be a writeable C-contiguous array of {shape}")
    return array


def _packed_shading(shading: Shading, centre: np.ndarray, viewing_distance: float,
                    depth_cue_k: float | None) -> PackedShading:
    """Flatten a :class:`Shading` for the kernel (point lights move to volume mm)."""
    mat = shading.material
    head = np.zeros(3)
    kinds, rgbs, vecs = [], [], []
    for light in shading.lights:
        if light.kind == "headlight":
            head += light.colour
            continue
        vec = np.asarray(light.vector, dtype=np.float64)
        if light.kind == "directional":
            kinds.append(0)
            vecs.append(vec / np.linalg.norm(vec))
        else:
            kinds.append(1)
            vecs.append(centre + vec)
        rgbs.append(light.colour)
    n = float(mat.n)
    k = 0.0 if depth_cue_k is None else float(depth_cue_k)
    return PackedShading(
        ambient=np.asarray(shading.ambient, dtype=np.float64) * mat.k_a,
        head=head,
        kind=np.asarray(kinds, dtype=np.int64),
        rgb=np.asarray(rgbs, dtype=np.float64).reshape(-1, 3),
        vector=np.asarray(vecs, dtype=np.float64).reshape(-1, 3),
        k_d=float(mat.k_d),
        k_s=float(mat.k_s),
        n=n,
        n_int=int(n) if n.is_integer() and n <= 1024 else -1,
        has_head=any(light.kind == "headlight" for light in shading.lights),
        depth_cue=depth_cue_k is not None,
        cue_scale=float(viewing_distance) + k,
        cue_k=k,
    )


def sweep_slab(
    color: np.ndarray,
    coverage: np.ndarray,
    opacity: np.ndarray,
    gradient: np.ndarray,
    occupancy: np.ndarray,
    *,
    first_plane: int,
    first_row: int,
    volume_shape: Sequence[int],
    spacing: Sequence[float],
    camera: Camera,
    shading: Shading,
    samples_per_voxel: int = 2,
    opacity_correction: bool = True,
    a_max: float = A_MAX,
    sample_range: tuple[int, int] | None = None,
    data: np.ndarray | None = None,
) -> int:
    """Advance the state of ``camera``'s views for a band of rows through a slab of planes.

    For every ray of every view (one per image column and row), composite front to back
    the samples ``j`` of ``sample_range`` whose plane pair lies in the slab (see the
    module docstring for the sampling, interpolation and compositing formulas):
    ``C ← C + (1 − A)·α_s·c(s)``, ``A ← A + (1 − A)·α_s``, stopping once ``A ≥ a_max``
    (SPEC §5, thesis §4.2, Levoy 1988).

    Parameters
    ----------
    color, coverage : ndarray
        The state, float32 C-contiguous ``(V, H, W, 3)`` (premultiplied colour) and
        ``(V, H, W)``; updated in place.
    opacity, gradient, occupancy : ndarray
        The planes ``first_plane … first_plane + P − 1`` and rows ``first_row …
        first_row + H − 1``: opacity ``(P, H, X)`` per unit sample step, gradient
        ``(P, H, X, 3)`` ``(gx, gy, gz)`` in value per mm, occupancy ``(P, H, 2)``
        (:func:`occupancy_of`; wider ranges are safe, narrower ones lose samples).
    first_plane, first_row : int
        Where the slab lies in the volume.
    volume_shape : (Z, Y, X)
        The whole volume's shape.
    spacing : (sz, sy, sx)
        Voxel spacing, mm.
    camera : Camera
        The views (rays per column and view); ``camera.height`` is the volume's rows.
    shading : Shading
        Material, lights, depth cue and tissue colours (:mod:`~holostream.raycast.shading`).
    samples_per_voxel : int
        ``S``, samples per plane interval (the thesis used 2).
    opacity_correction : bool
        Use ``α_s = 1 − (1 − α)^(path/S)`` (SPEC §5) rather than ``α``.
    a_max : float
        Coverage at which a ray stops, in (0, 1] (the thesis's MAX OPACITY).
    sample_range : (int, int), optional
        Global samples ``[j0, j1)`` to process; default all (:func:`sample_count`).
    data : ndarray, optional
        Data values ``(P, H, X)`` of the slab; needed only for tissue colours.

    Returns
    -------
    int
        The number of samples composited (those with opacity > 0 on live rays).

    Raises
    ------
    ParameterError
        On shapes, dtypes or values that do not fit together (one-line messages).

    Notes
    -----
    Results are bit-identical however a render is split into calls (slabs overlapping by
    one plane, row bands, view groups, sample ranges) and however many threads run. The
    hot loop is the numba kernel ``_sweep``.
    """
    nz, ny, nx = (int(v) for v in volume_shape)
    sz, sy, sx = (float(v) for v in spacing)
    inp = checked_slab(opacity, gradient, occupancy, data, first_plane=first_plane,
                       first_row=first_row, volume_shape=volume_shape,
                       samples_per_voxel=samples_per_voxel, a_max=a_max,
                       sample_range=sample_range, shading=shading)
    n_rows = inp.opacity.shape[1]
    n_views, width = camera.views, camera.width
    _state("color", color, (n_views, n_rows, width, 3))
    _state("coverage", coverage, (n_views, n_rows, width))
    centre = np.array([(nx - 1) * sx, (ny - 1) * sy, (nz - 1) * sz]) / 2.0
    dc_k = -1.0 if shading.depth_cue_k is None else float(shading.depth_cue_k)
    if dc_k >= 0.0:
        _check_depth_cue(camera, nz, sz, nx, sx, dc_k)
    if inp.j_stop <= inp.j_start:
        return 0
    # per view: colours of 2 planes × 3 float64 plus their int64 stamps = 64 bytes a column
    vchunk, n_blocks = work_split(n_views, n_rows, COLOUR_CACHE_BYTES // (64 * nx))
    t_idx, t_rgb = tissue_lookup(shading, data)
    slab = _Slab(inp.opacity, inp.gradient, inp.occupancy, t_idx, t_rgb,
                 bool(shading.tissue_colours), int(first_plane), int(first_row), nz, sz, sy, sx)
    rays = _Rays(camera.x0, camera.dx, camera.dxdz, camera.to_eye, camera.eye_plane,
                 camera.path, float(camera.z_c), float(camera.x_c))
    packed = _packed_shading(shading, centre, camera.viewing_distance, shading.depth_cue_k)
    march = _March(inp.samples_per_voxel, bool(opacity_correction), float(a_max), inp.j_start,
                   inp.j_stop)
    count = _sweep(color, coverage, slab, rays, packed, march, vchunk, n_blocks)
    return int(count)


class SlabInputs(NamedTuple):
    """A sweep call's slab as the kernels take it (:func:`checked_slab`)."""

    opacity: np.ndarray  # (P, R, X) float32
    gradient: np.ndarray  # (P, R, X, 3) float32
    occupancy: np.ndarray  # (P, R, 2) int32
    samples_per_voxel: int  # S
    j_start: int  # the global samples [j_start, j_stop) of the call (empty if j_stop ≤ j_start)
    j_stop: int


def checked_slab(opacity: np.ndarray, gradient: np.ndarray, occupancy: np.ndarray,
                 data: np.ndarray | None, *, first_plane: int, first_row: int,
                 volume_shape: Sequence[int], samples_per_voxel: int, a_max: float,
                 sample_range: tuple[int, int] | None, shading: Shading) -> SlabInputs:
    """The checks and conversions of a slab that both sweeps (this module's and
    :mod:`~holostream.raycast.sweep_rays`) make before their kernel: shapes and dtypes of
    the planes ``[first_plane, first_plane + P)`` and rows ``[first_row, first_row + R)``,
    ``S``, ``a_max`` and the data a tissue colouring needs, and the global samples of the
    slab's plane pairs within ``sample_range`` (default all). Raises
    :class:`ParameterError`."""
    nz, ny, nx = (int(v) for v in volume_shape)
    opacity = np.ascontiguousarray(opacity, dtype=np.float32)
    if opacity.ndim != 3 or opacity.shape[2] != nx:
        raise ParameterError(f"opacity slab must be (P, R, {nx}), not {opacity.shape}")
    n_planes, n_rows, _ = opacity.shape
    if not (first_plane >= 0 and first_plane + n_planes <= nz and n_planes >= 1):
        raise ParameterError(f"slab planes [{first_plane}, {first_plane + n_planes}) ∉ [0, {nz})")
    if not (first_row >= 0 and first_row + n_rows <= ny):
        raise ParameterError(f"slab rows [{first_row}, {first_row + n_rows}) ∉ [0, {ny})")
    gradient = _f32("gradient slab", gradient, (n_planes, n_rows, nx, 3))
    occupancy = np.ascontiguousarray(occupancy, dtype=np.int32)
    if occupancy.shape != (n_planes, n_rows, 2):
        raise ParameterError(f"occupancy slab must be {(n_planes, n_rows, 2)}")
    s_per = int(samples_per_voxel)
    if s_per < 1 or s_per != samples_per_voxel:
        raise ParameterError(
            f"samples_per_voxel must be a whole number ≥ 1, not {samples_per_voxel!r}")
    if not (0.0 < a_max <= 1.0):
        raise ParameterError(f"a_max must lie in (0, 1], not {a_max!r}")
    if shading.tissue_colours:
        if data is None:
            raise ParameterError("tissue colours need the data values of the slab")
        if np.shape(data) != opacity.shape:
            raise ParameterError(f"data slab must have shape {opacity.shape}")
    # the global samples of this call: those of the slab's plane pairs within j_lo … j_hi
    j_lo, j_hi = (0, sample_count(nz, s_per)) if sample_range is None else sample_range
    last_plane = first_plane + n_planes - 1
    j_start = max(int(j_lo), int(first_plane) * s_per)
    j_stop = min(int(j_hi), last_plane * s_per + (1 if last_plane == nz - 1 else 0))
    return SlabInputs(opacity, gradient, occupancy, s_per, j_start, j_stop)


def tissue_lookup(shading: Shading, data: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The kernels' tissue colouring of a slab checked by :func:`checked_slab`: each
    voxel's tissue index ``(P, R, X)`` int32 and the tissues' colours ``(m, 3)``, or
    placeholders ``(1, 1, 1)`` and ``(1, 3)`` ones without tissue colours. Called after
    a sweep's early return: it maps every voxel of the slab."""
    if not shading.tissue_colours:
        return np.zeros((1, 1, 1), dtype=np.int32), np.ones((1, 3))
    return shading.tissue_index(data), shading.tissue_table()[1]


def work_split(n_views: int, n_rows: int, cache_views: int) -> tuple[int, int]:
    """How a sweep call deals its work to numba's threads: views per item (a row, a group
    of views: all of them when there are rows enough for 8 items a thread, at most
    ``cache_views``, the views whose colour cache fits a worker's bound) and blocks."""
    threads = numba.get_num_threads()
    per_row = max(1, (n_views * n_rows) // (8 * threads))
    vchunk = n_views if n_rows >= 8 * threads else max(1, min(n_views, per_row))
    vchunk = min(vchunk, max(1, cache_views))
    n_items = n_rows * -(-n_views // vchunk)
    return vchunk, max(1, min(n_items, 8 * threads))


def _check_depth_cue(camera: Camera, nz: int, sz: float, nx: int, sx: float, k: float) -> None:
    xs = np.array([0.0, (nx - 1) * sx]) - camera.x_c
    zs = np.array([0.0, (nz - 1) * sz]) - camera.z_c
    ep = camera.eye_plane
    near = ep[:, 0] + np.minimum(ep[:, 1] * xs[0], ep[:, 1] * xs[1])
    near = near + np.minimum(ep[:, 2] * zs[0], ep[:, 2] * zs[1])
    if np.any(near + k <= 0):
        raise ParameterError("depth cueing: the volume reaches the eye; increase viewing_distance")


def slab_walk(nz: int, step: int, samples_per_voxel: int,
              sample_range: tuple[int, int] | None = None
              ) -> Iterator[tuple[int, int, tuple[int, int]]]:
    """The slabs ``[k0, k1)`` of ``step`` planes, overlapping by one plane, front to back,
    that hold samples of ``sample_range`` (default all, :func:`sample_count`), each with
    that range: how an in-memory render visits the volume.

    Examples
    --------
    >>> [(k0, k1) for k0, k1, _ in slab_walk(10, 4, 2)]
    [(0, 4), (3, 7), (6, 10)]
    """
    j_lo, j_hi = (0, sample_count(nz, samples_per_voxel)) if sample_range is None \
        else sample_range
    k0 = 0
    while True:
        k1 = min(nz, k0 + step)
        last = (k1 - 1) * samples_per_voxel + (1 if k1 == nz else 0)
        if k0 * samples_per_voxel < j_hi and last > j_lo:
            yield k0, k1, (j_lo, j_hi)
        if k1 == nz:
            return
        k0 = k1 - 1


def render_in_memory(
    opacity: np.ndarray,
    gradient: np.ndarray,
    occupancy: np.ndarray | None,
    spacing: Sequence[float],
    camera: Camera,
    shading: Shading,
    samples_per_voxel: int = 2,
    opacity_correction: bool = True,
    a_max: float = A_MAX,
    init: tuple[np.ndarray, np.ndarray] | None = None,
    rows: tuple[int, int] | None = None,
    views: Sequence[int] | None = None,
    slab: int | None = SLAB_PLANES,
    data: np.ndarray | None = None,
    sample_range: tuple[int, int] | None = None,
    stats: dict[str, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Render a volume held in memory by sweeping slabs of ``slab`` planes front to back.

    Calls :func:`sweep_slab` for the slabs ``[0, slab)``, ``[slab − 1, 2·slab − 1)``, …
    (overlapping by one plane). ``opacity`` is ``(Z, Y, X)``, ``gradient``
    ``(Z, Y, X, 3)`` in value per mm, ``spacing`` ``(sz, sy, sx)`` mm; the other
    parameters are those of :func:`sweep_slab`.

    Parameters
    ----------
    occupancy : ndarray or None
        ``(Z, Y, 2)`` from :func:`occupancy_of`; ``None`` computes it.
    init : (color, coverage), optional
        A starting state (copied), e.g. the front part of a depth-split render; default
        zeros.
    rows : (start, stop), optional
        The row band to render; default all rows.
    views : sequence of int, optional
        Indices into ``camera``; default all.
    slab : int or None
        Planes per call (≥ 2); ``None`` sweeps the whole volume in one call.
    stats : dict, optional
        Receives ``"samples"``, the number of samples composited.

    Returns
    -------
    color : ndarray
        float32 ``(V, H, W, 3)``, colour premultiplied by coverage; the displayed pixel is
        ``color + (1 − coverage)·background``.
    coverage : ndarray
        float32 ``(V, H, W)``, the accumulated opacity ``A``.

    Examples
    --------
    One plane of opacity 0.5 seen head-on, without opacity correction:

    >>> from holostream.raycast.camera import Camera
    >>> from holostream.raycast.shading import Shading
    >>> op = np.full((1, 2, 3), 0.5, np.float32)
    >>> cam = Camera.turntable(0.0, op.shape, (1.0, 1.0, 1.0), width=3)
    >>> _, a = render_in_memory(op, np.zeros((1, 2, 3, 3), np.float32), None,
    ...                         (1.0, 1.0, 1.0), cam, Shading(), opacity_correction=False)
    >>> a[0]
    array([[0.5, 0.5, 0.5],
           [0.5, 0.5, 0.5]], dtype=float32)
    """
    opacity = np.asarray(opacity)
    if opacity.ndim != 3:
        raise ParameterError(f"opacity must be a (Z, Y, X) volume, not {opacity.shape}")
    nz, ny, nx = opacity.shape
    if camera.height != ny:
        raise ParameterError(f"camera has {camera.height} rows but the volume {ny}")
    if occupancy is None:
        occupancy = occupancy_of(opacity)
    r0, r1 = (0, ny) if rows is None else (int(rows[0]), int(rows[1]))
    if not 0 <= r0 < r1 <= ny:
        raise ParameterError(f"row band {rows!r} must lie within [0, {ny})")
    cam = camera if views is None else camera.select(views)
    shape = (cam.views, r1 - r0, cam.width)
    if init is None:
        color = np.zeros((*shape, 3), dtype=np.float32)
        coverage = np.zeros(shape, dtype=np.float32)
    else:
        color = np.array(init[0], dtype=np.float32, order="C", copy=True)
        coverage = np.array(init[1], dtype=np.float32, order="C", copy=True)
        if color.shape != (*shape, 3) or coverage.shape != shape:
            raise ParameterError(f"init must be colour {(*shape, 3)} and coverage {shape}")
    step = nz if slab is None else int(slab)
    if step < 2 and nz > 1:
        raise ParameterError(f"slab must hold at least 2 planes, not {slab!r}")
    composited = 0
    for k0, k1, samples in slab_walk(nz, step, int(samples_per_voxel), sample_range):
        composited += sweep_slab(
            color, coverage, opacity[k0:k1, r0:r1], gradient[k0:k1, r0:r1],
            occupancy[k0:k1, r0:r1], first_plane=k0, first_row=r0,
            volume_shape=opacity.shape, spacing=spacing, camera=cam, shading=shading,
            samples_per_voxel=samples_per_voxel, opacity_correction=opacity_correction,
            a_max=a_max, sample_range=samples,
            data=None if data is None else data[k0:k1, r0:r1],
        )
    if stats is not None:
        stats["samples"] = composited
    return color, coverage
