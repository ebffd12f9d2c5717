"""Resampling interpolations (nearest, linear, cubic) against scipy, streamed plane by
plane, and what a resampled grid leaves out of the acquired extent."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage
from scipy.interpolate import CubicHermiteSpline

from holostream.errors import ParameterError
from holostream.store.preprocess import PreprocessParams, ZResample, build_pipeline
from holostream.store.preprocess.resample import (
    CUBIC_MARGIN,
    InplaneResample,
    default_interpolation,
)
from holostream.store.source import ArraySource, Geometry


def drain(src) -> np.ndarray:
    planes = [src.read_plane(k) for k in range(src.shape[0])]
    for p in planes:
        assert p.shape == src.shape[1:] and p.dtype == src.dtype
    return np.stack(planes)


class CountingSource(ArraySource):
    """Counts how many planes are read and keeps the largest number alive at once."""

    def __init__(self, array, geometry=None):
        super().__init__(array, geometry)
        self.reads = 0

    def read_plane(self, k):
        self.reads += 1
        return super().read_plane(k)


def smooth_volume(shape, seed=0) -> np.ndarray:
    """Random but band-limited values, like a scan (not white noise)."""
    rng = np.random.default_rng(seed)
    return ndimage.gaussian_filter(rng.random(shape) * 1000.0, 1.0).astype(np.float32)


def test_cubic_z_streams_and_matches_scipy_map_coordinates() -> None:
    vol = smooth_volume((60, 7, 9))
    src = CountingSource(vol, Geometry(spacing=(1.5, 3.2, 3.2)))
    out = ZResample(src, 0.4, interpolation="cubic")
    got = drain(out)
    u = np.arange(out.shape[0]) * 0.4 / 1.5
    coords = np.meshgrid(u, np.arange(7), np.arange(9), indexing="ij")
    ref = ndimage.map_coordinates(vol.astype(np.float64), coords, order=3, mode="mirror")
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-6 * np.abs(vol).max())
    # it differs from linear (the comparison would hold for any interpolation otherwise)
    lin = ndimage.map_coordinates(vol.astype(np.float64), coords, order=1)
    assert np.abs(got - lin).max() > 1e-3 * np.abs(vol).max()
    # streamed: each input plane read about once, the window is 2 * margin + 2 planes
    assert out.window == 2 * CUBIC_MARGIN + 2
    assert src.reads <= vol.shape[0] + 2 * CUBIC_MARGIN


def test_cubic_inplane_matches_scipy_exactly_enough() -> None:
    vol = smooth_volume((3, 20, 16), seed=1)
    src = ArraySource(vol, Geometry(spacing=(2.0, 3.2, 2.5)))
    out = InplaneResample(src, spacing=(0.8, 0.7), interpolation="cubic")
    got = drain(out)
    coords = np.meshgrid(np.arange(3), out.ys, out.xs, indexing="ij")
    ref = ndimage.map_coordinates(vol.astype(np.float64), coords, order=3, mode="mirror")
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-4)


def test_cubic_through_the_pipeline_isotropic(tmp_path) -> None:
    vol = smooth_volume((30, 12, 12), seed=2)
    g = Geometry(spacing=(1.5, 3.2, 3.2))
    out = build_pipeline(ArraySource(vol, g),
                         PreprocessParams(isotropic=0.8, interpolation="cubic"), tmp_path)
    got = drain(out)
    n = [int(np.floor((m - 1) * s / 0.8 + 1e-9)) + 1 for m, s in zip(vol.shape, g.spacing,
                                                                        strict=True)]
    assert out.shape == tuple(n)
    coords = np.meshgrid(*(np.arange(m) * 0.8 / s for m, s in zip(n, g.spacing, strict=True)),
                         indexing="ij")
    ref = ndimage.map_coordinates(vol.astype(np.float64), coords, order=3, mode="mirror")
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-3)  # float32 values up to ~1000
    stages = {s["stage"]: s for s in out.provenance.params["preprocess_stages"]}
    assert stages["z_resample"]["interpolation"] == "cubic"
    assert stages["inplane_resample"]["interpolation"] == "cubic"


def test_cubic_nonuniform_is_catmull_rom_hermite() -> None:
    """Unevenly spaced planes have no uniform grid for a B-spline: the cubic Hermite
    spline with Catmull-Rom slopes, checked against scipy's CubicHermiteSpline."""
    pos = np.array([0.0, 3.0, 13.0, 22.5, 32.5, 35.0])
    vol = smooth_volume((6, 4, 5), seed=3).astype(np.float64)
    g = Geometry(spacing=(3.0, 1.0, 1.0), positions=tuple(pos))
    out = ZResample(ArraySource(vol, g), 0.5, interpolation="cubic")
    got = drain(out)
    targets = np.arange(out.shape[0]) * 0.5
    slopes = np.empty_like(vol)
    slopes[1:-1] = (vol[2:] - vol[:-2]) / (pos[2:] - pos[:-2])[:, None, None]
    slopes[0] = (vol[1] - vol[0]) / (pos[1] - pos[0])
    slopes[-1] = (vol[-1] - vol[-2]) / (pos[-1] - pos[-2])
    ref = CubicHermiteSpline(pos, vol, slopes, axis=0)(targets)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9)


