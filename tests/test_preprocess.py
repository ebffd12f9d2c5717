"""Preprocessing stages against whole-volume numpy / scipy references."""

from __future__ import annotations

import weakref

import numpy as np
import pytest
from scipy import ndimage

from holostream.errors import InputError, ParameterError
from holostream.store.limits import WINDOW_PLANES
from holostream.store.preprocess import (
    VIEWS,
    BoxFilter,
    Crop,
    PreprocessParams,
    Reorient,
    ZResample,
    build_pipeline,
    cast_plane,
    parse_axes_spec,
    parse_crop,
)
from holostream.store.source import ArraySource, Geometry

AXIAL = ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0))  # LPS axes of z, y, x


def drain(src) -> np.ndarray:
    planes = [src.read_plane(k) for k in range(src.shape[0])]
    for p in planes:
        assert p.shape == src.shape[1:] and p.dtype == src.dtype
    return np.stack(planes)


def lps(geom: Geometry, idx: np.ndarray) -> np.ndarray:
    """LPS mm of integer voxel indices ``idx`` (N, 3), computed here independently."""
    ax = np.asarray(geom.axes if geom.axes is not None else AXIAL, float)
    pos = (np.asarray(geom.positions, float)[idx[:, 0]] if geom.positions is not None
           else idx[:, 0] * geom.spacing[0])
    return (np.asarray(geom.origin) + pos[:, None] * ax[0]
            + (idx[:, 1] * geom.spacing[1])[:, None] * ax[1]
            + (idx[:, 2] * geom.spacing[2])[:, None] * ax[2])


def run(vol, params: PreprocessParams, tmp_path, geometry=None):
    src = ArraySource(vol, geometry)
    out = build_pipeline(src, params, tmp_path)
    return out, drain(out)


class CountingSource(ArraySource):
    """Counts plane requests and how many returned planes are still alive (resident)."""

    def __init__(self, array, geometry=None):
        super().__init__(array, geometry)
        self.requests: list[int] = []
        self.live = 0
        self.peak = 0

    def _gone(self) -> None:
        self.live -= 1

    def read_plane(self, k):
        plane = super().read_plane(k)
        self.requests.append(k)
        self.live += 1
        self.peak = max(self.peak, self.live)
        weakref.finalize(plane, self._gone)
        return plane


def interp_z(vol: np.ndarray, pos: np.ndarray, targets: np.ndarray) -> np.ndarray:
    out = np.empty((len(targets),) + vol.shape[1:])
    for y in range(vol.shape[1]):
        for x in range(vol.shape[2]):
            out[:, y, x] = np.interp(targets, pos, vol[:, y, x].astype(float))
    return out


# ---------------------------------------------------------------- z resampling


def test_z_resample_uniform_matches_interp(tmp_path):
    vol = np.random.default_rng(1).random((6, 5, 7)).astype(np.float32)
    g = Geometry(spacing=(2.5, 0.5, 0.5), origin=(1.0, 2.0, 3.0), axes=AXIAL)
    out, got = run(vol, PreprocessParams(spacing=1.0, interpolation="linear"), tmp_path, g)
    targets = np.arange(13) * 1.0  # 0 .. 12.5 mm
    assert out.shape == (13, 5, 7) and out.dtype == np.float32
    np.testing.assert_allclose(got, interp_z(vol, np.arange(6) * 2.5, targets), atol=1e-5)
    assert out.geometry.spacing == (1.0, 0.5, 0.5) and out.geometry.positions is None
    assert out.geometry.origin == (1.0, 2.0, 3.0)
    stage = out.provenance.params["preprocess_stages"][-1]
    assert stage["stage"] == "z_resample" and stage["automatic"] is False


