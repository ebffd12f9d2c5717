"""The general sweep: advance separable straight rays (:mod:`holostream.raycast.rays`)
through a slab of planes, front to back, for full-parallax, perspective and hogel cameras.

Sampling is the HPO kernel's (:mod:`holostream.raycast.kernel`): global samples
``j = 0 … (Z − 1)·S`` at ``z = (j/S)·sz``, plane pair ``k = j // S``, fraction
``w = (j − k·S)/S``, the last plane alone. At a sample the ray of view ``v``, image row
``r``, column ``c`` is at ``y = Y0[v, r] + dz·SY[v, r]`` (one value for the whole row) and
``x = (ax0 + dz·bx0) + c·(ax1 + dz·bx1)`` (``dz = z − z_c``); with ``fy = y/sy``,
``jy = floor(fy)``, ``g = fy − jy`` and ``fx = x/sx``, ``i = floor(fx)``, ``f = fx − i``,
opacity and colour are **trilinear** over the eight voxels of rows ``jy, jy + 1``, columns
``i, i + 1``, planes ``k, k + 1``: bilinear in ``(x, y)`` in each plane, linear in ``z``
(voxels outside the volume are 0); opacity in the order ``y``, ``x``, ``z`` (the rows'
``y`` interpolation, ``(1 − g)·α(jy) + g·α(jy + 1)`` per column and plane, is done once per
sample depth and shared by consecutive views with the same ``fy``: the views of one grid
row), colour in the order ``x``, ``y``, ``z``. Opacity correction uses each ray's own path
length per unit depth, ``α_s = 1 − (1 − α)^(sqrt(1 + SX² + SY²)/S)``; compositing and early
termination are the HPO kernel's (``C ← C + (1 − A)·α_s·c``, ``A ← A + (1 − A)·α_s``, a
ray stops at ``A ≥ a_max``), state rounded to float32 after every sample. With ``SY = 0``
and rows on the volume's rows (``g = 0``) every formula reduces to the HPO kernel's
arithmetic operation for operation.

Voxel colours (Phong, :mod:`holostream.raycast.phong`, with the view's ``V``; depth cue
from the eye's distance) are computed on demand for the voxels live rays sample near
non-zero opacity and cached per item (one image row × a view group), per view, for the
two planes and two rows in use, never as a volume. A voxel's colour is evaluated for every
view of its "y family" at once (the consecutive views of the group whose rays of the image
row have the same ``y`` at every depth: a grid row of a perspective or sheared grid), in
loops over the family's views that the compiler vectorises, with
:func:`~holostream.raycast.phong.phong_colour`'s arithmetic in its order (so the colours
are those of one evaluation per view); views whose rays there have terminated get colours
they never use. Families of fewer than :data:`FAMILY_MIN_VIEWS` views are evaluated view
by view. Work skipped without changing results:
samples whose rows hold no non-empty voxel in either plane, columns whose rays pass no run
of non-empty voxels (:func:`pair_runs`, per plane pair and row pair of the slab, shared by
every view of a call; the occupancy bounds its scan), terminated rays (the "next live ray"
union-find), samples whose four row-interpolated opacities are zero. Per view and depth
the live samples are listed first (opacity interpolated), then handled in three passes,
each a loop of independent iterations: corrected opacities, the voxel colours not yet
cached (listed, then evaluated), compositing.

A call holds the state of image rows ``[image_row, image_row + H)`` and the volume rows
``[first_row, first_row + R)``: the band's rows and their halo (the rows its rays reach,
:meth:`~holostream.raycast.rays.RayCamera.rows_reached`); the wrapper refuses a slab that
misses a row a ray samples. Items (image row, view group; a group's colour caches within
:data:`GROUP_CACHE_BYTES`) are dealt cyclically to ``prange`` blocks;
results are bit-identical however the work is split (views, bands, slabs, threads).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from holostream.errors import ParameterError
from holostream.params import A_MAX, SLAB_PLANES
from holostream.raycast.kernel import (  # the HPO kernel's helpers, shared as they are
    _interpolated_opacity,
    _next_live,
    _packed_shading,
    _state,
    checked_slab,
    occupancy_of,
    slab_walk,
    tissue_lookup,
    work_split,
)
from holostream.raycast.opacity_correction import corrected_opacity
from holostream.raycast.phong import (
    PhongCoefficients,
    depth_cue,
    phong_colour,
    phong_terms,
    unit_normal,
)
from holostream.raycast.rays import RayCamera
from holostream.raycast.shading import Shading

GROUP_CACHE_BYTES = 512 << 10
"""Bound on the per-view colour caches of one view group (a core's L2: every view of the
group is visited per plane pair; 16 views of 253 columns, 0.95 of the CPU time of 128 views
in one group on 128 perspective views, docs/perf-notes.md)."""


FAMILY_MIN_VIEWS = 8
"""The fewest views of a y family whose voxel colours are evaluated together (loops over
the views); smaller families are evaluated view by view (docs/perf-notes.md, CPU time
against view by view: families of 16 views 0.87-0.91, of 8 views 0.995, of 4 views
1.07)."""


class _Geom(NamedTuple):
    """Where the slab and the state lie: plane and row offsets, the volume, spacing."""

    first_plane: int
    first_row: int  # volume row of slab row 0
    image_row: int  # image row of state row 0
    planes: int
    rows: int  # the volume's rows
    sz: float
    sy: float
    sx: float
    z_c: float
    x_c: float
    y_c: float
    point_eye: bool


@njit(inline="always")
def _eye_distance(px, py, pz, v, point_eye, eyep, eplane, x_c, y_c, z_c):  # noqa: ANN001
    """Distance from view ``v``'s eye to the voxel at ``(px, py, pz)`` for the depth cue:
    Euclidean from a point eye (perspective), else along the view axis from the eye
    plane (``eplane[v] = (d0, n_x, n_y, n_z)``: ``d0 + n·(p − centre)``)."""
    if point_eye:
        ex = px - eyep[v, 0]
        ey = py - eyep[v, 1]
        ez = pz - eyep[v, 2]
        return math.sqrt(ex * ex + ey * ey + ez * ez)
    return (eplane[v, 0] + eplane[v, 1] * (px - x_c) + eplane[v, 2] * (py - y_c)
            + eplane[v, 3] * (pz - z_c))


@njit(cache=True, error_model="numpy")
def _block(b, n_blocks, color, coverage, opac, grad, n_run, runs, t_idx, t_rgb, use_tissue,
           geom, cam, sh, march, vchunk):  # noqa: ANN001
    """The items ``b, b + n_blocks, …`` (an item: one image row, a group of ``vchunk``
    views, swept plane pair by plane pair with the views inside: views of one row sample
    nearby volume rows, which stay in the cache)."""
    ax0, ax1, bx0, bx1, ay0, ay1, by0, by1, veye, eyep, eplane = cam
    s_per, correct, a_max, j_lo, j_hi = march
    k0, q0, rimg0 = geom.first_plane, geom.first_row, geom.image_row
    nz, ny_vol = geom.planes, geom.rows
    sz, sy, sx, z_c, x_c, y_c = geom.sz, geom.sy, geom.sx, geom.z_c, geom.x_c, geom.y_c
    amb, head, lkind, lrgb, lvec = sh.ambient, sh.head, sh.kind, sh.rgb, sh.vector
    phong = PhongCoefficients(sh.k_d, sh.k_s, sh.n, sh.n_int, sh.has_head,
                              (head[0], head[1], head[2]))
    cue_on, cue_scale, cue_k = sh.depth_cue, sh.cue_scale, sh.cue_k
    amb0, amb1, amb2 = amb[0], amb[1], amb[2]
    point_eye = geom.point_eye
    n_views, n_rows, width = color.shape[0], color.shape[1], color.shape[2]
    n_planes, n_srows, nx_vox = opac.shape
    n_lights = lkind.shape[0]
    n_groups = (n_views + vchunk - 1) // vchunk
    n_items = n_rows * n_groups
    k_first = j_lo // s_per
    k_last = (j_hi - 1) // s_per
    # the voxels' view-independent terms (normal, diffuse sums, reflection vectors;
    # phong.phong_terms) shared by the group's views, per slot (2·plane parity + row
    # parity), valid where t_stamp = the voxel's key; lit = 0 where only ambient applies
    normal = np.zeros((4, nx_vox, 3))
    diffuse = np.zeros((2, 4, nx_vox, 3))
    reflect = np.zeros((4, nx_vox, max(n_lights, 1), 3))
    lit = np.zeros((4, nx_vox), dtype=np.int8)
    t_stamp = np.empty((4, nx_vox), dtype=np.int64)
    # per view of the group: voxel colours of the two planes and rows in use (valid where
    # stamp = the voxel's key), the "next live ray" union-find, exponents per column
    cc = np.zeros((vchunk, 4, nx_vox, 3))
    stamp = np.empty((vchunk, 4, nx_vox), dtype=np.int64)
    nxt = np.empty((vchunk, width + 1), dtype=np.int64)
    expo_c = np.empty((vchunk, width))
    cand = np.empty(width, dtype=np.int64)
    l_c = np.empty(width, dtype=np.int64)  # the live samples of a view and depth
    l_i = np.empty(width, dtype=np.int64)
    l_f = np.empty(width)
    l_a = np.empty(width)
    l_e = np.empty(width)  # their opacity-correction exponents
    e_col = np.empty(8 * width, dtype=np.int64)  # the colours to evaluate
    e_q = np.empty(8 * width, dtype=np.int64)
    # per view of the group: V, and the first and last + 1 view of its "y family" (the
    # consecutive views whose rays of this image row have the same y at every depth: a
    # grid row); a voxel's colours are evaluated for a whole family at once, in loops over
    # its views, and the family's first view holds the stamps
    v_x = np.empty(vchunk)
    v_y = np.empty(vchunk)
    v_z = np.empty(vchunk)
    w_x = np.empty(vchunk)  # V of the views of the family last evaluated, from index 0
    w_y = np.empty(vchunk)
    w_z = np.empty(vchunk)
    n_fam_of = -1
    fam_lo = np.empty(vchunk, dtype=np.int64)
    fam_hi = np.empty(vchunk, dtype=np.int64)
    u_nv = np.empty(vchunk)  # per view of a family: N·V, R·V, the power, the colour
    u_rv = np.empty(vchunk)
    u_p = np.empty(vchunk)
    u_b = np.empty(vchunk)
    u_d0 = np.empty(vchunk)
    u_d1 = np.empty(vchunk)
    u_d2 = np.empty(vchunk)
    spec_at_zero = phong.n == 0.0  # max(0, R·V)^0 = 1 even where R·V ≤ 0
    k_s, k_d, spec_n, n_int = phong.k_s, phong.k_d, phong.n, phong.n_int
    hd0, hd1, hd2 = phong.head
    # per sample depth of the plane pair: the opacity of the rows jy, jy + 1 interpolated
    # in y at the depth's fy, front and back plane (0 outside columns [line_lo, line_hi]),
    # shared by the consecutive views whose rays of this row have the same fy (a grid row)
    line_a = np.zeros((s_per, nx_vox))
    line_b = np.zeros((s_per, nx_vox))
    line_k = np.empty(s_per, dtype=np.int64)
    line_fy = np.empty(s_per)
    line_lo = np.zeros(s_per, dtype=np.int64)
    line_hi = np.full(s_per, -1, dtype=np.int64)
    count = 0
    for item in range(b, n_items, n_blocks):
        r = item // n_groups
        va = (item % n_groups) * vchunk
        vb = min(n_views, va + vchunk)
        rg = rimg0 + r
        t_stamp[:, :] = -1
        line_k[:] = -1
        n_fam_of = -1
        for v in range(va, vb):
            vl = v - va
            y0v = ay0[v] + rg * ay1[v]
            syv = by0[v] + rg * by1[v]
            v_x[vl], v_y[vl], v_z[vl] = veye[v, 0], veye[v, 1], veye[v, 2]
            if (vl > 0 and y0v == ay0[v - 1] + rg * ay1[v - 1]
                    and syv == by0[v - 1] + rg * by1[v - 1]):
                fam_lo[vl] = fam_lo[vl - 1]
            else:
                fam_lo[vl] = vl
            for c in range(width):
                sxc = bx0[v] + c * bx1[v]
                expo_c[vl, c] = math.sqrt(1.0 + sxc * sxc + syv * syv) / s_per
                nxt[vl, c] = c if coverage[v, r, c] < a_max else c + 1
            nxt[vl, width] = width
            stamp[vl, :, :] = -1
        for vl in range(vb - va - 1, -1, -1):
            last = vl == vb - va - 1 or fam_lo[vl + 1] == vl + 1
            fam_hi[vl] = vl + 1 if last else fam_hi[vl + 1]
        for vl in range(vb - va):  # a small family: each view on its own, as scalars
            if fam_hi[vl] - fam_lo[vl] < FAMILY_MIN_VIEWS:
                fam_lo[vl] = vl
                fam_hi[vl] = vl + 1
        for k in range(k_first, k_last + 1):
            ka = k - k0
            single = k == nz - 1
            kb = ka if single else ka + 1
            k_b = k if single else k + 1
            any_live = False
            for v in range(va, vb):
                vl = v - va
                if _next_live(nxt, vl, 0) >= width:
                    continue  # every ray of this view and row has terminated
                any_live = True
                y0v = ay0[v] + rg * ay1[v]
                syv = by0[v] + rg * by1[v]
                for j in range(max(j_lo, k * s_per), min(j_hi, (k + 1) * s_per)):
                    w = (j - k * s_per) / s_per
                    one = single or w == 0.0
                    z = (j / s_per) * sz
                    dz = z - z_c
                    fy = (y0v + dz * syv) / sy
                    jy = math.floor(fy)
                    g = fy - jy
                    ly1 = jy - q0
                    ly2 = ly1 + 1
                    in1 = 0 <= jy < ny_vol and 0 <= ly1 < n_srows
                    in2 = g != 0.0 and 0 <= jy + 1 < ny_vol and 0 <= ly2 < n_srows
                    # the live rays near the runs of non-empty voxels of rows jy, jy + 1
                    lyi = ly1 + 1
                    if lyi < 0 or lyi > n_srows:
                        continue
                    nr = n_run[ka, lyi]
                    if nr == 0:
                        continue
                    sj = j - k * s_per
                    if line_k[sj] != k or line_fy[sj] != fy:  # y-interpolate rows jy, jy + 1
                        for i in range(line_lo[sj], line_hi[sj] + 1):
                            line_a[sj, i] = 0.0
                            line_b[sj, i] = 0.0
                        lo = max(0, math.floor(runs[ka, lyi, 0, 0] / sx))
                        hi = min(nx_vox - 1, math.ceil(runs[ka, lyi, nr - 1, 1] / sx))
                        for i in range(lo, hi + 1):
                            a1 = np.float64(opac[ka, ly1, i]) if in1 else 0.0
                            a2 = np.float64(opac[ka, ly2, i]) if in2 else 0.0
                            line_a[sj, i] = (1.0 - g) * a1 + g * a2
                            if not one:
                                b1 = np.float64(opac[kb, ly1, i]) if in1 else 0.0
                                b2 = np.float64(opac[kb, ly2, i]) if in2 else 0.0
                                line_b[sj, i] = (1.0 - g) * b1 + g * b2
                        line_k[sj] = k
                        line_fy[sj] = fy
                        line_lo[sj] = lo
                        line_hi[sj] = hi
                    base = ax0[v] + dz * bx0[v]
                    step = ax1[v] + dz * bx1[v]
                    inv = 1.0 / step
                    n_cand = 0
                    c_done = 0
                    for run in range(nr):
                        c_a = max(c_done, math.floor((runs[ka, lyi, run, 0] - base) * inv) - 1)
                        c_b = min(width - 1, math.ceil((runs[ka, lyi, run, 1] - base) * inv) + 1)
                        if c_b < c_a:
                            continue
                        c_done = c_b + 1
                        nc = _next_live(nxt, vl, c_a)
                        while nc <= c_b:
                            cand[n_cand] = nc
                            n_cand += 1
                            nc = _next_live(nxt, vl, nc + 1)
                    n_live = 0
                    for h in range(n_cand):
                        c = cand[h]
                        fx = (base + c * step) / sx
                        i = math.floor(fx)
                        f = fx - i
                        in_x1 = 0 <= i < nx_vox
                        in_x2 = 0 <= i + 1 < nx_vox
                        a1 = line_a[sj, i] if in_x1 else 0.0
                        a2 = line_a[sj, i + 1] if in_x2 else 0.0
                        b1 = b2 = 0.0
                        if not one:
                            b1 = line_b[sj, i] if in_x1 else 0.0
                            b2 = line_b[sj, i + 1] if in_x2 else 0.0
                        alpha = _interpolated_opacity(a1, a2, b1, b2, f, w, one)
                        if not alpha > 0.0:
                            continue
                        l_c[n_live] = c
                        l_i[n_live] = i
                        l_f[n_live] = f
                        l_a[n_live] = alpha
                        n_live += 1
                    # three passes over the live samples (independent work in a row):
                    # corrected opacities, the voxel colours they use, compositing
                    if correct:  # contiguous exponents first: LLVM vectorises the second loop
                        for h in range(n_live):
                            l_e[h] = expo_c[vl, l_c[h]]
                        for h in range(n_live):
                            l_a[h] = corrected_opacity(l_a[h], l_e[h])
                    n_eval = 0
                    ld = fam_lo[vl]
                    u_lo, n_fam = ld, fam_hi[vl] - ld
                    if n_fam_of != ld:  # the family's V from index 0 (loops LLVM vectorises)
                        n_fam_of = ld
                        for u in range(n_fam):
                            w_x[u] = v_x[u_lo + u]
                            w_y[u] = v_y[u_lo + u]
                            w_z[u] = v_z[u_lo + u]
                    for h in range(n_live):
                        i = l_i[h]
                        # the voxels used whose colours are not cached yet (once per item)
                        for q in range(8):
                            qi = q & 1
                            qy = (q >> 1) & 1
                            qz = q >> 2
                            if qz and one:
                                continue
                            if (qy == 0 and not in1) or (qy == 1 and not in2):
                                continue
                            col = i + qi
                            if col < 0 or col >= nx_vox:
                                continue
                            kg = k if qz == 0 else k_b
                            row = jy + qy
                            sl = 2 * (kg & 1) + (row & 1)
                            key = kg * (ny_vol + 1) + row
                            if stamp[ld, sl, col] == key:
                                continue
                            stamp[ld, sl, col] = key
                            e_col[n_eval] = col
                            e_q[n_eval] = q >> 1
                            n_eval += 1
                    for h in range(n_eval):  # the colours missing, voxel by voxel
                        col = e_col[h]
                        qy = e_q[h] & 1
                        qz = e_q[h] >> 1
                        kg = k if qz == 0 else k_b
                        row = jy + qy
                        sl = 2 * (kg & 1) + (row & 1)
                        key = kg * (ny_vol + 1) + row
                        kl = ka if qz == 0 else kb
                        ly = ly1 + qy
                        px, py, pz = col * sx, row * sy, kg * sz
                        if t_stamp[sl, col] != key:  # the view-independent terms
                            t_stamp[sl, col] = key
                            has, gnx, gny, gnz = unit_normal(
                                np.float64(grad[kl, ly, col, 0]),
                                np.float64(grad[kl, ly, col, 1]),
                                np.float64(grad[kl, ly, col, 2]))
                            lit[sl, col] = has
                            if has:
                                phong_terms(gnx, gny, gnz, px, py, pz, lkind, lrgb, lvec,
                                            phong.k_d, normal, diffuse, reflect, sl, col)
                        if n_fam == 1:  # one view: phong.phong_colour itself
                            c0, c1, c2 = amb0, amb1, amb2
                            if lit[sl, col]:
                                d0, d1, d2 = phong_colour(normal, diffuse, reflect, sl, col,
                                                          v_x[vl], v_y[vl], v_z[vl], lrgb,
                                                          phong)
                                if cue_on:
                                    d_eye = _eye_distance(px, py, pz, v, point_eye, eyep,
                                                          eplane, x_c, y_c, z_c)
                                    fdc = depth_cue(d_eye, cue_scale, cue_k)
                                    d0, d1, d2 = d0 * fdc, d1 * fdc, d2 * fdc
                                c0, c1, c2 = c0 + d0, c1 + d1, c2 + d2
                            if use_tissue:
                                tt = t_idx[kl, ly, col]
                                c0, c1, c2 = (c0 * t_rgb[tt, 0], c1 * t_rgb[tt, 1],
                                              c2 * t_rgb[tt, 2])
                            cc[vl, sl, col, 0] = c0
                            cc[vl, sl, col, 1] = c1
                            cc[vl, sl, col, 2] = c2
                            continue
                        # the colours of the voxel for every view of the family, each
                        # loop over the views (phong.phong_colour's arithmetic, in order)
                        if lit[sl, col]:
                            n0, n1, n2 = (normal[sl, col, 0], normal[sl, col, 1],
                                          normal[sl, col, 2])
                            f00, f01, f02 = diffuse[0, sl, col, 0], diffuse[0, sl, col, 1], \
                                diffuse[0, sl, col, 2]
                            f10, f11, f12 = diffuse[1, sl, col, 0], diffuse[1, sl, col, 1], \
                                diffuse[1, sl, col, 2]
                            for u in range(n_fam):
                                nv = n0 * w_x[u] + n1 * w_y[u] + n2 * w_z[u]
                                u_nv[u] = nv
                                back = nv < 0.0  # two-sided: N faces the eye
                                u_d0[u] = f10 if back else f00
                                u_d1[u] = f11 if back else f01
                                u_d2[u] = f12 if back else f02
                            for li in range(n_lights + (1 if phong.has_head else 0)):
                                head_l = li == n_lights  # L = V: R·V = 2(N·V)² − 1
                                if head_l:
                                    for u in range(n_fam):
                                        u_rv[u] = 2.0 * u_nv[u] * u_nv[u] - 1.0
                                else:
                                    r0, r1, r2 = (reflect[sl, col, li, 0],
                                                  reflect[sl, col, li, 1],
                                                  reflect[sl, col, li, 2])
                                    for u in range(n_fam):
                                        u_rv[u] = r0 * w_x[u] + r1 * w_y[u] + r2 * w_z[u]
                                if n_int < 0:  # phong.specular_power, view by view
                                    for u in range(n_fam):
                                        u_p[u] = max(u_rv[u], 0.0) ** spec_n
                                else:
                                    for u in range(n_fam):
                                        u_p[u] = 1.0
                                        u_b[u] = max(u_rv[u], 0.0)
                                    e = n_int
                                    while e > 0:
                                        if e & 1:
                                            for u in range(n_fam):
                                                u_p[u] *= u_b[u]
                                        for u in range(n_fam):
                                            u_b[u] *= u_b[u]
                                        e >>= 1
                                if head_l:
                                    for u in range(n_fam):
                                        sp = k_d * abs(u_nv[u])
                                        if u_rv[u] > 0.0 or spec_at_zero:
                                            sp += k_s * u_p[u]
                                        u_d0[u] += hd0 * sp
                                        u_d1[u] += hd1 * sp
                                        u_d2[u] += hd2 * sp
                                else:
                                    g0, g1, g2 = lrgb[li, 0], lrgb[li, 1], lrgb[li, 2]
                                    for u in range(n_fam):
                                        sp = k_s * u_p[u]
                                        on = u_rv[u] > 0.0 or spec_at_zero
                                        u_d0[u] = u_d0[u] + g0 * sp if on else u_d0[u]
                                        u_d1[u] = u_d1[u] + g1 * sp if on else u_d1[u]
                                        u_d2[u] = u_d2[u] + g2 * sp if on else u_d2[u]
                            if cue_on:
                                for u in range(n_fam):
                                    ue = va + u_lo + u
                                    d_eye = _eye_distance(px, py, pz, ue, point_eye, eyep,
                                                          eplane, x_c, y_c, z_c)
                                    fdc = depth_cue(d_eye, cue_scale, cue_k)
                                    u_d0[u] *= fdc
                                    u_d1[u] *= fdc
                                    u_d2[u] *= fdc
                            for u in range(n_fam):
                                u_d0[u] = amb0 + u_d0[u]
                                u_d1[u] = amb1 + u_d1[u]
                                u_d2[u] = amb2 + u_d2[u]
                        else:
                            for u in range(n_fam):
                                u_d0[u], u_d1[u], u_d2[u] = amb0, amb1, amb2
                        if use_tissue:
                            tt = t_idx[kl, ly, col]
                            m0, m1, m2 = t_rgb[tt, 0], t_rgb[tt, 1], t_rgb[tt, 2]
                            for u in range(n_fam):
                                u_d0[u] *= m0
                                u_d1[u] *= m1
                                u_d2[u] *= m2
                        for u in range(n_fam):
                            cc[u_lo + u, sl, col, 0] = u_d0[u]
                            cc[u_lo + u, sl, col, 1] = u_d1[u]
                            cc[u_lo + u, sl, col, 2] = u_d2[u]
                    for h in range(n_live):
                        c, i, f, a_s = l_c[h], l_i[h], l_f[h], l_a[h]
                        in_x1 = 0 <= i < nx_vox
                        in_x2 = 0 <= i + 1 < nx_vox
                        u11, u12 = in1 and in_x1, in1 and in_x2
                        u21, u22 = in2 and in_x1, in2 and in_x2
                        # composite front to back
                        sa1 = 2 * (k & 1) + (jy & 1)
                        sa2 = 2 * (k & 1) + ((jy + 1) & 1)
                        sb1 = 2 * (k_b & 1) + (jy & 1)
                        sb2 = 2 * (k_b & 1) + ((jy + 1) & 1)
                        acc = np.float64(coverage[v, r, c])
                        t = (1.0 - acc) * a_s
                        for ch in range(3):
                            p11 = cc[vl, sa1, i, ch] if u11 else 0.0
                            p12 = cc[vl, sa1, i + 1, ch] if u12 else 0.0
                            p21 = cc[vl, sa2, i, ch] if u21 else 0.0
                            p22 = cc[vl, sa2, i + 1, ch] if u22 else 0.0
                            cs = ((1.0 - g) * ((1.0 - f) * p11 + f * p12)
                                  + g * ((1.0 - f) * p21 + f * p22))
                            if not one:
                                p11 = cc[vl, sb1, i, ch] if u11 else 0.0
                                p12 = cc[vl, sb1, i + 1, ch] if u12 else 0.0
                                p21 = cc[vl, sb2, i, ch] if u21 else 0.0
                                p22 = cc[vl, sb2, i + 1, ch] if u22 else 0.0
                                cb = ((1.0 - g) * ((1.0 - f) * p11 + f * p12)
                                      + g * ((1.0 - f) * p21 + f * p22))
                                cs = (1.0 - w) * cs + w * cb
                            color[v, r, c, ch] = np.float32(color[v, r, c, ch] + t * cs)
                        new_a = np.float32(acc + t)
                        coverage[v, r, c] = new_a
                        if new_a >= a_max:
                            nxt[vl, c] = c + 1
                        count += 1
            if not any_live:
                break  # every ray of the group and row has terminated
    return count


@njit(cache=True)
def pair_runs(opac: np.ndarray, occ: np.ndarray, sx: float) -> tuple[np.ndarray, np.ndarray]:
    """Per slab plane pair ``(kl, kl + 1)`` (the last plane alone) and row pair
    ``(li − 1, li)`` (``li = 0 … R``; rows outside the slab are empty), the runs of columns
    with opacity > 0 in any of the four rows (gaps ≤ 2 columns merged), as x ranges in mm
    widened by a column each side: a sample at ``x`` reads a run's voxels only inside it.
    Returns the counts ``(P, R + 1)`` and the runs ``(P, R + 1, n, 2)``; the occupancy
    bounds the columns scanned."""
    n_planes, n_rows, nx = opac.shape
    counts = np.zeros((n_planes, n_rows + 1), dtype=np.int64)
    runs = np.empty((n_planes, n_rows + 1, 1, 2))
    for fill in range(2):
        for kl in range(n_planes):
            kb = kl + 1 if kl + 1 < n_planes else kl
            for li in range(n_rows + 1):
                lo, hi = nx, -1
                for k in (kl, kb):
                    for ly in (li - 1, li):
                        if 0 <= ly < n_rows and occ[k, ly, 0] >= 0:
                            lo = min(lo, occ[k, ly, 0])
                            hi = max(hi, occ[k, ly, 1])
                n = 0
                last = -10
                for ii in range(lo, hi + 1):
                    nonzero = False
                    for k in (kl, kb):
                        for ly in (li - 1, li):
                            if 0 <= ly < n_rows and opac[k, ly, ii] > 0:
                                nonzero = True
                    if nonzero:
                        if n > 0 and ii - last <= 3:
                            if fill:
                                runs[kl, li, n - 1, 1] = (ii + 1) * sx
                        else:
                            if fill:
                                runs[kl, li, n, 0] = (ii - 1) * sx
                                runs[kl, li, n, 1] = (ii + 1) * sx
                            n += 1
                        last = ii
                counts[kl, li] = n
        if not fill:
            runs = np.empty((n_planes, n_rows + 1, max(1, counts.max()), 2))
    return counts, runs


@njit(cache=True, parallel=True)
def _sweep(color, coverage, opac, grad, n_run, runs, t_idx, t_rgb, use_tissue, geom, cam, sh,
           march, vchunk, n_blocks):  # noqa: ANN001
    counts = np.zeros(n_blocks, dtype=np.int64)
    for b in prange(n_blocks):
        counts[b] = _block(b, n_blocks, color, coverage, opac, grad, n_run, runs, t_idx,
                           t_rgb, use_tissue, geom, cam, sh, march, vchunk)
    return counts.sum()


def sweep_rays_slab(
    color: np.ndarray,
    coverage: np.ndarray,
    opacity: np.ndarray,
    gradient: np.ndarray,
    occupancy: np.ndarray,
    *,
    first_plane: int,
    first_row: int,
    image_row: int,
    volume_shape: Sequence[int],
    spacing: Sequence[float],
    camera: RayCamera,
    shading: Shading,
    samples_per_voxel: int = 2,
    opacity_correction: bool = True,
    a_max: float = A_MAX,
    sample_range: tuple[int, int] | None = None,
    data: np.ndarray | None = None,
) -> int:
    """Advance the state of ``camera``'s views for image rows ``[image_row, image_row + H)``
    through the planes ``[first_plane, first_plane + P)`` of the volume rows
    ``[first_row, first_row + R)`` (the band and its halo). Arguments as
    :func:`holostream.raycast.kernel.sweep_slab`; the formulas are in the module docstring.
    Returns the number of samples composited. Raises :class:`ParameterError` when the slab
    misses a volume row that a ray of the band samples."""
    nz, ny, nx = (int(v) for v in volume_shape)
    sz, sy, sx = (float(v) for v in spacing)
    inp = checked_slab(opacity, gradient, occupancy, data, first_plane=first_plane,
                       first_row=first_row, volume_shape=volume_shape,
                       samples_per_voxel=samples_per_voxel, a_max=a_max,
                       sample_range=sample_range, shading=shading)
    n_srows = inp.opacity.shape[1]
    n_views, width = camera.views, camera.width
    n_rows = coverage.shape[1] if isinstance(coverage, np.ndarray) and coverage.ndim == 3 else 0
    _state("color", color, (n_views, n_rows, width, 3))
    _state("coverage", coverage, (n_views, n_rows, width))
    if not (image_row >= 0 and image_row + n_rows <= camera.height):
        raise ParameterError(f"image rows [{image_row}, {image_row + n_rows}) ∉ "
                             f"[0, {camera.height})")
    s_per, j_start, j_stop = inp.samples_per_voxel, inp.j_start, inp.j_stop
    if j_stop <= j_start or n_views == 0 or n_rows == 0:
        return 0
    depth = (j_start / s_per * sz, (j_stop - 1) / s_per * sz)
    q0, q1 = camera.rows_reached(image_row, image_row + n_rows, depth, sy, ny)
    if q0 < first_row or q1 > first_row + n_srows:
        raise ParameterError(f"slab rows [{first_row}, {first_row + n_srows}) miss the rows "
                             f"[{q0}, {q1}) the band's rays reach")
    camera.check_monotone(depth)
    centre = np.array([(nx - 1) * sx, (ny - 1) * sy, (nz - 1) * sz]) / 2.0
    packed = _packed_shading(shading, centre, camera.viewing_distance, shading.depth_cue_k)
    if shading.depth_cue_k is not None:
        _check_depth_cue(camera, (nz, ny, nx), (sz, sy, sx), float(shading.depth_cue_k))
    geom = _Geom(int(first_plane), int(first_row), int(image_row), nz, ny, sz, sy, sx,
                 float(camera.z_c), float(camera.x_c), float(camera.y_c),
                 bool(camera.point_eye))
    f64 = np.ascontiguousarray
    cam = (f64(camera.ax0, np.float64), f64(camera.ax1, np.float64),
           f64(camera.bx0, np.float64), f64(camera.bx1, np.float64),
           f64(camera.ay0, np.float64), f64(camera.ay1, np.float64),
           f64(camera.by0, np.float64), f64(camera.by1, np.float64),
           f64(camera.to_eye, np.float64), f64(camera.eye, np.float64),
           f64(camera.eye_plane, np.float64))
    march = (s_per, bool(opacity_correction), float(a_max), j_start, j_stop)
    # per view: colours of 4 slots × 3 float64 plus their int64 stamps = 128 bytes a column
    vchunk, n_blocks = work_split(n_views, n_rows, GROUP_CACHE_BYTES // (128 * nx))
    n_run, runs = pair_runs(inp.opacity, inp.occupancy, sx)
    t_idx, t_rgb = tissue_lookup(shading, data)
    return int(_sweep(color, coverage, inp.opacity, inp.gradient, n_run, runs, t_idx, t_rgb,
                      bool(shading.tissue_colours), geom, cam, packed, march, vchunk,
                      n_blocks))


def _check_depth_cue(camera: RayCamera, shape: Sequence[int], spacing: Sequence[float],
                     k: float) -> None:
    """Refuse depth cueing where the volume reaches an eye (``d_eye + K ≤ 0``)."""
    nz, ny, nx = shape
    sz, sy, sx = spacing
    corners = np.array([[x, y, z] for x in (0.0, (nx - 1) * sx) for y in (0.0, (ny - 1) * sy)
                        for z in (0.0, (nz - 1) * sz)])
    rel = corners - np.array([camera.x_c, camera.y_c, camera.z_c])
    if camera.point_eye:
        near = np.zeros(camera.views)  # a distance is ≥ 0
    else:
        near = (camera.eye_plane[:, 0] + rel @ camera.eye_plane[:, 1:].T).min(axis=0)
    if np.any(near + k <= 0):
        raise ParameterError("depth cueing: the volume reaches the eye; increase viewing_distance")


def render_rays_in_memory(
    opacity: np.ndarray,
    gradient: np.ndarray,
    occupancy: np.ndarray | None,
    spacing: Sequence[float],
    camera: RayCamera,
    shading: Shading,
    samples_per_voxel: int = 2,
    opacity_correction: bool = True,
    a_max: float = A_MAX,
    rows: tuple[int, int] | None = None,
    views: Sequence[int] | None = None,
    slab: int | None = SLAB_PLANES,
    data: np.ndarray | None = None,
    sample_range: tuple[int, int] | None = None,
    halo_only: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Render a volume held in memory with the general sweep, slab by slab (overlapping by
    one plane), for image rows ``rows`` (default all) of ``views`` (default all); each call
    gets only the band's rows and halo when ``halo_only``. Returns colour
    ``(V, H, W, 3)`` (premultiplied) and coverage ``(V, H, W)``, float32."""
    opacity = np.asarray(opacity)
    nz, ny, nx = opacity.shape
    sz, sy, sx = (float(v) for v in spacing)
    if occupancy is None:
        occupancy = occupancy_of(opacity)
    r0, r1 = (0, camera.height) if rows is None else (int(rows[0]), int(rows[1]))
    if not 0 <= r0 < r1 <= camera.height:
        raise ParameterError(f"row band {rows!r} must lie within [0, {camera.height})")
    cam = camera if views is None else camera.select(views)
    shape = (cam.views, r1 - r0, cam.width)
    color = np.zeros((*shape, 3), dtype=np.float32)
    coverage = np.zeros(shape, dtype=np.float32)
    q0, q1 = cam.rows_reached(r0, r1, (0.0, (nz - 1) * sz), sy, ny) if halo_only else (0, ny)
    step = nz if slab is None else int(slab)
    s_per = int(samples_per_voxel)
    for k0, k1, samples in slab_walk(nz, step, s_per, sample_range):
        sweep_rays_slab(
            color, coverage, opacity[k0:k1, q0:q1], gradient[k0:k1, q0:q1],
            occupancy[k0:k1, q0:q1], first_plane=k0, first_row=q0, image_row=r0,
            volume_shape=opacity.shape, spacing=spacing, camera=cam, shading=shading,
            samples_per_voxel=s_per, opacity_correction=opacity_correction, a_max=a_max,
            sample_range=samples, data=None if data is None else data[k0:k1, q0:q1])
    return color, coverage