def test_nearest_keeps_the_labels_and_the_dtype() -> None:
    labels = np.zeros((9, 10, 10), np.uint16)
    labels[:, :5] = 17
    labels[:, 5:] = 21
    labels[4:, :, 7:] = 3
    g = Geometry(spacing=(2.0, 1.6, 1.6), positions=tuple([0, 2, 4, 6, 8, 10, 13, 16, 19.0]))
    out = ZResample(ArraySource(labels, g), 0.7, interpolation="nearest")
    got = drain(out)
    assert got.dtype == np.uint16 and set(np.unique(got)) == {3, 17, 21}
    targets = np.arange(out.shape[0]) * 0.7
    nearest = np.abs(np.asarray(g.positions)[None, :] - targets[:, None]).argmin(axis=1)
    np.testing.assert_array_equal(got, labels[nearest])
    inplane = InplaneResample(ArraySource(labels, g), spacing=(0.5, 0.5),
                              interpolation="nearest")
    got = drain(inplane)
    coords = np.meshgrid(np.arange(9), inplane.ys, inplane.xs, indexing="ij")
    ref = ndimage.map_coordinates(labels, coords, order=0, mode="nearest")
    np.testing.assert_array_equal(got, ref)


def test_default_interpolation_is_the_one_choice_point(tmp_path) -> None:
    """Cubic when upsampling, linear otherwise, nearest for labels (issue 14)."""
    assert default_interpolation(upsampling=True, labels=False) == "cubic"
    assert default_interpolation(upsampling=False, labels=False) == "linear"
    assert default_interpolation(upsampling=True, labels=True) == "nearest"
    assert default_interpolation(upsampling=False, labels=True) == "nearest"
    with pytest.raises(ParameterError, match="interpolation must be one of"):
        PreprocessParams(interpolation="spline")


def test_default_upsampling_is_scipys_cubic_spline(tmp_path) -> None:
    """The default path (no interpolation named) of an isotropic upsampling, as
    ``ingest --isotropic`` builds it: both stages cubic, equal to scipy's cubic
    B-spline, read plane by plane."""
    vol = smooth_volume((40, 14, 12), seed=4)
    g = Geometry(spacing=(1.5, 3.2, 3.2))
    src = CountingSource(vol, g)
    out = build_pipeline(src, PreprocessParams(isotropic=0.8), tmp_path)
    stages = {s["stage"]: s for s in out.provenance.params["preprocess_stages"]}
    assert stages["z_resample"]["interpolation"] == "cubic"
    assert stages["inplane_resample"]["interpolation"] == "cubic"
    got = drain(out)
    coords = np.meshgrid(*(np.arange(m) * 0.8 / s for m, s in zip(out.shape, g.spacing,
                                                                    strict=True)),
                         indexing="ij")
    ref = ndimage.map_coordinates(vol.astype(np.float64), coords, order=3, mode="mirror")
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-3)
    assert src.reads <= vol.shape[0] + 2 * CUBIC_MARGIN  # streamed, not read whole