def test_skull_nonuniform_13_slices_to_113_planes(tmp_path):
    rng = np.random.default_rng(2)
    steps = rng.permutation([3.0, 10.0, 10.0, 10.0, 9.5, 10.0, 9.5, 10.0, 10.0, 10.0, 10.0, 10.0])
    pos = np.concatenate([[0.0], np.cumsum(steps)])
    assert pos[-1] == 112.0
    vol = rng.integers(0, 4000, (13, 6, 8)).astype(np.uint16)
    g = Geometry(spacing=(float(steps.min()), 0.9, 0.9), axes=AXIAL, positions=tuple(pos))
    expect = interp_z(vol, pos, np.arange(113.0))

    out, got = run(vol, PreprocessParams(spacing=1.0, dtype="float32", interpolation="linear"),
                   tmp_path, g)
    assert out.shape == (113, 6, 8) and out.geometry.positions is None
    np.testing.assert_allclose(got, expect, atol=2e-3)
    np.testing.assert_array_equal(got[0], vol[0])  # planes on input positions are exact
    stage = next(s for s in out.provenance.params["preprocess_stages"]
                 if s["stage"] == "z_resample")
    assert stage["automatic"] and stage["reason"] == "non-uniform"
    assert stage["input_positions"] == [float(p) for p in pos]
    assert any("non-uniform" in n for n in out.provenance.notes)

    # default dtype: stays uint16, rounded half to even and clipped
    out16, got16 = run(vol, PreprocessParams(spacing=1.0, interpolation="linear"), tmp_path, g)
    assert out16.dtype == np.uint16
    assert np.abs(got16.astype(float) - expect).max() <= 0.5 + 1e-3

    # default spacing for non-uniform input: the smallest step (3 mm)
    out3, got3 = run(vol, PreprocessParams(dtype="float32"), tmp_path, g)
    assert out3.shape[0] == 38 and out3.geometry.spacing[0] == 3.0
    np.testing.assert_allclose(got3, interp_z(vol, pos, np.arange(38) * 3.0), atol=2e-3)

    with pytest.raises(ParameterError, match="unevenly spaced"):
        build_pipeline(ArraySource(vol, g), PreprocessParams(allow_resample=False), tmp_path)


def test_isotropic_matches_map_coordinates(tmp_path):
    vol = np.random.default_rng(3).random((5, 9, 7))
    g = Geometry(spacing=(2.0, 0.7, 0.9), axes=AXIAL)
    for iso, t in ((True, 0.7), (0.5, 0.5)):
        out, got = run(vol, PreprocessParams(isotropic=iso, interpolation="linear"), tmp_path, g)
        n = [int(np.floor((m - 1) * s / t + 1e-9)) + 1
             for m, s in zip(vol.shape, g.spacing, strict=True)]
        assert out.shape == tuple(n) and out.geometry.spacing == (t, t, t)
        coords = np.meshgrid(*(np.arange(m) * t / s for m, s in zip(n, g.spacing, strict=True)),
                             indexing="ij")
        ref = ndimage.map_coordinates(vol, coords, order=1, mode="nearest")
        np.testing.assert_allclose(got, ref, atol=1e-10)
        assert out.dtype == np.float64


def test_inplane_resample_size_and_spacing(tmp_path):
    vol = np.random.default_rng(4).random((3, 20, 115)).astype(np.float32)
    g = Geometry(spacing=(1.0, 1.0, 1.5))
    out, got = run(vol, PreprocessParams(size=(20, 175), interpolation="linear"),  # the heart's
                   tmp_path, g)  # width
    assert out.shape == (3, 20, 175)
    assert out.geometry.spacing == pytest.approx((1.0, 1.0, 114 * 1.5 / 174))
    yy, xx = np.meshgrid(np.arange(20.0), np.linspace(0, 114, 175), indexing="ij")
    for k in range(3):
        ref = ndimage.map_coordinates(vol[k].astype(float), [yy, xx], order=1, mode="nearest")
        np.testing.assert_allclose(got[k], ref, atol=1e-5)

    out, got = run(vol, PreprocessParams(inplane_spacing=(0.4, 1.0), interpolation="linear"),
                   tmp_path, g)
    ny, nx = int(19 / 0.4 + 1e-9) + 1, int(114 * 1.5 + 1e-9) + 1
    assert out.shape == (3, ny, nx) and out.geometry.spacing == (1.0, 0.4, 1.0)
    yy, xx = np.meshgrid(np.arange(ny) * 0.4, np.arange(nx) / 1.5, indexing="ij")
    for k in range(3):
        ref = ndimage.map_coordinates(vol[k].astype(float), [yy, xx], order=1, mode="nearest")
        np.testing.assert_allclose(got[k], ref, atol=1e-5)


