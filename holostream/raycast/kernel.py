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
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np
from numba import njit, prange

from holostream.errors import ParameterError
from holostream.raycast.camera import Camera
from holostream.raycast.shading import GRADIENT_EPSILON, Shading

DEFAULT_SLAB = 16
"""Planes per :func:`sweep_slab` call in :func:`render_in_memory` (slabs overlap by one)."""

COLOUR_CACHE_BYTES = 4 << 20
"""Bound on a worker's per-view colour cache; it limits how many views share one pass."""


def sample_count(planes: int, samples_per_voxel: int) -> int:
    """Number of global sample depths of a volume: ``(planes − 1)·S + 1``."""
    return (planes - 1) * samples_per_voxel + 1


def occupancy_of(opacity: np.ndarray) -> np.ndarray:
    """Per plane and row, the first and last column with opacity > 0, or (−1, −1): int32."""
    nonzero = np.asarray(opacity) > 0
    found = nonzero.any(axis=2)
    first = np.where(found, nonzero.argmax(axis=2), -1)
    last = np.where(found, nonzero.shape[2] - 1 - nonzero[:, :, ::-1].argmax(axis=2), -1)
    return np.stack([first, last], axis=-1).astype(np.int32)


# --------------------------------------------------------------------------- kernel


@njit(cache=True, inline="always")
def _power(x: float, n: float, n_int: int) -> float:
    """``x ** n`` for ``x ≥ 0``; by repeated squaring when ``n`` is a whole number."""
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


