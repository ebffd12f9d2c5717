"""The sweep kernel against the float64 reference, analytic cases, and split invariance."""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest
from reference_renderer import reference_render

from holostream.errors import ParameterError
from holostream.params import PrinterGeometry
from holostream.raycast.camera import Camera
from holostream.raycast.kernel import (
    occupancy_of,
    render_in_memory,
    sample_count,
    sweep_slab,
)
from holostream.raycast.shading import Light, Material, Shading

TOL = 1e-4


def ref_shading(sh: Shading) -> dict:
    m = sh.material
    return {
        "k_a": m.k_a, "k_d": m.k_d, "k_s": m.k_s, "n": m.n, "ambient": sh.ambient,
        "lights": [(light.kind, light.colour, light.vector) for light in sh.lights],
        "depth_k": sh.depth_cue_k, "tissue": sh.tissue_colours,
    }


def ref_views(cam: Camera, kind: str, params) -> list[dict]:
    key = "s" if kind == "shear" else "theta"
    return [{"kind": kind, key: float(p), "D": cam.viewing_distance, "z_c": cam.z_c,
             "width": cam.width} for p in params]


def random_volume(shape, seed: int):
    """Random opacities with zero regions (planes, column blocks, speckle), random gradients."""
    rng = np.random.default_rng(seed)
    nz, ny, nx = shape
    op = rng.uniform(0, 0.45, shape)
    op[op < 0.12] = 0
    op[:, :, : nx // 4] = 0
    op[nz // 3 : nz // 3 + 2] = 0
    op[:, ny // 2] = 0
    grad = rng.normal(0, 30, (*shape, 3))
    grad[rng.random(shape) < 0.1] = 0
    data = rng.uniform(0, 100, shape)
    return op.astype(np.float32), grad.astype(np.float32), data


RICH = Shading(
    material=Material(0.1, 0.5, 0.6, 7.0),
    lights=(
        Light("headlight", (1.0, 0.9, 0.8)),
        Light("point", (0.5, 0.6, 0.7), (-20.0, 3.0, -30.0)),
        Light("directional", (0.3, 0.2, 0.1), (1.0, -1.0, -2.0)),
    ),
    ambient=(0.3, 0.4, 0.5),
    depth_cue_k=50.0,
    tissue_colours=((20.0, (1.0, 0.5, 0.5)), (60.0, (0.5, 1.0, 0.2))),
)
SHADINGS = {
    "rich": RICH,
    "thesis-skull": Shading.preset("thesis-skull"),
    "opaque-heart": Shading.preset("thesis-mri-opaque-heart"),
    "transparent-heart": Shading.preset("thesis-mri-transparent-heart"),
    "fractional-n": Shading(material=Material(0.05, 0.4, 0.5, 2.5),
                            lights=(Light("point", (1, 1, 1), (10.0, -5.0, -40.0)),)),
}

# (shape, spacing, camera kind, S, opacity correction, init, shading)
CASES = [
    ((9, 7, 11), (1.0, 1.0, 1.0), "shear", 1, True, False, "thesis-skull"),
    ((9, 7, 11), (1.3, 0.9, 1.1), "shear", 2, True, True, "rich"),
    ((9, 7, 11), (1.3, 0.9, 1.1), "angle", 3, False, False, "opaque-heart"),
    ((9, 7, 11), (0.8, 1.2, 1.0), "angle", 1, False, True, "rich"),
    ((16, 12, 20), (1.0, 1.0, 1.0), "shear", 3, False, True, "transparent-heart"),
    ((16, 12, 20), (1.5, 0.8, 0.8), "shear", 2, False, False, "fractional-n"),
    ((16, 12, 20), (1.5, 0.8, 0.8), "angle", 2, True, True, "thesis-skull"),
    ((16, 12, 20), (0.7, 1.0, 1.3), "angle", 3, True, False, "rich"),
]


def make_camera(kind: str, shape, spacing, width: int):
    if kind == "shear":
        geo = PrinterGeometry()  # the thesis's 100 views: shears up to ±0.386
        views = [0, 1, 37, 50, 98, 99]
        cam = Camera.stereogram(geo, shape, spacing, width=width).select(views)
        return cam, geo.shears()[views]
    angles = [-60.0, -33.0, 0.0, 17.0, 60.0]
    return Camera.turntable(angles, shape, spacing, width=width), angles


@pytest.mark.parametrize("case", CASES, ids=[f"{c[2]}-S{c[3]}-{c[6]}" for c in CASES])
def test_kernel_matches_reference(case) -> None:
    shape, spacing, kind, s_per, correct, with_init, name = case
    op, grad, data = random_volume(shape, seed=CASES.index(case))
    width = shape[2] + 5
    cam, params = make_camera(kind, shape, spacing, width)
    shading = SHADINGS[name]
    init = None
    if with_init:
        rng = np.random.default_rng(7)
        cov0 = rng.uniform(0, 0.6, (cam.views, shape[1], width)).astype(np.float32)
        cov0[:, 0, :3] = 0.99  # some rays already terminated
        col0 = (rng.uniform(0, 1, (*cov0.shape, 3)) * cov0[..., None]).astype(np.float32)
        init = (col0, cov0)
    color, coverage = render_in_memory(
        op, grad, None, spacing, cam, shading, samples_per_voxel=s_per,
        opacity_correction=correct, init=init, slab=4, data=data,
    )
    ref_c, ref_a = reference_render(
        op, grad, spacing, ref_views(cam, kind, params), ref_shading(shading), s_per, correct,
        0.98, init=init, data=data,
    )
    assert coverage.max() > 0.5  # the case exercises something
    assert np.abs(coverage - ref_a).max() <= TOL
    assert np.abs(color - ref_c).max() <= TOL


def test_kernel_matches_reference_on_sample_ranges() -> None:
    shape, spacing = (9, 7, 11), (1.0, 1.0, 1.0)
    op, grad, data = random_volume(shape, seed=5)
    cam, params = make_camera("shear", shape, spacing, 13)
    for rng_ in [(0, 7), (7, 17), (3, 4), (16, 17)]:
        color, coverage = render_in_memory(op, grad, None, spacing, cam, RICH, data=data,
                                           sample_range=rng_, slab=3)
        ref_c, ref_a = reference_render(op, grad, spacing, ref_views(cam, "shear", params),
                                        ref_shading(RICH), 2, True, 0.98, sample_range=rng_,
                                        data=data)
        assert np.abs(coverage - ref_a).max() <= TOL
        assert np.abs(color - ref_c).max() <= TOL


# --------------------------------------------------------------------------- analytic


def slab_transmittance(alpha: float, k1: int, k2: int, s_per: int, expo: float) -> float:
    """Transmittance of planes k1…k2 of opacity α (zero elsewhere), sampled S per plane.

    Samples with t in [k1, k2] see α: (k2 − k1)·S + 1 of them. Between plane k1 − 1 and
    k1 (and k2 and k2 + 1) opacity ramps linearly: the samples at w = m/S see α·m/S on
    each side, m = 1 … S − 1. Each sample transmits (1 − α_t)^expo.
    """
    inner = (k2 - k1) * s_per + 1
    t = (1 - alpha) ** (expo * inner)
    for m in range(1, s_per):
        t *= (1 - alpha * m / s_per) ** (2 * expo)
    return t


@pytest.mark.parametrize("s_per", [1, 2, 3])
@pytest.mark.parametrize("correct", [True, False])
def test_homogeneous_slab_transmittance(s_per: int, correct: bool) -> None:
    """Exponent ℓ/sz = sqrt(1 + s²)/S: the thickness (k2 − k1 + 1/S)·sz times the path factor."""
    shape, spacing, alpha, k1, k2 = (14, 3, 90), (1.5, 1.0, 1.0), 0.1, 3, 9
    op = np.zeros(shape, np.float32)
    op[k1 : k2 + 1] = alpha  # fills x: the image's rays never leave the volume
    grad = np.zeros((*shape, 3), np.float32)
    stereo = Camera.stereogram(PrinterGeometry(), shape, spacing, width=21).select(
        [0, 13, 49, 50, 80, 99])
    turn = Camera.turntable([-60.0, -20.0, 0.0, 45.0, 60.0], shape, spacing, width=15)
    for cam in (stereo, turn):
        _, coverage = render_in_memory(op, grad, None, spacing, cam, Shading(),
                                       samples_per_voxel=s_per, opacity_correction=correct,
                                       a_max=1.0)
        for v in range(cam.views):
            expo = cam.path[v] / s_per if correct else 1.0
            want = slab_transmittance(alpha, k1, k2, s_per, expo)
            np.testing.assert_allclose(1 - coverage[v], want, atol=2e-6)


def centroid(coverage_row: np.ndarray) -> float:
    cols = np.arange(coverage_row.size)
    return float((coverage_row * cols).sum() / coverage_row.sum())


def test_shear_plane_point_is_fixed_and_parallax_has_opposite_signs() -> None:
    shape, spacing = (11, 5, 41), (1.0, 1.0, 1.0)  # z_c = plane 5
    geo = PrinterGeometry()
    views = [0, 20, 49, 50, 70, 99]
    cam = Camera.stereogram(geo, shape, spacing, width=61).select(views)
    grad = np.zeros((*shape, 3), np.float32)
    found = {}
    for name, plane in (("front", 1), ("centre", 5), ("back", 9)):
        op = np.zeros(shape, np.float32)
        op[plane, 2, 23] = 0.6
        _, coverage = render_in_memory(op, grad, None, spacing, cam, Shading(), slab=3)
        found[name] = coverage[:, 2]
    # on the shear plane: the same pixel in every view (u = x = 23 mm ↔ column 23 − 20 + 30)
    assert set(np.argmax(found["centre"], axis=1)) == {33}
    cen = [centroid(r) for r in found["centre"]]
    np.testing.assert_allclose(cen, 33.0, atol=0.02)
    front = [centroid(r) for r in found["front"]]
    back = [centroid(r) for r in found["back"]]
    assert np.all(np.diff(front) < 0) and np.all(np.diff(back) > 0)
    # and by the parallax of the geometry: u = x + (z − z_c)·s_i
    np.testing.assert_allclose(front, 33 - 4 * geo.shears()[views], atol=0.05)
    np.testing.assert_allclose(back, 33 + 4 * geo.shears()[views], atol=0.05)


@pytest.mark.parametrize("kind", ["shear", "angle"])
def test_mirror_views_of_a_symmetric_volume(kind: str) -> None:
    shape, spacing = (12, 6, 17), (1.2, 1.0, 0.9)
    rng = np.random.default_rng(11)
    op = rng.uniform(0, 0.4, shape)
    op[op < 0.15] = 0
    op = ((op + op[:, :, ::-1]) / 2).astype(np.float32)
    g = rng.normal(0, 10, (*shape, 3))
    grad = np.empty_like(g)
    grad[..., 0] = g[..., 0] - g[:, :, ::-1, 0]  # ∂d/∂x flips sign under x ↦ −x
    grad[..., 1:] = g[..., 1:] + g[:, :, ::-1, 1:]
    grad = grad.astype(np.float32)
    if kind == "shear":
        n = 100
        cam = Camera.stereogram(PrinterGeometry(views=n), shape, spacing, width=23)
        pairs = [(0, 99), (10, 89), (49, 50)]
    else:
        cam = Camera.turntable([-50.0, -10.0, 10.0, 50.0], shape, spacing, width=23)
        pairs = [(0, 3), (1, 2)]
    for shading in (Shading.preset("thesis-skull"), Shading.preset("thesis-mri-transparent-heart")):
        color, coverage = render_in_memory(op, grad, None, spacing, cam, shading)
        assert coverage.max() > 0.3
        for a, b in pairs:
            np.testing.assert_allclose(coverage[a], coverage[b][:, ::-1], atol=2e-6)
            np.testing.assert_allclose(color[a], color[b][:, ::-1], atol=2e-6)


def test_binary_cube_shows_two_faces_and_a_transparent_interior() -> None:
    """SPEC §3's test volume: a cube of 255 in zeros, 255 ↦ 0.08, scaled by |∇d|."""
    shape, spacing = (16, 16, 16), (1.0, 1.0, 1.0)
    d = np.zeros(shape)
    d[4:12, 4:12, 4:12] = 255.0
    gz, gy, gx = np.gradient(d, *spacing)
    grad = np.stack([gx, gy, gz], axis=-1).astype(np.float32)
    mag = np.linalg.norm(grad, axis=-1)
    op = (0.08 * np.minimum(1, mag / 127.5) * (d == 255)).astype(np.float32)
    assert op[4:12, 6:10, 6:10].any() and not op[5:11, 5:11, 5:11].any()
    cam = Camera.turntable(0.0, shape, spacing, width=16)  # head-on, headlight at the eye
    shading = Shading.preset("thesis-skull")
    color, coverage = render_in_memory(op, grad, None, spacing, cam, shading, a_max=1.0)
    # the central ray (x = 7.5 between columns 7 and 8, rows 5…10): samples at t = 3.5,
    # 4, 4.5 see 0.04, 0.08, 0.04 (and again at 10.5, 11, 11.5); exponent 1/2 each
    face = (1 - 0.04) ** 0.5 * (1 - 0.08) ** 0.5 * (1 - 0.04) ** 0.5
    np.testing.assert_allclose(coverage[0, 5:11, 5:11], 1 - face**2, atol=1e-6)
    np.testing.assert_allclose(coverage[0, :3], 0.0)  # rays that miss the cube
    np.testing.assert_allclose(coverage[0, :, :3], 0.0)
    # the front part alone (up to the cube's middle) is one face's worth: the interior adds nothing
    mid = 2 * 8
    front, front_a = render_in_memory(op, grad, None, spacing, cam, shading, a_max=1.0,
                                      sample_range=(0, mid))
    np.testing.assert_allclose(front_a[0, 5:11, 5:11], 1 - face, atol=1e-6)
    inner, inner_a = render_in_memory(op, grad, None, spacing, cam, shading, a_max=1.0,
                                      sample_range=(2 * 5, 2 * 10))
    np.testing.assert_allclose(inner_a[0, 5:11, 5:11], 0.0, atol=1e-7)
    # both faces face the eye (two-sided): lit by the headlight, not just ambient
    lit = 0.0025 + np.array([1.0, 0.95, 0.7]) * (0.15 + 0.9)
    shade = color[0, 5:11, 5:11] / coverage[0, 5:11, 5:11, None]
    assert np.all(shade > 0.5 * lit) and np.all(shade <= lit + 1e-6)


# --------------------------------------------------------------------------- splitting


@pytest.fixture(scope="module")
def split_case():
    shape, spacing = (16, 12, 20), (1.1, 0.9, 1.0)
    op, grad, data = random_volume(shape, seed=21)
    cam = Camera.stereogram(PrinterGeometry(views=7, slit_width=20.0), shape, spacing, width=24)
    shading = RICH
    kw = {"samples_per_voxel": 3, "data": data}
    full = render_in_memory(op, grad, None, spacing, cam, shading, slab=None, **kw)
    return op, grad, spacing, cam, shading, kw, full


def test_slab_sizes_are_bit_identical(split_case) -> None:
    op, grad, spacing, cam, shading, kw, (color, coverage) = split_case
    occ = occupancy_of(op)
    for slab in (2, 3, 7, 15, 16):
        c, a = render_in_memory(op, grad, occ, spacing, cam, shading, slab=slab, **kw)
        assert np.array_equal(c, color) and np.array_equal(a, coverage)


def test_view_groups_and_row_bands_are_bit_identical(split_case) -> None:
    op, grad, spacing, cam, shading, kw, (color, coverage) = split_case
    parts = [render_in_memory(op, grad, None, spacing, cam, shading, views=v, slab=5, **kw)
             for v in ([0, 1, 2], [3], [4, 5, 6])]
    assert np.array_equal(np.concatenate([p[0] for p in parts]), color)
    assert np.array_equal(np.concatenate([p[1] for p in parts]), coverage)
    c, a = render_in_memory(op, grad, None, spacing, cam, shading, views=[6, 2], **kw)
    assert np.array_equal(c, color[[6, 2]]) and np.array_equal(a, coverage[[6, 2]])
    bands = [render_in_memory(op, grad, None, spacing, cam, shading, rows=r, slab=4, **kw)
             for r in ((0, 1), (1, 7), (7, 12))]
    assert np.array_equal(np.concatenate([b[0] for b in bands], axis=1), color)
    assert np.array_equal(np.concatenate([b[1] for b in bands], axis=1), coverage)


def test_thread_count_does_not_change_results(split_case) -> None:
    op, grad, spacing, cam, shading, kw, (color, coverage) = split_case
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        c, a = render_in_memory(op, grad, None, spacing, cam, shading, **kw)
    finally:
        numba.set_num_threads(before)
    assert np.array_equal(c, color) and np.array_equal(a, coverage)


def test_depth_split_continues_from_the_front_state(split_case) -> None:
    op, grad, spacing, cam, shading, kw, (color, coverage) = split_case
    end = sample_count(op.shape[0], 3)
    for j in (1, 13, 21, 30, end - 1):  # mid-pair and on plane boundaries
        front = render_in_memory(op, grad, None, spacing, cam, shading, sample_range=(0, j),
                                 slab=4, **kw)
        back = render_in_memory(op, grad, None, spacing, cam, shading, sample_range=(j, end),
                                init=front, slab=6, **kw)
        np.testing.assert_allclose(back[0], color, atol=1e-6, rtol=0)
        np.testing.assert_allclose(back[1], coverage, atol=1e-6, rtol=0)


def test_two_plane_slabs_through_sweep_slab(split_case) -> None:
    """The thesis's working set: only two planes in memory per call."""
    op, grad, spacing, cam, shading, kw, (color, coverage) = split_case
    nz, ny, nx = op.shape
    c = np.zeros_like(color)
    a = np.zeros_like(coverage)
    occ = occupancy_of(op)
    total = 0
    for k in range(nz - 1):
        total += sweep_slab(c, a, op[k : k + 2], grad[k : k + 2], occ[k : k + 2],
                            first_plane=k, first_row=0, volume_shape=op.shape,
                            spacing=spacing, camera=cam, shading=shading, samples_per_voxel=3,
                            data=kw["data"][k : k + 2])
    assert total > 0
    assert np.array_equal(c, color) and np.array_equal(a, coverage)


# --------------------------------------------------------------------------- odds and ends


def test_occupancy_of() -> None:
    op = np.zeros((2, 3, 6), np.float32)
    op[0, 1, 2] = 0.5
    op[0, 1, 4] = 0.1
    op[1, 2, 0] = 1.0
    occ = occupancy_of(op)
    assert occ.dtype == np.int32 and occ.shape == (2, 3, 2)
    assert occ[0, 1].tolist() == [2, 4] and occ[1, 2].tolist() == [0, 0]
    assert occ[0, 0].tolist() == [-1, -1] and occ[1, 1].tolist() == [-1, -1]


def test_empty_volume_and_single_plane() -> None:
    spacing = (1.0, 1.0, 1.0)
    op = np.zeros((5, 4, 6), np.float32)
    grad = np.zeros((5, 4, 6, 3), np.float32)
    cam = Camera.turntable([0.0, 30.0], op.shape, spacing)
    c, a = render_in_memory(op, grad, None, spacing, cam, Shading())
    assert not c.any() and not a.any()
    one = np.full((1, 4, 6), 0.5, np.float32)
    cam1 = Camera.turntable(0.0, one.shape, spacing, width=6)
    c, a = render_in_memory(one, grad[:1], None, spacing, cam1, Shading(),
                            opacity_correction=False)
    np.testing.assert_allclose(a, 0.5)


def test_depth_cue_darkens_with_distance() -> None:
    shape, spacing = (20, 3, 12), (1.0, 1.0, 1.0)
    op = np.zeros(shape, np.float32)
    grad = np.zeros((*shape, 3), np.float32)
    grad[[2, 17], :, :, 2] = -1.0  # normals toward the viewer; elsewhere ambient (= 0)
    op[2, :, :] = 0.5
    op[17, :, :] = 0.5
    cam = Camera.turntable(0.0, shape, spacing, width=12)
    sh = Shading(material=Material(0.0, 1.0, 0.0, 1.0), depth_cue_k=0.0)
    near, _ = render_in_memory(op, grad, None, spacing, cam, sh, sample_range=(0, 10))
    far, _ = render_in_memory(op, grad, None, spacing, cam, sh, sample_range=(30, 39))
    ratio = near[0, 1, 5, 0] / far[0, 1, 5, 0]
    assert ratio == pytest.approx((500 + 17 - 9.5) / (500 + 2 - 9.5), rel=1e-4)


def test_parameter_errors() -> None:
    spacing = (1.0, 1.0, 1.0)
    op = np.zeros((4, 3, 5), np.float32)
    grad = np.zeros((4, 3, 5, 3), np.float32)
    cam = Camera.turntable(0.0, op.shape, spacing)
    for kwargs in ({"a_max": 0.0}, {"a_max": 1.5}, {"samples_per_voxel": 0},
                   {"samples_per_voxel": 1.5}, {"slab": 1}, {"rows": (2, 2)},
                   {"init": (np.zeros(3), np.zeros(3))}):
        with pytest.raises(ParameterError):
            render_in_memory(op, grad, None, spacing, cam, Shading(), **kwargs)
    with pytest.raises(ParameterError):
        render_in_memory(op, grad[:, :, :4], None, spacing, cam, Shading())
    with pytest.raises(ParameterError, match="data"):
        render_in_memory(op, grad, None, spacing, cam, RICH)
    bad_cam = Camera.turntable(0.0, (4, 2, 5), spacing)
    with pytest.raises(ParameterError, match="rows"):
        render_in_memory(op, grad, None, spacing, bad_cam, Shading())


def test_shading_parameters() -> None:
    bone = Shading.preset("thesis-skull")
    assert bone.material == Material(0.0025, 0.15, 0.9, 20.0)
    assert bone.lights == (Light("headlight", (1.0, 0.95, 0.7)),)
    assert bone.background == (0.78, 0.3, 0.68)
    heart = Shading.preset("thesis-mri-opaque-heart")
    assert [light.vector for light in heart.lights] == [(-50, 0, -100), (50, 0, -100),
                                                         (0, 0, -100)]
    assert heart.material.k_s == 0.95 and heart.background == (0.66, 0.66, 0.66)
    clear = Shading.preset("thesis-mri-transparent-heart")
    assert clear.lights[2].vector == (0.0, 0.0, -50.0) and clear.material.k_s == 0.9
    sh = Shading.from_dict({
        "preset": "thesis-skull", "depth_cue_k": 20, "ambient": [0.5, 0.5, 0.5],
        "material": {"K_A": 0.1, "k_d": 0.2, "k_s": 0.3, "n": 4},
        "lights": [{"kind": "point", "color": [1, 0, 0], "position": [0, 0, -10]},
                   {"kind": "directional", "direction": [0, 0, -1]}, {"kind": "headlight"}],
        "tissue_colours": [{"value": 0, "colour": [1, 1, 1]}, [100, [1, 0.5, 0.5]]],
    })
    assert sh.background == bone.background and sh.depth_cue_k == 20.0
    assert sh.material == Material(0.1, 0.2, 0.3, 4.0) and len(sh.lights) == 3
    assert sh.tissue_index(np.array([-5, 0, 99.9, 100, 1e6])).tolist() == [0, 0, 0, 1, 1]
    bad = [
        lambda: Light("spot", (1, 1, 1), (0, 0, 1)),
        lambda: Light("point", (1, 1, 1)),
        lambda: Light("headlight", (1, 1, 1), (0, 0, 1)),
        lambda: Light("directional", (1, 1, 1), (0, 0, 0)),
        lambda: Light("headlight", (1, -1, 1)),
        lambda: Material(k_d=-0.1),
        lambda: Shading(depth_cue_k=-1.0),
        lambda: Shading(tissue_colours=((5.0, (1, 1, 1)), (5.0, (1, 1, 1)))),
        lambda: Shading.preset("nope"),
        lambda: Shading.from_dict({"lights": {"kind": "headlight"}}),
        lambda: Shading.from_dict({"colour": 1}),
    ]
    for make in bad:
        with pytest.raises(ParameterError):
            make()
    assert math.isclose(Shading().material.n, 20.0)


# --------------------------------------------------------------------------- shading math


def _phong_reference(n_vec, p, v_vec, lights, head, k_d, k_s, n):
    """SPEC §4's lit term in plain numpy (two-sided; a headlight has L = V)."""
    nv = float(n_vec @ v_vec)
    nn = n_vec if nv >= 0 else -n_vec  # N faces the eye
    out = np.zeros(3)
    for kind, rgb, vec in lights:
        lv = np.asarray(vec, float) - (p if kind == 1 else 0.0)
        lv = lv / np.linalg.norm(lv)
        rl = 2 * (nn @ lv) * nn - lv
        out += np.asarray(rgb) * (k_d * max(0.0, nn @ lv) + k_s * max(0.0, rl @ v_vec) ** n)
    rh = 2 * nv * nv - 1
    out += np.asarray(head) * (k_d * abs(nv) + k_s * max(0.0, rh) ** n)
    return out


@pytest.mark.parametrize("n", [7.0, 2.5, 0.0])
def test_shading_functions_follow_the_phong_formula(n: float) -> None:
    from holostream.raycast.phong import (
        PhongCoefficients,
        depth_cue,
        phong_colour,
        phong_terms,
        unit_normal,
    )

    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(2, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    lights = [(0, (0.9, 0.5, 0.2), dirs[0]), (1, (0.3, 0.8, 0.6), (40.0, -25.0, -60.0)),
              (0, (0.2, 0.2, 0.9), dirs[1])]
    kind = np.array([k for k, _, _ in lights], np.int64)
    rgb = np.array([c for _, c, _ in lights], np.float64)
    vec = np.array([v for _, _, v in lights], np.float64)
    head = (1.0, 0.95, 0.7)
    k_d, k_s = 0.4, 0.7
    coef = PhongCoefficients(k_d, k_s, n, int(n) if n.is_integer() else -1, True, head)
    normal = np.zeros((2, 4, 3))
    diffuse = np.zeros((2, 2, 4, 3))
    reflect = np.zeros((2, 4, 3, 3))
    checked_sides = set()
    for _ in range(40):
        g = rng.normal(0, 50, 3)
        p = rng.uniform(0, 30, 3)
        view = rng.normal(size=3)
        view /= np.linalg.norm(view)
        has, nx, ny, nz = unit_normal(*g)
        assert has
        np.testing.assert_allclose([nx, ny, nz], g / np.linalg.norm(g), rtol=1e-15)
        phong_terms(nx, ny, nz, *p, kind, rgb, vec, k_d, normal, diffuse, reflect, 1, 2)
        got = phong_colour(normal, diffuse, reflect, 1, 2, *view, rgb, coef)
        want = _phong_reference(np.array([nx, ny, nz]), p, view, lights, head, k_d, k_s, n)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)
        checked_sides.add(bool(np.dot([nx, ny, nz], view) < 0))
    assert checked_sides == {True, False}  # both sides of two-sided lighting were seen
    assert unit_normal(1e-7, 0.0, 0.0)[0] is False
    assert unit_normal(np.nan, 0.0, 0.0)[0] is False
    assert depth_cue(550.0, 500.0, 0.0) == pytest.approx(500.0 / 550.0, rel=1e-15)
    assert depth_cue(520.0, 530.0, 30.0) == pytest.approx(530.0 / 550.0, rel=1e-15)


def test_specular_power() -> None:
    from holostream.raycast.phong import specular_power

    xs = np.linspace(0.0, 1.0, 101)
    for n in (1, 2, 7, 20, 64):
        got = np.array([specular_power(x, float(n), n) for x in xs])
        np.testing.assert_allclose(got, xs**n, rtol=1e-13, atol=1e-300)
    assert specular_power(0.0, 0.0, 0) == 1.0  # max(0, R·V)^0 = 1
    assert specular_power(0.3, 2.5, -1) == 0.3**2.5