# ---------------------------------------------------------------- reorientation

#: expected (transpose, flipped output axes) from axial LPS input, worked out by hand
EXPECTED_VIEWS = {
    "anterior": ((1, 0, 2), (1,)),
    "posterior": ((1, 0, 2), (0, 1, 2)),
    "left": ((2, 0, 1), (0, 1)),
    "right": ((2, 0, 1), (1, 2)),
    "superior": ((0, 1, 2), (0, 2)),
    "inferior": ((0, 1, 2), ()),
}


def test_view_targets_are_right_handed():
    for z, y, x in VIEWS.values():
        np.testing.assert_array_equal(np.cross(y, z), x)


def _check_same_points(vol_in, g_in, got, g_out):
    """Every output voxel holds the input voxel at the same LPS point (unique values)."""
    out_idx = np.argwhere(np.ones(got.shape, bool))
    in_idx = np.stack(np.unravel_index(got.ravel().astype(np.int64), vol_in.shape), axis=1)
    np.testing.assert_allclose(lps(g_out, out_idx), lps(g_in, in_idx), atol=1e-9)


@pytest.mark.parametrize("view", list(VIEWS))
def test_named_views_from_axial(view, tmp_path):
    vol = np.arange(4 * 5 * 6, dtype=np.int32).reshape(4, 5, 6)
    g = Geometry(spacing=(2.0, 0.8, 0.6), origin=(-10.0, 20.0, 30.0), axes=AXIAL)
    out, got = run(vol, PreprocessParams(view=view, reorient_band=2), tmp_path, g)
    perm, flips = EXPECTED_VIEWS[view]
    ref = np.transpose(vol, perm)
    if flips:
        ref = np.flip(ref, flips)
    np.testing.assert_array_equal(got, ref)
    assert out.dtype == np.int32
    assert out.geometry.spacing == tuple(g.spacing[p] for p in perm)
    np.testing.assert_allclose(out.geometry.axes, VIEWS[view], atol=1e-12)
    _check_same_points(vol, g, got, out.geometry)


def test_oblique_source_keeps_its_own_axes(tmp_path):
    a = np.radians(7.0)
    axes = ((0.0, 0.0, 1.0), (-np.sin(a), np.cos(a), 0.0), (np.cos(a), np.sin(a), 0.0))
    vol = np.arange(3 * 4 * 5, dtype=np.float32).reshape(3, 4, 5)
    g = Geometry(spacing=(3.0, 1.0, 1.2), origin=(5.0, -4.0, 2.0), axes=axes)
    out, got = run(vol, PreprocessParams(view="right"), tmp_path, g)
    np.testing.assert_array_equal(got, np.flip(np.transpose(vol, (2, 0, 1)), (1, 2)))
    _check_same_points(vol, g, got, out.geometry)
    rec = out.provenance.params["preprocess_stages"][-1]
    assert rec["axes"] == "x,-z,-y" and rec["max_angle_deg"] == pytest.approx(7.0)


@pytest.mark.parametrize("spec", ["y,-z,x", "-x,y,z", "x,-y,-z", "-y,x,z"])
@pytest.mark.parametrize("band", [1, 3, None])
def test_out_of_core_equals_in_memory(spec, band, tmp_path):
    vol = np.random.default_rng(5).integers(0, 60000, (7, 9, 11)).astype(np.uint16)
    src = CountingSource(vol, Geometry(spacing=(1.0, 1.0, 1.0)))
    plan = parse_axes_spec(spec)
    stage = Reorient(src, plan, scratch_dir=tmp_path / "scratch", band=band)
    assert plan.spec == spec
    ref = plan.apply(vol)
    order = np.random.default_rng(0).permutation(stage.shape[0])  # random access works too
    for k in order:
        np.testing.assert_array_equal(stage.read_plane(int(k)), ref[k])
    np.testing.assert_array_equal(drain(stage), ref)
    if not plan.streams:
        # each input plane read once (the copy into the scratch array), never more
        assert sorted(src.requests) == list(range(7))
        assert stage.resident_planes <= stage.band
        assert src.peak <= 1
    stage.close()
    scratch = tmp_path / "scratch"
    assert not scratch.exists() or not any(scratch.iterdir())  # temporary array removed


