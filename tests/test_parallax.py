"""Full-parallax, perspective and hogel cameras: the general sweep against the float64
reference for arbitrary rays, analytic cases, the HPO centre view, and split invariance."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from reference_renderer import RayView, reference_render_rays
from test_kernel import RICH, SHADINGS, random_volume, ref_shading

from holostream.errors import ParameterError
from holostream.params import HogelGeometry, PrinterGeometry, parse_views
from holostream.raycast.camera import Camera
from holostream.raycast.kernel import render_in_memory
from holostream.raycast.rays import hogel_directions, hogel_images, view_grid
from holostream.raycast.shading import Shading
from holostream.raycast.sweep_rays import render_rays_in_memory, sweep_rays_slab

TOL = 1e-4
SHAPE = (10, 12, 14)
SPACING = (1.2, 0.9, 1.0)
# views far off-axis: 3 × 3 grid with the outer eyes at ±45 % of the viewing distance
WIDE = PrinterGeometry(views=3, slit_width=60.0, magnification=1.5, viewing_distance=200.0,
                       h2_width=14.0)


# ---------------------------------------------------------------- reference views, from geometry

def _image_plane(nz, ny, nx, sz, sy, sx, width, height):
    x_c, y_c, z_c = (nx - 1) * sx / 2, (ny - 1) * sy / 2, (nz - 1) * sz / 2
    u = x_c + (np.arange(width) - (width - 1) / 2) * sy
    w = y_c + (np.arange(height) - (height - 1) / 2) * sy
    origin = np.stack(np.broadcast_arrays(u[None, :], w[:, None], np.full((1, 1), z_c)),
                      axis=-1)
    return origin, (x_c, y_c, z_c)


def grid_reference_views(geometry, grid, shape, spacing, family, width, height):
    """The views of a grid built from eyes: each eye at its offset on the plane
    ``z = z_c − D``; sheared views look along (−e_x, −e_y, D), perspective ones through
    the eye."""
    nz, ny, nx = shape
    sz, sy, sx = spacing
    origin, (x_c, y_c, z_c) = _image_plane(nz, ny, nx, sz, sy, sx, width, height)
    d, p = geometry.viewing_distance, geometry.eyepoint_spacing
    rows, cols = grid
    out = []
    for m in range(rows):
        for n in range(cols):
            eye = np.array([x_c + (n - (cols - 1) / 2) * p, y_c + (m - (rows - 1) / 2) * p,
                            z_c - d])
            toward = eye - np.array([x_c, y_c, z_c])
            V = toward / np.linalg.norm(toward)
            if family == "sheared":
                direction = np.broadcast_to(-toward, origin.shape)
                out.append(RayView(origin, direction, V, d, z_c))
            else:
                out.append(RayView(origin, origin - eye, V, d, z_c, eye=eye))
    return out


def hogel_reference_views(hogels: HogelGeometry, shape, spacing, d):
    """Direction views from the hogels: the ray of hogel (r, c) toward eye tangents
    (t_x, t_y) leaves toward the viewer, ``x(z) = hx − (z − z_c)·t_x``."""
    nz, ny, nx = shape
    sz, sy, sx = spacing
    x_c, y_c, z_c = (nx - 1) * sx / 2, (ny - 1) * sy / 2, (nz - 1) * sz / 2
    n_h, n_v = hogels.directions
    half_h = math.tan(math.radians(hogels.field_of_view[0]) / 2)
    half_v = math.tan(math.radians(hogels.field_of_view[1]) / 2)
    hx = x_c + (np.arange(hogels.columns) - (hogels.columns - 1) / 2) * hogels.pitch
    hy = y_c + (np.arange(hogels.rows) - (hogels.rows - 1) / 2) * hogels.pitch
    origin = np.stack(np.broadcast_arrays(hx[None, :], hy[:, None], np.full((1, 1), z_c)),
                      axis=-1)
    out = []
    for b in range(n_v):
        for a in range(n_h):
            tx = half_h * ((2 * a + 1) / n_h - 1)
            ty = half_v * ((2 * b + 1) / n_v - 1)
            V = np.array([tx, ty, -1.0]) / math.sqrt(1 + tx * tx + ty * ty)
            out.append(RayView(origin, np.broadcast_to(-V, origin.shape), V, d, z_c))
    return out


def _check(cam, views, shading, s_per=2, correct=True, seed=3, a_max=0.98):
    op, grad, data = random_volume(SHAPE, seed)
    sh = SHADINGS[shading] if isinstance(shading, str) else shading
    tissue = data if sh.tissue_colours else None
    col, cov = render_rays_in_memory(op, grad, None, SPACING, cam, sh, s_per, correct,
                                     a_max=a_max, slab=4, data=tissue)
    ref_c, ref_a = reference_render_rays(op, grad, SPACING, views, ref_shading(sh), s_per,
                                         correct, a_max=a_max, data=tissue)
    assert cov.max() > 0.3  # the views see something
    np.testing.assert_allclose(cov, ref_a, atol=TOL, rtol=0)
    np.testing.assert_allclose(col, ref_c, atol=TOL, rtol=0)


@pytest.mark.parametrize("family,shading,s_per,correct", [
    ("sheared", "rich", 2, True),
    ("sheared", "thesis-skull", 1, False),
    ("perspective", "rich", 2, True),
    ("perspective", "fractional-n", 3, True),
])
def test_view_grid_matches_reference(family, shading, s_per, correct) -> None:
    cam = view_grid(WIDE, (3, 3), SHAPE, SPACING, family=family, width=13, height=11)
    views = grid_reference_views(WIDE, (3, 3), SHAPE, SPACING, family, 13, 11)
    _check(cam, views, shading, s_per, correct)


def test_hogels_match_reference_including_plate_corners() -> None:
    # 4 × 3 hogels of 3 × 3 directions over 70° × 60°: corner hogels' extreme directions
    hogels = HogelGeometry(columns=4, rows=3, pitch=2.5, directions=(3, 3),
                           field_of_view=(70.0, 60.0))
    cam = hogel_directions(hogels, SHAPE, SPACING, viewing_distance=150.0)
    views = hogel_reference_views(hogels, SHAPE, SPACING, 150.0)
    _check(cam, views, RICH)


def test_hogel_images_transpose_direction_views() -> None:
    hogels = HogelGeometry(columns=4, rows=3, pitch=1.0, directions=(5, 2),
                           field_of_view=(30.0, 20.0))
    rng = np.random.default_rng(0)
    views = rng.random((10, 3, 4, 3))
    images = hogel_images(views, hogels)
    assert images.shape == (12, 2, 5, 3)
    for r_h in range(3):
        for c_h in range(4):
            for b in range(2):
                for a in range(5):
                    assert np.array_equal(images[r_h * 4 + c_h, b, a], views[b * 5 + a, r_h, c_h])


def test_full_parallax_centre_view_is_the_hpo_centre_view() -> None:
    op, grad, data = random_volume((12, 10, 16), 5)
    spacing = (1.1, 0.8, 1.0)
    geo = PrinterGeometry(views=5, slit_width=8.0, magnification=1.3, viewing_distance=120.0,
                          h2_width=14.0)
    hpo = Camera.stereogram(geo, op.shape, spacing)
    grid = view_grid(geo, (3, 5), op.shape, spacing, family="sheared")
    for sh in (RICH, SHADINGS["thesis-skull"]):
        tissue = data if sh.tissue_colours else None
        h_col, h_cov = render_in_memory(op, grad, None, spacing, hpo, sh, data=tissue)
        g_col, g_cov = render_rays_in_memory(op, grad, None, spacing, grid, sh, data=tissue)
        # the middle row of the grid (M = 3) is the HPO stereogram, view for view
        np.testing.assert_allclose(g_cov[5:10], h_cov, atol=1e-5, rtol=0)
        np.testing.assert_allclose(g_col[5:10], h_col, atol=1e-5, rtol=0)
        assert np.array_equal(g_cov[7], h_cov[2]) and np.array_equal(g_col[7], h_col[2])
        assert np.array_equal(g_cov[5:10], h_cov) and np.array_equal(g_col[5:10], h_col)


def _blob(shape, at):
    """A small opaque blob (one voxel, trilinear) at voxel index ``at``."""
    op = np.zeros(shape, np.float32)
    op[at] = 1.0
    return op, np.zeros((*shape, 3), np.float32)


def _centroid(image: np.ndarray) -> tuple[float, float]:
    total = image.sum()
    rows, cols = np.indices(image.shape)
    return float((rows * image).sum() / total), float((cols * image).sum() / total)


@pytest.mark.parametrize("family", ["sheared", "perspective"])
def test_image_plane_point_is_fixed_and_depth_moves_oppositely(family) -> None:
    shape, spacing = (21, 21, 21), (1.0, 1.0, 1.0)
    geo = PrinterGeometry(views=3, slit_width=20.0, magnification=1.0, viewing_distance=100.0,
                          h2_width=21.0)
    cam = view_grid(geo, (3, 3), shape, spacing, family=family)
    sh = Shading(ambient=(1.0, 1.0, 1.0))
    d, p, z_c = 100.0, 20.0, 10.0
    centres = {}
    for dk in (0, -6, 6):  # at the image plane, in front, behind
        op, grad = _blob(shape, (10 + dk, 10, 10))
        _, cov = render_rays_in_memory(op, grad, None, spacing, cam, sh, a_max=1.0)
        centres[dk] = [_centroid(cov[v]) for v in range(9)]
    for v in range(9):
        assert centres[0][v] == pytest.approx((10.0, 10.0), abs=0.02)
    for v in range(9):
        m, n = divmod(v, 3)
        ex, ey = (n - 1) * p, (m - 1) * p
        for dk in (-6, 6):
            dz = float(dk)
            if family == "sheared":  # the point is seen where x(z) = u − dz·e/D meets it
                shift_x, shift_y = dz * ex / d, dz * ey / d
            else:  # the ray from the eye through the point meets z_c at u
                shift_x = dz * ex / (d + dz) * 1.0
                shift_y = dz * ey / (d + dz) * 1.0
            r, c = centres[dk][v]
            assert c - 10.0 == pytest.approx(shift_x, abs=0.05)
            assert r - 10.0 == pytest.approx(shift_y, abs=0.05)
        if n != 1:  # in front and behind move in opposite directions
            assert (centres[-6][v][1] - 10) * (centres[6][v][1] - 10) < 0
        if m != 1:
            assert (centres[-6][v][0] - 10) * (centres[6][v][0] - 10) < 0
    assert z_c == (shape[0] - 1) / 2


@pytest.mark.parametrize("s_per", [1, 2, 3])
def test_oblique_slab_transmittance(s_per) -> None:
    # a homogeneous volume seen along oblique rays: A = 1 − (1 − α)^(samples·path/S)
    shape, spacing = (8, 40, 40), (1.0, 1.0, 1.0)
    alpha = 0.05
    op = np.full(shape, alpha, np.float32)
    grad = np.zeros((*shape, 3), np.float32)
    hogels = HogelGeometry(columns=4, rows=4, pitch=1.0, directions=(3, 3),
                           field_of_view=(90.0, 70.0))
    cam = hogel_directions(hogels, shape, spacing)
    _, cov = render_rays_in_memory(op, grad, None, spacing, cam, Shading(), s_per, a_max=1.0)
    tx, ty = hogels.tangents()
    samples = (shape[0] - 1) * s_per + 1
    for v in range(9):
        b, a = divmod(v, 3)
        path = math.sqrt(1 + tx[a] ** 2 + ty[b] ** 2)
        expected = 1 - (1 - alpha) ** (samples * path / s_per)
        np.testing.assert_allclose(cov[v], expected, rtol=2e-6)


# ---------------------------------------------------------------- splitting

@pytest.fixture(scope="module")
def split_case():
    op, grad, data = random_volume((14, 16, 18), 11)
    cam = view_grid(WIDE, (3, 4), op.shape, (1.0, 1.0, 1.0), family="perspective", width=17)
    ref = render_rays_in_memory(op, grad, None, (1.0, 1.0, 1.0), cam, RICH, data=data)
    return op, grad, data, cam, ref


def test_views_bands_and_slabs_split_bit_identically(split_case) -> None:
    op, grad, data, cam, (col, cov) = split_case
    sp = (1.0, 1.0, 1.0)
    for slab in (2, 5, None):
        c, a = render_rays_in_memory(op, grad, None, sp, cam, RICH, slab=slab, data=data,
                                     halo_only=slab != 5)
        assert np.array_equal(c, col) and np.array_equal(a, cov)
    for views in ([0, 5, 11], [3]):
        for rows in ((0, 5), (5, 6), (6, 16)):
            c, a = render_rays_in_memory(op, grad, None, sp, cam, RICH, rows=rows,
                                         views=views, data=data)
            assert np.array_equal(c, col[views, rows[0]:rows[1]])
            assert np.array_equal(a, cov[views, rows[0]:rows[1]])


def test_thread_count_does_not_change_results(split_case) -> None:
    op, grad, data, cam, (col, cov) = split_case
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        c, a = render_rays_in_memory(op, grad, None, (1.0, 1.0, 1.0), cam, RICH, data=data)
    finally:
        numba.set_num_threads(old)
    assert np.array_equal(c, col) and np.array_equal(a, cov)


def test_a_slab_missing_the_halo_is_refused(split_case) -> None:
    op, grad, data, cam, _ = split_case
    state = (np.zeros((cam.views, 4, cam.width, 3), np.float32),
             np.zeros((cam.views, 4, cam.width), np.float32))
    with pytest.raises(ParameterError, match="miss the rows"):
        sweep_rays_slab(*state, op[:, 4:8], grad[:, 4:8],
                        np.zeros((14, 4, 2), np.int32), first_plane=0, first_row=4,
                        image_row=4, volume_shape=op.shape, spacing=(1.0, 1.0, 1.0),
                        camera=cam, shading=Shading())


def test_parse_views_and_eyes_inside_the_volume() -> None:
    assert parse_views("100") == 100
    assert parse_views("16x8") == (8, 16)
    for bad in ("4x", "ax3", "2x0", "1x2x3"):
        with pytest.raises(ParameterError):
            parse_views(bad)
    near = PrinterGeometry(views=3, viewing_distance=3.0)
    with pytest.raises(ParameterError, match="perspective eye"):
        view_grid(near, (1, 3), SHAPE, SPACING, family="perspective")