def test_default_downsampling_is_linear(tmp_path) -> None:
    vol = smooth_volume((12, 9, 9), seed=5)
    out = build_pipeline(ArraySource(vol, Geometry(spacing=(1.0, 1.0, 1.0))),
                         PreprocessParams(spacing=(2.5, 1.5, 1.5)), tmp_path)
    stages = {s["stage"]: s for s in out.provenance.params["preprocess_stages"]}
    assert stages["z_resample"]["interpolation"] == "linear"
    assert stages["inplane_resample"]["interpolation"] == "linear"
    got = drain(out)
    coords = np.meshgrid(np.arange(out.shape[0]) * 2.5, np.arange(out.shape[1]) * 1.5,
                         np.arange(out.shape[2]) * 1.5, indexing="ij")
    ref = ndimage.map_coordinates(vol.astype(np.float64), coords, order=1)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-3)


def test_cubic_overshoot_is_clipped_to_the_integer_dtype(tmp_path) -> None:
    """A step from 0 to 65535 rings under a cubic spline (below 0 and above 65535): a
    uint16 output is clipped to 0 .. 65535, never wrapped around; float32 keeps it."""
    vol = np.zeros((8, 6, 16), np.uint16)
    vol[:, :, 8:] = 65535
    vol[4:] = 65535 - vol[4:]  # a step along z too, the other way round
    g = Geometry(spacing=(2.0, 2.0, 2.0))
    floats = drain(build_pipeline(ArraySource(vol, g),
                                  PreprocessParams(isotropic=0.5, dtype="float32"), tmp_path))
    assert floats.min() < -1000 and floats.max() > 65535 + 1000  # it does ring
    out = build_pipeline(ArraySource(vol, g), PreprocessParams(isotropic=0.5), tmp_path)
    got = drain(out)
    assert got.dtype == np.uint16
    np.testing.assert_array_equal(got, np.clip(np.round(floats), 0, 65535).astype(np.uint16))
    assert got.min() == 0 and got.max() == 65535
    # no wrap-around: every undershoot is 0 (not ~65000), every overshoot 65535 (not ~0)
    assert (got[floats < 0] == 0).all() and (got[floats > 65535] == 65535).all()


# ------------------------------------------------------------------ the acquired extent


def test_nonuniform_grid_says_what_it_leaves_out(tmp_path) -> None:
    """Positions 0, 2, 5 mm at the smallest step (2 mm) give planes 0, 2, 4: the slice at
    5 mm is not on the grid, and the store says so, with the spacing that keeps it."""
    vol = np.stack([np.full((4, 4), v, np.float32) for v in (10.0, 20.0, 50.0)])
    g = Geometry(spacing=(2.0, 1.0, 1.0), positions=(0.0, 2.0, 5.0))
    out = build_pipeline(ArraySource(vol, g), PreprocessParams(), tmp_path)
    assert out.shape[0] == 3
    note = next(n for n in out.provenance.notes if "left out" in n)
    assert "ends at 4 mm" in note and "the last 1 mm of the acquired 5 mm" in note
    assert "input sample(s) at 5 mm" in note and "1.66667 mm keeps all" in note
    stage = next(s for s in out.provenance.params["preprocess_stages"]
                 if s["stage"] == "z_resample")
    assert stage["left_out_mm"] == pytest.approx(1.0)
    # the suggested spacing covers the whole extent, the last slice included
    full = build_pipeline(ArraySource(vol, g), PreprocessParams(spacing=5 / 3), tmp_path)
    got = drain(full)
    assert full.shape[0] == 4 and not any("left out" in n for n in full.provenance.notes)
    np.testing.assert_allclose(got[-1], vol[-1])
    # 0, 6, 21 mm: 3 mm lost at the 6 mm step
    g = Geometry(spacing=(6.0, 1.0, 1.0), positions=(0.0, 6.0, 21.0))
    out = build_pipeline(ArraySource(vol, g), PreprocessParams(), tmp_path)
    assert any("the last 3 mm of the acquired 21 mm" in n for n in out.provenance.notes)