def test_reorient_needs_orientation_for_views(tmp_path):
    vol = np.arange(24.0).reshape(2, 3, 4)
    with pytest.raises(ParameterError, match="no patient orientation"):
        build_pipeline(ArraySource(vol), PreprocessParams(view="anterior"), tmp_path)
    out, got = run(vol, PreprocessParams(axes="z,-x,y"), tmp_path)  # explicit spec works
    np.testing.assert_array_equal(got, np.flip(np.transpose(vol, (0, 2, 1)), 1))
    assert out.geometry.axes is None
    for bad in ("y,z", "y,y,x", "a,b,c"):
        with pytest.raises(ParameterError):
            PreprocessParams(axes=bad)


# ---------------------------------------------------------------- crop


def test_crop_box_and_auto(tmp_path):
    vol = np.random.default_rng(6).random((6, 7, 8)).astype(np.float32)
    g = Geometry(spacing=(2.0, 0.5, 0.25), origin=(1.0, 1.0, 1.0), axes=AXIAL)
    out, got = run(vol, PreprocessParams(crop="1:4,,2:-1"), tmp_path, g)
    np.testing.assert_array_equal(got, vol[1:4, :, 2:-1])
    np.testing.assert_allclose(out.geometry.origin, lps(g, np.array([[1, 0, 2]]))[0])
    assert parse_crop("::,2:9:") == ((None, None), (2, 9), (None, None))
    assert parse_crop([None, (1, None), "-3:"]) == ((None, None), (1, None), (-3, None))
    for bad in ("1:2:3", "a:b", "1", "1:2,,,"):
        with pytest.raises(ParameterError):
            parse_crop(bad)

    blob = np.zeros((10, 12, 14), np.uint8)
    blob[3:6, 4:9, 2:5] = 200
    blob[4, 10, 12] = 50  # below the threshold
    out, got = run(blob, PreprocessParams(auto_crop=100), tmp_path, g)
    np.testing.assert_array_equal(got, blob[3:6, 4:9, 2:5])
    out, got = run(blob, PreprocessParams(auto_crop=100, crop_margin=3), tmp_path, g)
    np.testing.assert_array_equal(got, blob[0:9, 1:12, 0:8])
    np.testing.assert_allclose(out.geometry.origin, lps(g, np.array([[0, 1, 0]]))[0])
    assert out.provenance.params["preprocess_stages"][-1]["box"] == [[0, 9], [1, 12], [0, 8]]
    with pytest.raises(InputError, match="no voxel is above"):
        build_pipeline(ArraySource(blob), PreprocessParams(auto_crop=250), tmp_path)
    with pytest.raises(ParameterError, match="empty"):
        build_pipeline(ArraySource(blob), PreprocessParams(crop="5:5"), tmp_path)


def test_crop_keeps_nonuniform_positions():
    vol = np.arange(5 * 2 * 2, dtype=np.float32).reshape(5, 2, 2)
    g = Geometry(spacing=(1.0, 1.0, 1.0), positions=(0.0, 1.0, 3.0, 6.0, 10.0), axes=AXIAL)
    c = Crop(ArraySource(vol, g), ((2, 5), (0, 2), (0, 2)))
    assert c.geometry.positions == (0.0, 3.0, 7.0) and c.geometry.origin == (0.0, 0.0, 3.0)


# ---------------------------------------------------------------- filters and values


