"""Framing: the object against the frame (the one-line report and its numbers), --scale
(the scene at a scale equals the volume with its spacing times S), --fit (the largest
scale that shows the whole object), --supersample (box-filtered rays a column), and the
defaults bit for bit."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np
import pytest
from clitools import run_cli

from holostream.errors import ParameterError
from holostream.params import ClassifyParams, PrinterGeometry, RenderParams
from holostream.raycast.camera import Camera, make_camera
from holostream.raycast.derive import classify
from holostream.raycast.framing import (
    box_filter,
    fit_scale,
    frame_render,
    object_extent,
    view_ranges,
)
from holostream.raycast.kernel import render_in_memory
from holostream.raycast.render import render
from holostream.raycast.render_plan import plan_render
from holostream.raycast.transfer import TransferFunction
from holostream.store.frames import open_frames
from holostream.store.ingest import write_volume
from holostream.store.source import ArraySource, Geometry
from holostream.store.volume import open_volume

TF = TransferFunction.parse("0:0,1000:0,2000:1,4095:1")
PLATE = PrinterGeometry()  # 100 views, H2 254 mm, D 500 mm


def _box(shape: tuple[int, int, int], box: tuple[slice, slice, slice]) -> np.ndarray:
    data = np.zeros(shape, np.uint16)
    data[box] = 3000
    return data


def _store(path: Path, data: np.ndarray, spacing: tuple[float, float, float],
           gradient_scale: str = "off") -> Path:
    write_volume(ArraySource(data, Geometry(spacing=spacing)), path, progress=False)
    classify(path, ClassifyParams(tf=TF, gradient_scale=gradient_scale), progress=False)
    return path


@pytest.fixture
def big(tmp_path: Path) -> Path:
    """A 460 mm box (columns 2..47 of 10 mm voxels; rows 2..21, planes 2..17): larger
    than the default 254 mm plate."""
    return _store(tmp_path / "big.zarr", _box((20, 24, 50), np.s_[2:18, 2:22, 2:48]),
                  (10.0, 10.0, 10.0))


def _half_extent(lo: float, hi: float, z_lo: float, z_hi: float, x_c: float,
                 z_c: float) -> float:
    """Analytically: the largest distance from the frame's centre at which a view's ray
    meets the box's interpolated opacity, x in (lo, hi), z in (z_lo, z_hi), over the
    printer's views (a point shifts by (z − z_c)·s_i)."""
    s = np.abs(PLATE.shears()).max()
    return max(x_c - lo, hi - x_c) + s * max(z_c - z_lo, z_hi - z_c)


def _border(frames) -> np.ndarray:
    """Per view, the largest coverage on the border columns and rows."""
    a = np.asarray(frames.coverage[:])
    return np.maximum.reduce([a[:, :, 0].max(1), a[:, :, -1].max(1), a[:, 0].max(1),
                              a[:, -1].max(1)])