@njit(cache=True)
def _block(
    b, n_blocks, color, coverage, opac, grad, occ, t_idx, t_rgb, use_tissue,
    k0, r0, nz, sz, sy, sx,
    x0, dxc, dxdz, veye, eplane, path, z_c, x_c,
    amb, kd, ks, nspec, n_int, head, has_head, lkind, lrgb, lvec, dc_on, dc_scale, dc_k,
    s_per, correct, a_max, js, je, vchunk,
):
    """The items ``b, b + n_blocks, …`` of a sweep (an item: one row, a group of views)."""
    n_views, n_rows, width = color.shape[0], color.shape[1], color.shape[2]
    nx_vox = opac.shape[2]
    n_lights = lkind.shape[0]
    n_groups = (n_views + vchunk - 1) // vchunk
    n_items = n_rows * n_groups
    k_first = js // s_per
    k_last = (je - 1) // s_per
    spec_at_zero = nspec == 0.0  # max(0, R·V)^0 = 1 even where R·V ≤ 0
    # view-independent shading of the two planes' voxels of the row, valid where b_stamp = plane
    b_n = np.zeros((2, nx_vox, 3))
    b_flag = np.zeros((2, nx_vox), dtype=np.int8)
    b_d = np.zeros((2, 2, nx_vox, 3))  # diffuse sums: [0] normal as is, [1] flipped
    b_r = np.zeros((2, nx_vox, max(n_lights, 1), 3))  # reflection vectors R_l
    b_stamp = np.empty((2, nx_vox), dtype=np.int64)
    # each view's colours of the two planes' voxels, valid where c_stamp = key of the plane
    cc = np.empty((vchunk, 2, nx_vox, 3))
    c_stamp = np.full((vchunk, 2, nx_vox), -1, dtype=np.int64)
    # per view, a union-find "next live ray" over columns (nxt[·, W] = W is a sentinel)
    nxt = np.empty((vchunk, width + 1), dtype=np.int64)
    # runs of non-empty voxels of the current plane pair, as x ranges (mm)
    run_lo = np.empty(nx_vox + 1)
    run_hi = np.empty(nx_vox + 1)
    # the samples of one depth that will be composited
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
        b_stamp[:, :] = -1
        key0 = item * (nz + 1)  # colour keys are unique per item and plane
        ready = False  # nxt is built from coverage when the row first has work
        for k in range(k_first, k_last + 1):
            ka = k - k0
            single = k == nz - 1
            kb = ka if single else ka + 1
            lo_col, hi_col = occ[ka, r, 0], occ[ka, r, 1]
            if not single and occ[kb, r, 0] >= 0:
                if lo_col < 0:
                    lo_col, hi_col = occ[kb, r, 0], occ[kb, r, 1]
                else:
                    lo_col = min(lo_col, occ[kb, r, 0])
                    hi_col = max(hi_col, occ[kb, r, 1])
            if lo_col < 0:
                continue  # both planes empty in this row
            # runs of columns with opacity > 0 in either plane (gaps ≤ 2 merged); a sample
            # sees a run only while its x lies within the run widened by one column
            n_runs = 0
            last_nz = -10
            for ii in range(lo_col, hi_col + 1):
                if opac[ka, r, ii] > 0 or (not single and opac[kb, r, ii] > 0):
                    if n_runs > 0 and ii - last_nz <= 3:
                        run_hi[n_runs - 1] = (ii + 1) * sx
                    else:
                        run_lo[n_runs] = (ii - 1) * sx
                        run_hi[n_runs] = (ii + 1) * sx
                        n_runs += 1
                    last_nz = ii
            j_start = max(js, k * s_per)
            j_stop = min(je, (k + 1) * s_per)
            slot_a = k & 1
            slot_b = slot_a if single else (k + 1) & 1
            kg_b = k if single else k + 1
            if not ready:
                ready = True
                for v in range(va, vb):
                    for c in range(width):
                        nxt[v - va, c] = c if coverage[v, r, c] < a_max else c + 1
                    nxt[v - va, width] = width
            for v in range(va, vb):
                vl = v - va
                c = 0  # the first live ray (union-find with path halving)
                while nxt[vl, c] != c:
                    nxt[vl, c] = nxt[vl, nxt[vl, c]]
                    c = nxt[vl, c]
                if c >= width:
                    continue  # every ray of this view and row has terminated
                vx, vy, vz = veye[v, 0], veye[v, 1], veye[v, 2]
                ep0, epx, epz = eplane[v, 0], eplane[v, 1], eplane[v, 2]
                expo = path[v] / s_per
                step = dxc[v]
                inv_step = 1.0 / step
                for j in range(j_start, j_stop):
                    w = (j - k * s_per) / s_per
                    one = single or w == 0.0  # on a plane: that plane alone
                    z = (j / s_per) * sz
                    base = x0[v] + (z - z_c) * dxdz[v]
                    # 1. opacity of the live rays near the runs
                    n_hit = 0
                    c_done = 0
                    for run in range(n_runs):
                        c_a = max(c_done, math.floor((run_lo[run] - base) * inv_step) - 1)
                        c_b = min(width - 1, math.ceil((run_hi[run] - base) * inv_step) + 1)
                        if c_b < c_a:
                            continue
                        c_done = c_b + 1
                        nc = c_a
                        while nxt[vl, nc] != nc:
                            nxt[vl, nc] = nxt[vl, nxt[vl, nc]]
                            nc = nxt[vl, nc]
                        while nc <= c_b:
                            c = nc
                            nc = c + 1
                            while nxt[vl, nc] != nc:
                                nxt[vl, nc] = nxt[vl, nxt[vl, nc]]
                                nc = nxt[vl, nc]
                            fx = (base + c * step) / sx
                            i = math.floor(fx)
                            f = fx - i
                            in1 = 0 <= i < nx_vox
                            in2 = 0 <= i + 1 < nx_vox
                            a1 = np.float64(opac[ka, r, i]) if in1 else 0.0
                            a2 = np.float64(opac[ka, r, i + 1]) if in2 else 0.0
                            if one:
                                if a1 == 0.0 and a2 == 0.0:
                                    continue
                                alpha = (1.0 - f) * a1 + f * a2
                            else:
                                b1 = np.float64(opac[kb, r, i]) if in1 else 0.0
                                b2 = np.float64(opac[kb, r, i + 1]) if in2 else 0.0
                                if a1 == 0.0 and a2 == 0.0 and b1 == 0.0 and b2 == 0.0:
                                    continue
                                alpha = ((1.0 - w) * ((1.0 - f) * a1 + f * a2)
                                         + w * ((1.0 - f) * b1 + f * b2))
                            if alpha <= 0.0:
                                continue
                            if not correct:
                                alpha_s = alpha
                            elif alpha >= 1.0:
                                alpha_s = 1.0
                            else:
                                alpha_s = 1.0 - math.exp(expo * math.log(1.0 - alpha))
                            hit_c[n_hit] = c
                            hit_i[n_hit] = i
                            hit_f[n_hit] = f
                            hit_a[n_hit] = alpha_s
                            n_hit += 1
                    # 2. this view's colours of the hits' voxels, computed once per plane
                    for h in range(n_hit):
                        for q in range(2 if one else 4):
                            col = hit_i[h] + (q & 1)
                            sl = slot_a if q < 2 else slot_b
                            kg = k if q < 2 else kg_b
                            if col < 0 or col >= nx_vox or c_stamp[vl, sl, col] == key0 + kg:
                                continue
                            c_stamp[vl, sl, col] = key0 + kg
                            kl = ka if q < 2 else kb
                            if b_stamp[sl, col] != kg:
                                # view-independent: normal, diffuse sums, reflections
                                b_stamp[sl, col] = kg
                                gx = np.float64(grad[kl, r, col, 0])
                                gy = np.float64(grad[kl, r, col, 1])
                                gz = np.float64(grad[kl, r, col, 2])
                                mag = math.sqrt(gx * gx + gy * gy + gz * gz)
                                b_flag[sl, col] = mag >= GRADIENT_EPSILON
                                if mag >= GRADIENT_EPSILON:
                                    nx, ny, nz_ = gx / mag, gy / mag, gz / mag
                                    b_n[sl, col, 0] = nx
                                    b_n[sl, col, 1] = ny
                                    b_n[sl, col, 2] = nz_
                                    for ch in range(3):
                                        b_d[0, sl, col, ch] = 0.0
                                        b_d[1, sl, col, ch] = 0.0
                                    for li in range(n_lights):
                                        lx, ly, lz = lvec[li, 0], lvec[li, 1], lvec[li, 2]
                                        if lkind[li] != 0:  # a point light
                                            lx -= col * sx
                                            ly -= y
                                            lz -= kg * sz
                                            ll = math.sqrt(lx * lx + ly * ly + lz * lz)
                                            if ll > 0.0:
                                                lx, ly, lz = lx / ll, ly / ll, lz / ll
                                        nl = nx * lx + ny * ly + nz_ * lz
                                        b_r[sl, col, li, 0] = 2.0 * nl * nx - lx
                                        b_r[sl, col, li, 1] = 2.0 * nl * ny - ly
                                        b_r[sl, col, li, 2] = 2.0 * nl * nz_ - lz
                                        for ch in range(3):
                                            if nl > 0.0:
                                                b_d[0, sl, col, ch] += lrgb[li, ch] * kd * nl
                                            elif nl < 0.0:
                                                b_d[1, sl, col, ch] -= lrgb[li, ch] * kd * nl
                            c0, c1, c2 = amb[0], amb[1], amb[2]
                            if b_flag[sl, col]:
                                nv = (b_n[sl, col, 0] * vx + b_n[sl, col, 1] * vy
                                      + b_n[sl, col, 2] * vz)
                                side = 1 if nv < 0.0 else 0  # two-sided: N faces the eye
                                d0 = b_d[side, sl, col, 0]
                                d1 = b_d[side, sl, col, 1]
                                d2 = b_d[side, sl, col, 2]
                                for li in range(n_lights):
                                    rv = (b_r[sl, col, li, 0] * vx + b_r[sl, col, li, 1] * vy
                                          + b_r[sl, col, li, 2] * vz)
                                    if rv > 0.0 or spec_at_zero:
                                        sp = ks * _power(max(rv, 0.0), nspec, n_int)
                                        d0 += lrgb[li, 0] * sp
                                        d1 += lrgb[li, 1] * sp
                                        d2 += lrgb[li, 2] * sp
                                if has_head:  # L = V
                                    rv = 2.0 * nv * nv - 1.0
                                    sp = kd * abs(nv)
                                    if rv > 0.0 or spec_at_zero:
                                        sp += ks * _power(max(rv, 0.0), nspec, n_int)
                                    d0 += head[0] * sp
                                    d1 += head[1] * sp
                                    d2 += head[2] * sp
                                if dc_on:
                                    d_eye = ep0 + epx * (col * sx - x_c) + epz * (kg * sz - z_c)
                                    fdc = dc_scale / (d_eye + dc_k)
                                    d0, d1, d2 = d0 * fdc, d1 * fdc, d2 * fdc
                                c0, c1, c2 = c0 + d0, c1 + d1, c2 + d2
                            if use_tissue:
                                tt = t_idx[kl, r, col]
                                c0, c1, c2 = c0 * t_rgb[tt, 0], c1 * t_rgb[tt, 1], c2 * t_rgb[tt, 2]
                            cc[vl, sl, col, 0] = c0
                            cc[vl, sl, col, 1] = c1
                            cc[vl, sl, col, 2] = c2
                    # 3. composite front to back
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
                    count += n_hit
    return count