@pytest.mark.parametrize("size", [3, 5])
def test_box_filter_equals_uniform_filter(size, tmp_path):
    vol = np.random.default_rng(7).random((4, 9, 10))  # fewer planes than the box
    out, got = run(vol, PreprocessParams(box=size), tmp_path)
    np.testing.assert_allclose(got, ndimage.uniform_filter(vol, size, mode="nearest"),
                               rtol=1e-12, atol=1e-12)
    vol32 = vol.astype(np.float32) * 1000
    out, got = run(vol32, PreprocessParams(box=size), tmp_path)
    ref = ndimage.uniform_filter(vol32.astype(float), size, mode="nearest")
    np.testing.assert_allclose(got, ref, rtol=1e-5)
    assert out.dtype == np.float32


def test_gaussian_lowpass_per_plane(tmp_path):
    vol = np.random.default_rng(8).random((3, 16, 20)).astype(np.float32)
    g = Geometry(spacing=(1.0, 0.5, 0.8))
    out, got = run(vol, PreprocessParams(lowpass_sigma=1.5), tmp_path, g)
    for k in range(3):
        np.testing.assert_allclose(
            got[k], ndimage.gaussian_filter(vol[k], 1.5, mode="nearest"), rtol=1e-5, atol=1e-6)
    out, got = run(vol, PreprocessParams(lowpass_sigma=2.0, lowpass_units="mm"), tmp_path, g)
    for k in range(3):
        ref = ndimage.gaussian_filter(vol[k].astype(float), (4.0, 2.5), mode="nearest")
        np.testing.assert_allclose(got[k], ref, rtol=1e-5, atol=1e-6)


def test_window_and_cast(tmp_path):
    vol = np.random.default_rng(9).integers(0, 4000, (3, 5, 6)).astype(np.uint16)
    out, got = run(vol, PreprocessParams(window=(1000, 3000)), tmp_path)
    np.testing.assert_array_equal(got, np.clip(vol, 1000, 3000))
    assert out.dtype == np.uint16
    fvol = np.random.default_rng(9).normal(size=(2, 4, 4)).astype(np.float32)
    out, got = run(fvol, PreprocessParams(window=(-0.5, 0.5)), tmp_path)
    np.testing.assert_array_equal(got, np.clip(fvol, -0.5, 0.5))

    plane = np.array([[0.5, 1.5, 2.5, -3.0, 70000.0, 65534.5]])
    np.testing.assert_array_equal(cast_plane(plane, np.uint16), [[0, 2, 2, 0, 65535, 65534]])
    np.testing.assert_array_equal(cast_plane(np.array([[-5, 300]], np.int16), np.uint8),
                                  [[0, 255]])
    out, got = run(vol, PreprocessParams(dtype="float32"), tmp_path)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(got, vol.astype(np.float32))


def test_nan_rejection_and_replacement(tmp_path):
    vol = np.random.default_rng(10).random((20, 4, 4)).astype(np.float32)
    vol[17, 2, 1] = np.nan
    vol[5, 0, 0] = np.inf
    vol[5, 0, 1] = -np.inf
    vol[:5] = 1.0
    src = build_pipeline(ArraySource(vol[6:]), PreprocessParams(), tmp_path)
    with pytest.raises(InputError, match=r"^plane 11 holds NaN/Inf values; use --nan-to VALUE$"):
        drain(src)
    out, got = run(vol, PreprocessParams(nan_to=-1.0), tmp_path)
    ref = np.where(np.isfinite(vol), vol, -1.0)
    np.testing.assert_array_equal(got, ref)
    assert out.provenance.params["preprocess"]["nan_to"] == -1.0