def test_inplane_grid_says_what_it_leaves_out() -> None:
    vol = np.zeros((2, 10, 7), np.float32)  # extents 9 x 0.7 = 6.3 mm, 6 x 0.7 = 4.2 mm
    out = InplaneResample(ArraySource(vol, Geometry(spacing=(1.0, 0.7, 0.7))),
                          spacing=(2.0, 2.1))
    assert out.shape == (2, 4, 3)
    notes = [n for n in out.provenance.notes if "left out" in n]
    assert len(notes) == 1 and notes[0].startswith("y grid of 4 samples 2 mm apart ends at 6")
    assert "the last 0.3 mm of the acquired 6.3 mm" in notes[0]


# ------------------------------------------------------------------ memory, measured


def test_cubic_ingest_stays_within_its_planned_memory(tmp_path) -> None:
    """A cubic z upsampling of 1024 x 1024 planes (a 26-plane window and four float64
    coefficient planes: ~90 MiB) in a child process: its peak RSS, as the operating
    system reports it, stays under the planner's modelled peak, and a --memory-limit
    below that is refused at once with the minimum."""
    import re

    from memtools import run_with_peak

    from holostream.store.limits import parse_byte_size

    rng = np.random.default_rng(0)
    raw = tmp_path / "v.raw"
    plane = (ndimage.gaussian_filter(rng.random((1024, 1024)), 4) * 4000).astype(np.uint16)
    with raw.open("wb") as f:
        for k in range(36):
            np.roll(plane, k, axis=1).tofile(f)
    args = ["-v", "ingest", str(raw), "--shape", "36,1024,1024", "--dtype", "uint16",
            "--input-spacing", "1,0.5,0.5", "--spacing", "0.5", "--interpolation", "cubic",
            "-o", str(tmp_path / "c.zarr")]
    rc, _, _, err = run_with_peak(tmp_path / "r0", module="holostream.cli",
                                  args=[*args[:-1], str(tmp_path / "plan.zarr")])
    assert rc == 0, err
    m = re.search(r"ingest planned: peak ([\d.]+ \w+)", err)
    assert m, err
    planned = parse_byte_size(m.group(1).replace(" ", ""))
    assert planned > 80 * 2 ** 20  # the window is a real part of it
    # capped a little above the plan (the base is measured again in each process): it
    # runs, and its peak stays under the peak it planned
    limit = int(planned * 1.1)
    rc, peak, _, err = run_with_peak(tmp_path / "r1", module="holostream.cli",
                                     args=[*args, "--memory-limit", str(limit)])
    assert rc == 0, err
    m = re.search(r"ingest planned: peak ([\d.]+ \w+) within", err)
    assert m, err
    planned = parse_byte_size(m.group(1).replace(" ", ""))
    assert peak < planned <= limit, f"peak {peak / 2**20:.0f} MiB, planned {planned / 2**20:.0f}"
    low = ["ingest", *args[2:-1], str(tmp_path / "low.zarr"), "--memory-limit",
           str(int(planned * 0.6))]
    rc, _, _, err = run_with_peak(tmp_path / "r2", module="holostream.cli", args=low)
    assert rc == 2 and "is too small for this ingest; the minimum is" in err, err