@njit(cache=True, parallel=True)
def _sweep(
    color, coverage, opac, grad, occ, t_idx, t_rgb, use_tissue,
    k0, r0, nz, sz, sy, sx,
    x0, dxc, dxdz, veye, eplane, path, z_c, x_c,
    amb, kd, ks, nspec, n_int, head, has_head, lkind, lrgb, lvec, dc_on, dc_scale, dc_k,
    s_per, correct, a_max, j_lo, j_hi, vchunk, n_blocks,
):
    """Advance ``color``/``coverage`` through the slab; returns the samples composited."""
    last_plane = k0 + opac.shape[0] - 1
    js = max(j_lo, k0 * s_per)
    je = min(j_hi, last_plane * s_per + (1 if last_plane == nz - 1 else 0))
    counts = np.zeros(n_blocks, dtype=np.int64)
    if je <= js:
        return 0
    for b in prange(n_blocks):
        counts[b] = _block(
            b, n_blocks, color, coverage, opac, grad, occ, t_idx, t_rgb, use_tissue,
            k0, r0, nz, sz, sy, sx, x0, dxc, dxdz, veye, eplane, path, z_c, x_c,
            amb, kd, ks, nspec, n_int, head, has_head, lkind, lrgb, lvec, dc_on, dc_scale,
            dc_k, s_per, correct, a_max, js, je, vchunk,
        )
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