def test_nan_to_must_fit_working_and_output_dtype(tmp_path):
    vol = np.ones((3, 4, 4), np.float32)
    vol[1, 2, 2] = np.nan
    src = ArraySource(vol)
    with pytest.raises(ParameterError, match=r"nan_to \(--nan-to\) 1e\+40 is outside the "
                                             r"range of float32"):
        build_pipeline(src, PreprocessParams(nan_to=1e40), tmp_path)
    with pytest.raises(ParameterError, match=r"outside the range of uint8 \(0 \.\. 255\)"):
        build_pipeline(src, PreprocessParams(nan_to=300, dtype="uint8"), tmp_path)
    with pytest.raises(ParameterError, match="finite"):
        PreprocessParams(nan_to=float("inf"))
    # a window that brings the value into the output's range makes it fine
    _, got = run(vol, PreprocessParams(nan_to=300, window=(0, 255), dtype="uint8"), tmp_path)
    assert got[1, 2, 2] == 255 and np.isfinite(got).all()
    # float16 input: the replacement is done in float16
    with pytest.raises(ParameterError, match="outside the range of float16"):
        build_pipeline(ArraySource(vol.astype(np.float16)), PreprocessParams(nan_to=1e5,
                                                                            dtype="float32"),
                       tmp_path)


def test_resample_errors_name_the_input(tmp_path):
    from holostream.store.readers import ReaderOptions, open_scan

    raw = tmp_path / "scan.raw"
    np.zeros((10, 4, 4), np.uint8).tofile(raw)
    src = open_scan(raw, ReaderOptions(shape=(10, 4, 4), dtype="uint8"))
    with pytest.raises(ParameterError) as info:
        build_pipeline(src, PreprocessParams(spacing=1e-5), tmp_path)
    text = str(info.value)
    assert text.startswith(f"{raw}: resampling 9 mm in steps of 1e-05 mm would make")
    assert "\n" not in text
    with pytest.raises(ParameterError, match=rf"^{raw}: resampling 3 mm in steps"):
        build_pipeline(src, PreprocessParams(inplane_spacing=1e-6), tmp_path)
    with pytest.raises(ParameterError, match=r"^in-memory array \(10, 4, 4\): resampling"):
        build_pipeline(ArraySource(np.zeros((10, 4, 4), np.uint8)),
                       PreprocessParams(isotropic=1e-5), tmp_path)


# ---------------------------------------------------------------- pipeline, memory, params


def test_pipeline_streams_with_bounded_window(tmp_path):
    rng = np.random.default_rng(11)
    pos = np.concatenate([[0.0], np.cumsum(rng.uniform(1.0, 3.0, 29))])
    vol = rng.integers(0, 1000, (30, 12, 10)).astype(np.uint16)
    g = Geometry(spacing=(1.0, 0.8, 0.8), axes=AXIAL, positions=tuple(pos))
    src = CountingSource(vol, g)
    params = PreprocessParams(spacing=0.7, inplane_spacing=(0.5, 0.6), lowpass_sigma=1.0,
                              box=5, window=(100, 900), interpolation="linear")
    out = build_pipeline(src, params, tmp_path)
    assert out.dtype == np.uint16
    peak_box = 0
    box = out.source.source  # Cast -> Window -> BoxFilter
    assert isinstance(box, BoxFilter)
    for k in range(out.shape[0]):
        out.read_plane(k)
        peak_box = max(peak_box, box.resident_planes)
    assert src.requests == sorted(set(src.requests)) == list(range(30))  # each plane once
    assert src.peak <= 3  # the z-resampling window of 2, plus the plane being read
    assert peak_box <= 5
    stages = [s["stage"] for s in out.provenance.params["preprocess_stages"]]
    assert stages == ["z_resample", "inplane_resample", "lowpass", "box", "window", "cast"]
    assert out.provenance.params["preprocess"] == params.to_dict()
    assert src.provenance.params == {} and src.provenance.notes == []  # input untouched


def test_out_of_core_memory_in_pipeline(tmp_path):
    vol = np.random.default_rng(12).random((16, 10, 6)).astype(np.float32)
    g = Geometry(spacing=(1.0, 1.0, 1.0), axes=AXIAL)
    src = CountingSource(vol, g)
    out = build_pipeline(src, PreprocessParams(view="anterior", reorient_band=3), tmp_path)
    stage = out  # float32 input: NaN check -> reorient, nothing after
    assert isinstance(stage, Reorient) and not stage.plan.streams
    peak = 0
    for k in range(out.shape[0]):
        out.read_plane(k)
        peak = max(peak, stage.resident_planes)
    assert peak == 3 and src.peak <= 1 and sorted(src.requests) == list(range(16))
    assert stage.stack <= WINDOW_PLANES  # input planes buffered while copying to scratch
    assert list(tmp_path.iterdir())  # the scratch array exists while open
    out.close()
    assert not list(tmp_path.iterdir())