def test_an_object_larger_than_the_plate_is_reported_with_its_numbers(
        big: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, err = run_cli(capsys, "render", big, "-o", tmp_path / "f.zarr", "-q",
                           level=logging.WARNING)
    assert rc == 0, err
    lines = [line for line in err.splitlines() if "does not fit" in line]
    assert len(lines) == 1, err
    # 46 x 20 x 16 voxels of 10 mm; W = round(254 / 10) = 25 columns of the 24 rows
    head = ("warning: the object (460 × 200 mm, depth 160 mm) does not fit the 250 × 240 mm "
            "frame in every view: cut at the left and right; --fit would use --scale ")
    assert lines[0].startswith(head), lines[0]
    proposed = float(lines[0][len(head):])
    # support x in (10, 480) mm, z in (10, 180) mm, centre (245, 95): S·(2R + sy) = h2
    r = _half_extent(10.0, 480.0, 10.0, 180.0, 245.0, 95.0)
    assert proposed == pytest.approx(PLATE.h2_width / (2 * r + 10.0), rel=0.01)
    frames = open_frames(tmp_path / "f.zarr")
    assert frames.attrs["framing"]["cut_left"] == list(range(100))
    assert frames.attrs["scale"] == 1.0 and frames.attrs["pixel_pitch"] == 10.0
    assert (_border(frames) > 0).all()


def test_no_report_when_the_object_fits(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    path = _store(tmp_path / "small.zarr", _box((20, 24, 50), np.s_[4:16, 4:20, 15:35]),
                  (5.0, 5.0, 5.0))
    rc, out, err = run_cli(capsys, "render", path, "-o", tmp_path / "f.zarr", "-q",
                           level=logging.WARNING)
    assert rc == 0 and "does not fit" not in err, err
    frames = open_frames(tmp_path / "f.zarr")
    assert frames.attrs["framing"]["cut_left"] == frames.attrs["framing"]["cut_right"] == []
    assert not (_border(frames) > 0).any()


def test_the_views_reported_are_those_the_frame_cuts(tmp_path: Path) -> None:
    """A 200 mm wide box in front of the shear plane: only the outer views push it over
    the 254 mm plate, by the parallax (z − z_c)·s_i (to the right in view 0, where
    s_i < 0 and z < z_c, to the left in view 99)."""
    path = _store(tmp_path / "v.zarr", _box((34, 12, 60), np.s_[1:15, 2:10, 10:50]),
                  (5.0, 5.0, 5.0))
    params, framing = frame_render(open_volume(path), RenderParams())
    assert framing.cut_left and framing.cut_right
    assert framing.cut_right[0] == 0 and framing.cut_left[-1] == 99
    assert set(framing.cut_left).isdisjoint(framing.cut_right)
    assert len(framing.cut_left) + len(framing.cut_right) < 100
    frames = render(path, tmp_path / "f.zarr", params, progress=False)
    a = np.asarray(frames.coverage[:])
    seen_left = set(np.flatnonzero(a[:, :, 0].max(1) > 0))
    seen_right = set(np.flatnonzero(a[:, :, -1].max(1) > 0))
    # the bounds are conservative by at most a voxel: every cut view is reported, and
    # at most one more on each side
    assert seen_left <= set(framing.cut_left) and seen_right <= set(framing.cut_right)
    assert len(framing.cut_left) - len(seen_left) <= 1
    assert len(framing.cut_right) - len(seen_right) <= 1
    views = view_ranges(framing.cut_left + framing.cut_right)
    assert (f"in views {views}: cut at the left in {view_ranges(framing.cut_left)} and at "
            f"the right in {view_ranges(framing.cut_right)}; --fit would use --scale "
            in framing.finding)


def test_fit_picks_the_analytic_scale_and_shows_the_whole_object(
        big: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, err = run_cli(capsys, "render", big, "-o", tmp_path / "fit.zarr", "--fit")
    assert rc == 0, err
    frames = open_frames(tmp_path / "fit.zarr")
    scale = frames.attrs["scale"]
    r = _half_extent(10.0, 480.0, 10.0, 180.0, 245.0, 95.0)
    assert scale == pytest.approx(PLATE.h2_width / (2 * r + 10.0), rel=0.01)
    assert frames.attrs["framing"]["fit"] is True
    assert f"at scale {scale:g} (--fit)" in out
    assert "does not fit" not in err
    # the frame keeps the plate's width: W·S·sy = 254 mm within a column
    assert abs(frames.shape[2] * 10.0 * scale - PLATE.h2_width) <= 10.0 * scale
    assert frames.attrs["pixel_pitch"] == pytest.approx(10.0 * scale)
    assert not (_border(frames) > 0).any()
    larger = render(big, tmp_path / "larger.zarr", RenderParams(scale=scale * 1.02),
                    progress=False)
    assert (_border(larger) > 0).any()


def test_fit_refuses_what_it_cannot_scale(big: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    for extra in (["--width", "40"], ["--turntable=-20,0,20"]):
        rc, out, err = run_cli(capsys, "render", big, "-o", tmp_path / "f.zarr", "--fit",
                               *extra)
        assert rc == 2 and err.count("\n") == 1 and "--fit" in err, err
    rc, out, err = run_cli(capsys, "render", big, "-o", tmp_path / "f.zarr", "--fit",
                           "--scale", "2")
    assert rc == 2 and "not allowed with" in err, err
    empty = _store(tmp_path / "empty.zarr", np.zeros((6, 8, 8), np.uint16), (1.0,) * 3)
    with pytest.raises(ParameterError, match="empty"):
        fit_scale(open_volume(empty), RenderParams(scale="fit"))
    for bad in (0, -1.0, "big", True, float("nan")):
        with pytest.raises(ParameterError, match="scale"):
            RenderParams(scale=bad)
    for bad in (0, 17, 1.5, True):
        with pytest.raises(ParameterError, match="supersample"):
            RenderParams(supersample=bad)


def _smooth(shape: tuple[int, int, int], seed: int = 5) -> np.ndarray:
    from scipy import ndimage

    v = ndimage.gaussian_filter(np.random.default_rng(seed).normal(size=shape), 1.5)
    return np.clip(1500 + 9000 * v, 0, 4095).astype(np.uint16)


def test_scale_equals_the_volume_with_its_spacing_times_s(tmp_path: Path) -> None:
    """--scale 2 renders the scene at twice the size: bit for bit the frames of the
    same data with doubled spacing (its gradient is exactly half, its normals the
    same), with W = round(h2 / (2·sy)) and every position doubled."""
    data = _smooth((18, 14, 40))
    spacing = (2.0, 1.5, 2.5)
    a = _store(tmp_path / "a.zarr", data, spacing)
    b = _store(tmp_path / "b.zarr", data, tuple(2 * v for v in spacing))
    params = RenderParams.from_dict({"printer": {"views": 12}, "scale": 2})
    scaled = render(a, tmp_path / "scaled.zarr", params, progress=False)
    doubled = render(b, tmp_path / "doubled.zarr", RenderParams(printer=params.printer),
                     progress=False)
    assert scaled.shape == doubled.shape == (12, 14, round(254 / 3.0))
    assert np.array_equal(scaled.coverage[:], doubled.coverage[:])
    assert np.array_equal(scaled.color[:], doubled.color[:])
    assert (np.asarray(scaled.coverage[:]) > 0).mean() > 0.05
    cam = scaled.attrs["camera"]
    assert cam == doubled.attrs["camera"]
    assert cam["dx"][0] == 3.0 and cam["x_c"] == 2 * (40 - 1) * 2.5 / 2
    assert cam["z_c"] == 2 * (18 - 1) * 2.0 / 2
    assert scaled.attrs["scale"] == 2.0 and scaled.attrs["pixel_pitch"] == 3.0
    # a shear plane is given in mm of object
    shifted = dataclasses.replace(params, shear_plane=10.0)
    _, framing = frame_render(open_volume(a), shifted)
    from holostream.raycast.framing import scene_camera

    assert scene_camera(open_volume(a), shifted).z_c == 20.0 and framing.scale == 2.0


def test_scale_one_and_supersample_one_are_the_default_bit_for_bit(tmp_path: Path) -> None:
    path = _store(tmp_path / "v.zarr", _smooth((16, 12, 30)), (1.2, 1.0, 0.9), "auto")
    printer = {"views": 9, "viewing_distance": 60.0}
    default = render(path, tmp_path / "d.zarr", RenderParams.from_dict(
        {"printer": printer, "width": 20}), progress=False)
    explicit = render(path, tmp_path / "e.zarr", RenderParams.from_dict(
        {"printer": printer, "width": 20, "scale": 1.0, "supersample": 1}), progress=False)
    assert default.attrs["render_key"] == explicit.attrs["render_key"]
    assert np.array_equal(default.color[:], explicit.color[:])
    assert np.array_equal(default.coverage[:], explicit.coverage[:])
    # and the sweep of the camera as it was made before framing existed
    s = open_volume(path)
    params = RenderParams.from_dict({"printer": printer, "width": 20})
    color, cov = render_in_memory(s.array("opacity")[:], s.array("gradient")[:],
                                  s.array("occupancy")[:], s.spacing, make_camera(s, params),
                                  params.shading)
    assert np.array_equal(default.color[:], color)
    assert np.array_equal(default.coverage[:], cov)
    assert "scale" not in default.attrs["params"]  # earlier renders' keys stay valid


@pytest.mark.parametrize("kind", ["stereogram", "turntable"])
def test_supersample_averages_an_explicit_render_of_twice_the_columns(
        tmp_path: Path, kind: str) -> None:
    path = _store(tmp_path / "v.zarr", _smooth((16, 12, 30)), (1.2, 1.0, 0.9), "auto")
    table = {"printer": {"views": 7, "viewing_distance": 60.0}, "width": 21,
             "supersample": 2}
    if kind == "turntable":
        table["turntable"] = [-25.0, 0.0, 40.0]
    params = RenderParams.from_dict(table)
    frames = render(path, tmp_path / "f.zarr", params, progress=False, band=5)
    assert frames.shape[2] == 21 and frames.attrs["supersample"] == 2
    s = open_volume(path)
    sz, sy, sx = s.spacing
    # 42 columns half a column apart, built independently: the camera of rows sy / 2
    if kind == "stereogram":
        cam = Camera.stereogram(params.printer, s.shape, (sz, sy / 2, sx), width=42)
    else:
        cam = Camera.turntable(params.turntable, s.shape, (sz, sy / 2, sx), width=42,
                               viewing_distance=60.0)
    color, cov = render_in_memory(s.array("opacity")[:], s.array("gradient")[:],
                                  s.array("occupancy")[:], s.spacing, cam, params.shading)
    half = np.float32(2)
    assert np.array_equal(frames.coverage[:], (cov[:, :, 0::2] + cov[:, :, 1::2]) / half)
    assert np.array_equal(frames.color[:], (color[:, :, 0::2] + color[:, :, 1::2]) / half)
    partial = np.asarray(frames.coverage[:])
    assert ((partial > 0) & (partial < 1)).any()
    c, a = box_filter(color, cov, 1)
    assert c is color and a is cov


def test_supersample_refuses_init_from(tmp_path: Path) -> None:
    path = _store(tmp_path / "v.zarr", _smooth((16, 12, 30)), (1.0, 1.0, 1.0))
    params = RenderParams.from_dict({"printer": {"views": 3}, "width": 10})
    first = render(path, tmp_path / "a.zarr", params, progress=False)
    with pytest.raises(ParameterError, match="--supersample 1"):
        render(path, tmp_path / "b.zarr", dataclasses.replace(params, supersample=2),
               init_from=first.path, progress=False)


def test_the_planner_holds_n_times_the_columns() -> None:
    one = plan_render(100, 512, 512, 512, nz=512, base=0, memory_limit=1 << 40,
                      numba_threads=2)
    two = plan_render(100, 512, 512, 512, nz=512, base=0, memory_limit=1 << 40,
                      numba_threads=2, supersample=2)
    wide = plan_render(100, 512, 1024, 512, nz=512, base=0, memory_limit=1 << 40,
                       numba_threads=2)
    assert two.parts["chain"] > one.parts["chain"]
    assert two.parts["chain"] == wide.parts["chain"]
    assert two.parts["kernel"] == wide.parts["kernel"]


def test_object_extent_reads_the_occupancy(big: Path) -> None:
    e = object_extent(open_volume(big))
    assert e.rows == (2, 21) and list(e.planes) == list(range(2, 18))
    assert set(e.lo) == {2} and set(e.hi) == {47}
    assert e.size((10.0, 10.0, 10.0)) == (460.0, 200.0, 160.0)
    assert view_ranges([0, 1, 2, 7, 9, 10]) == "0–2, 7 and 9–10"


def test_scale_from_a_config_file(big: Path, tmp_path: Path,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "r.toml"
    cfg.write_text('[render]\nscale = "fit"\nsupersample = 2\n')
    rc, out, err = run_cli(capsys, "render", big, "-o", tmp_path / "f.zarr", "--config",
                           cfg)
    assert rc == 0, err
    frames = open_frames(tmp_path / "f.zarr")
    assert frames.attrs["framing"]["fit"] and frames.attrs["supersample"] == 2
    assert f"at scale {frames.attrs['scale']:g} (--fit)" in out
    assert not (_border(frames) > 0).any()