def _shading_arrays(shading: Shading, centre: np.ndarray) -> dict[str, object]:
    """Pack a :class:`Shading` into the kernel's flat parameters."""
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
    return {
        "amb": np.asarray(shading.ambient, dtype=np.float64) * mat.k_a,
        "kd": float(mat.k_d),
        "ks": float(mat.k_s),
        "nspec": n,
        "n_int": int(n) if n.is_integer() and n <= 1024 else -1,
        "head": head,
        "has_head": any(light.kind == "headlight" for light in shading.lights),
        "lkind": np.asarray(kinds, dtype=np.int64),
        "lrgb": np.asarray(rgbs, dtype=np.float64).reshape(-1, 3),
        "lvec": np.asarray(vecs, dtype=np.float64).reshape(-1, 3),
    }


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
    a_max: float = 0.98,
    sample_range: tuple[int, int] | None = None,
    data: np.ndarray | None = None,
) -> int:
    """Advance the state of ``camera``'s views for a band of rows through a slab of planes.

    ``color`` (V, H, W, 3) and ``coverage`` (V, H, W) are float32 C-contiguous and updated
    in place; ``opacity`` (P, H, X), ``gradient`` (P, H, X, 3), ``occupancy`` (P, H, 2) and
    ``data`` (P, H, X, only for tissue colours) hold the planes
    ``first_plane … first_plane + P − 1`` and rows ``first_row … first_row + H − 1`` of a
    volume of ``volume_shape`` (Z, Y, X). Processes the samples of ``sample_range``
    (global indices, default all) whose plane pairs lie in the slab, and returns how
    many samples it composited. The hot loop is the numba kernel ``_sweep``.
    """
    nz, ny, nx = (int(v) for v in volume_shape)
    sz, sy, sx = (float(v) for v in spacing)
    opacity = np.ascontiguousarray(opacity, dtype=np.float32)
    if opacity.ndim != 3 or opacity.shape[2] != nx:
        raise ParameterError(f"opacity slab must be (P, H, {nx}), not {opacity.shape}")
    n_planes, n_rows, _ = opacity.shape
    if not (first_plane >= 0 and first_plane + n_planes <= nz and n_planes >= 1):
        raise ParameterError(f"slab planes [{first_plane}, {first_plane + n_planes}) ∉ [0, {nz})")
    if not (first_row >= 0 and first_row + n_rows <= ny):
        raise ParameterError(f"slab rows [{first_row}, {first_row + n_rows}) ∉ [0, {ny})")
    gradient = _f32("gradient slab", gradient, (n_planes, n_rows, nx, 3))
    occupancy = np.ascontiguousarray(occupancy, dtype=np.int32)
    if occupancy.shape != (n_planes, n_rows, 2):
        raise ParameterError(f"occupancy slab must be {(n_planes, n_rows, 2)}")
    n_views, width = camera.views, camera.width
    _state("color", color, (n_views, n_rows, width, 3))
    _state("coverage", coverage, (n_views, n_rows, width))
    s_per = int(samples_per_voxel)
    if s_per < 1 or s_per != samples_per_voxel:
        raise ParameterError(
            f"samples_per_voxel must be a whole number ≥ 1, not {samples_per_voxel!r}"
        )
    if not (0.0 < a_max <= 1.0):
        raise ParameterError(f"a_max must lie in (0, 1], not {a_max!r}")
    j_lo, j_hi = (0, sample_count(nz, s_per)) if sample_range is None else sample_range
    centre = np.array([(nx - 1) * sx, (ny - 1) * sy, (nz - 1) * sz]) / 2.0
    packed = _shading_arrays(shading, centre)
    if shading.tissue_colours:
        if data is None:
            raise ParameterError("tissue colours need the data values of the slab")
        if np.shape(data) != opacity.shape:
            raise ParameterError(f"data slab must have shape {opacity.shape}")
        t_idx = shading.tissue_index(data)
        t_rgb = shading.tissue_table()[1]
    else:
        t_idx = np.zeros((1, 1, 1), dtype=np.int32)
        t_rgb = np.ones((1, 3))
    dc_k = -1.0 if shading.depth_cue_k is None else float(shading.depth_cue_k)
    if dc_k >= 0.0:
        _check_depth_cue(camera, nz, sz, nx, sx, dc_k)
    threads = numba.get_num_threads()
    per_row = max(1, (n_views * n_rows) // (8 * threads))
    vchunk = n_views if n_rows >= 8 * threads else max(1, min(n_views, per_row))
    # per view: colours of 2 planes × 3 float64 plus their int64 stamps = 64 bytes a column
    vchunk = min(vchunk, max(1, COLOUR_CACHE_BYTES // (64 * nx)))
    n_items = n_rows * -(-n_views // vchunk)
    n_blocks = max(1, min(n_items, 8 * threads))
    count = _sweep(
        color, coverage, opacity, gradient, occupancy, t_idx, t_rgb, bool(shading.tissue_colours),
        int(first_plane), int(first_row), nz, sz, sy, sx,
        camera.x0, camera.dx, camera.dxdz, camera.to_eye, camera.eye_plane, camera.path,
        float(camera.z_c), float(camera.x_c),
        packed["amb"], packed["kd"], packed["ks"], packed["nspec"], packed["n_int"],
        packed["head"], packed["has_head"], packed["lkind"], packed["lrgb"], packed["lvec"],
        dc_k >= 0.0, camera.viewing_distance + max(dc_k, 0.0), max(dc_k, 0.0),
        s_per, bool(opacity_correction), float(a_max), int(j_lo), int(j_hi), vchunk, n_blocks,
    )
    return int(count)


def _check_depth_cue(camera: Camera, nz: int, sz: float, nx: int, sx: float, k: float) -> None:
    xs = np.array([0.0, (nx - 1) * sx]) - camera.x_c
    zs = np.array([0.0, (nz - 1) * sz]) - camera.z_c
    ep = camera.eye_plane
    near = ep[:, 0] + np.minimum(ep[:, 1] * xs[0], ep[:, 1] * xs[1])
    near = near + np.minimum(ep[:, 2] * zs[0], ep[:, 2] * zs[1])
    if np.any(near + k <= 0):
        raise ParameterError("depth cueing: the volume reaches the eye; increase viewing_distance")


def render_in_memory(
    opacity: np.ndarray,
    gradient: np.ndarray,
    occupancy: np.ndarray | None,
    spacing: Sequence[float],
    camera: Camera,
    shading: Shading,
    samples_per_voxel: int = 2,
    opacity_correction: bool = True,
    a_max: float = 0.98,
    init: tuple[np.ndarray, np.ndarray] | None = None,
    rows: tuple[int, int] | None = None,
    views: Sequence[int] | None = None,
    slab: int | None = DEFAULT_SLAB,
    data: np.ndarray | None = None,
    sample_range: tuple[int, int] | None = None,
    stats: dict[str, int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Render volumes held in memory by sweeping slabs of ``slab`` planes front to back.

    Returns ``(color (V, H, W, 3), coverage (V, H, W))`` float32 for the chosen ``views``
    (indices into ``camera``, default all) and the row band ``rows = (start, stop)``
    (default all rows), starting from ``init`` (copied) or zeros. ``slab=None`` sweeps
    the whole volume in one call; ``occupancy=None`` computes it. If ``stats`` is given,
    its ``"samples"`` entry receives the number of samples composited.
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
    s_per = int(samples_per_voxel)
    j_lo, j_hi = (0, sample_count(nz, s_per)) if sample_range is None else sample_range
    k0 = 0
    composited = 0
    while True:
        k1 = min(nz, k0 + step)
        last = (k1 - 1) * s_per + (1 if k1 == nz else 0)
        if k0 * s_per < j_hi and last > j_lo:
            composited += sweep_slab(
                color, coverage, opacity[k0:k1, r0:r1], gradient[k0:k1, r0:r1],
                occupancy[k0:k1, r0:r1], first_plane=k0, first_row=r0,
                volume_shape=opacity.shape, spacing=spacing, camera=cam, shading=shading,
                samples_per_voxel=samples_per_voxel, opacity_correction=opacity_correction,
                a_max=a_max, sample_range=(j_lo, j_hi),
                data=None if data is None else data[k0:k1, r0:r1],
            )
        if k1 == nz:
            break
        k0 = k1 - 1
    if stats is not None:
        stats["samples"] = composited
    return color, coverage