def test_params_validation_and_from_dict():
    p = PreprocessParams.from_dict({"nan-to": 0, "spacing": [1, 0.5, 0.5], "view": "Anterior",
                                    "window": [0, 3000], "dtype": "uint16", "box": 3,
                                    "crop": "1:,:,:-2"})
    assert p.spacing == (1.0, 0.5, 0.5) and p.view == "anterior" and p.window == (0.0, 3000.0)
    assert p.crop == "1:,:,:-2"
    assert PreprocessParams.from_dict(p.to_dict()) == p
    bad = [
        {"spacing": -1}, {"isotropic": True, "spacing": 1.0}, {"size": [10, 0]},
        {"size": [10, 10], "inplane_spacing": 1.0}, {"view": "sideways"},
        {"view": "left", "axes": "z,y,x"}, {"crop": "1:2,3"}, {"crop": "1:2", "auto_crop": 5},
        {"crop_margin": 2}, {"box": 4}, {"window": [5, 5]}, {"dtype": "complex64"},
        {"dtype": "nonsense"}, {"lowpass_sigma": 0}, {"lowpass_units": "cm"},
        {"nan_to": float("nan")}, {"reorient_band": 0}, {"allow_resample": "yes"},
        {"spacing": "abc"}, {"frobnicate": 1},
    ]
    for d in bad:
        with pytest.raises(ParameterError) as err:
            PreprocessParams.from_dict(d)
        assert "\n" not in str(err.value)


def test_noop_pipeline_records_params(tmp_path):
    vol = np.arange(8, dtype=np.uint8).reshape(2, 2, 2)
    out, got = run(vol, PreprocessParams(), tmp_path)
    np.testing.assert_array_equal(got, vol)
    assert out.provenance.params["preprocess"]["dtype"] is None


def test_zresample_refuses_bad_positions():
    vol = np.zeros((3, 2, 2), np.float32)
    g = Geometry(spacing=(1.0, 1.0, 1.0), positions=(0.0, 2.0, 1.0))
    with pytest.raises(InputError, match="do not increase"):
        ZResample(ArraySource(vol, g), 1.0)


def test_even_positions_disagreeing_with_spacing(tmp_path):
    vol = np.random.default_rng(13).random((5, 3, 3))
    g = Geometry(spacing=(1.0, 1.0, 1.0), positions=(0.0, 2.5, 5.0, 7.5, 10.0), axes=AXIAL)
    out, got = run(vol, PreprocessParams(), tmp_path, g)
    np.testing.assert_array_equal(got, vol)  # planes kept, spacing corrected
    assert out.geometry.spacing[0] == 2.5 and out.geometry.positions is None
    assert out.provenance.params["preprocess_stages"][-1]["reason"] == \
        "positions disagree with spacing"


def test_view_already_matching_is_noted(tmp_path):
    vol = np.arange(8, dtype=np.uint8).reshape(2, 2, 2)
    g = Geometry(spacing=(1.0, 1.0, 1.0), axes=VIEWS["inferior"])
    out, got = run(vol, PreprocessParams(view="inferior"), tmp_path, g)
    np.testing.assert_array_equal(got, vol)
    assert "already in the inferior view" in out.provenance.notes[-1]


def test_z_resample_exact_on_coincident_planes(tmp_path):
    vol = np.random.default_rng(14).random((5, 3, 4)).astype(np.float32)
    out, got = run(vol, PreprocessParams(spacing=0.1, interpolation="linear"), tmp_path,
                   Geometry(spacing=(0.3, 1.0, 1.0)))
    assert out.shape[0] == 13
    for k in range(5):
        np.testing.assert_array_equal(got[3 * k], vol[k])
