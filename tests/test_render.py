"""The render stage over stores: equal to the in-memory sweep and the float64 reference,
independent of how the work is split, depth-splittable, and safe on bad input."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from reference_renderer import reference_render
from scipy import ndimage
from test_kernel import ref_shading, ref_views

from holostream.errors import ParameterError, StoreError
from holostream.params import ClassifyParams, RenderParams
from holostream.raycast.camera import make_camera
from holostream.raycast.derive import classify
from holostream.raycast.kernel import render_in_memory
from holostream.raycast.render import render
from holostream.raycast.transfer import TransferFunction
from holostream.store.frames import open_frames
from holostream.store.ingest import write_volume
from holostream.store.source import ArraySource, Geometry
from holostream.store.volume import open_volume

TF = TransferFunction.parse("0:0,1500:0,2200:0.6,4095:1")


def _volume(shape=(14, 12, 16), seed=3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = ndimage.gaussian_filter(rng.normal(size=shape), 1.2)
    return np.clip(2000 + 5000 * v, 0, 4095).astype(np.uint16)


@pytest.fixture
def store(tmp_path: Path) -> Path:
    path = tmp_path / "v.zarr"
    write_volume(ArraySource(_volume(), Geometry(spacing=(1.2, 1.0, 0.9))), path,
                 progress=False)
    classify(path, ClassifyParams(tf=TF), progress=False)
    return path


def _params(**kw) -> RenderParams:
    base = {"printer": {"views": 9, "viewing_distance": 60.0}, "width": 18}
    base.update(kw)
    return RenderParams.from_dict(base)


def _arrays(path: Path):
    s = open_volume(path)
    return (s.array("opacity")[:], s.array("gradient")[:], s.array("occupancy")[:], s)


def test_streaming_render_equals_in_memory_sweep(store: Path, tmp_path: Path) -> None:
    params = _params(slab=4)
    frames = render(store, tmp_path / "f.zarr", params, progress=False)
    op, grad, occ, s = _arrays(store)
    cam = make_camera(s, params)
    color, cov = render_in_memory(op, grad, occ, s.spacing, cam, params.shading, slab=4)
    assert np.array_equal(frames.color[:], color)
    assert np.array_equal(frames.coverage[:], cov)
    assert frames.complete and frames.missing_views() == []
    assert frames.attrs["camera"]["kind"] == "stereogram"
    assert frames.attrs["volume"]["opacity_key"] == s.key_of("opacity")


def test_splitting_never_changes_results(store: Path, tmp_path: Path, monkeypatch) -> None:
    base = render(store, tmp_path / "a.zarr", _params(), progress=False)
    for i, (group, band) in enumerate([(1, 1), (4, 5), (9, 3), (2, 12)]):
        other = render(store, tmp_path / f"b{i}.zarr", _params(), group=group, band=band,
                       progress=False)
        assert np.array_equal(base.color[:], other.color[:]), (group, band)
        assert np.array_equal(base.coverage[:], other.coverage[:]), (group, band)
    for i, slab in enumerate((2, 3, 7)):
        other = render(store, tmp_path / f"s{i}.zarr", _params(slab=slab), progress=False)
        assert np.array_equal(base.color[:], other.color[:]), slab
    from holostream.raycast import render_plan as planner

    # the process's own memory, fixed for the planner, plus a budget of 100 kB: too little
    # for one chain of all views and rows (~390 kB), so it must split
    monkeypatch.setattr(planner, "BASE_OVERHEAD", 4 << 30)
    monkeypatch.setattr(planner.psutil, "Process", lambda: type(
        "P", (), {"memory_info": lambda self: type("M", (), {"rss": 0})()})())
    tight = (4 << 30) + 100_000
    small = render(store, tmp_path / "m.zarr", _params(), progress=False, memory_limit=tight)
    plan = small.attrs["plan"]
    assert plan["group"] < 9 or plan["band"] < 12
    assert np.array_equal(base.color[:], small.color[:])


def test_depth_split_with_init_from_equals_single_render(store: Path, tmp_path: Path) -> None:
    full = render(store, tmp_path / "full.zarr", _params(), progress=False)
    front = render(store, tmp_path / "front.zarr", _params(planes=(0, 6)), progress=False)
    back = render(store, tmp_path / "back.zarr", _params(planes=(6, 13)),
                  init_from=front.path, progress=False)
    np.testing.assert_allclose(back.color[:], full.color[:], atol=1e-6)
    np.testing.assert_allclose(back.coverage[:], full.coverage[:], atol=1e-6)
    assert not np.array_equal(front.coverage[:], full.coverage[:])


def test_real_ct_head_equals_reference(tmp_path: Path, shared_data: Path) -> None:
    ct = np.stack([np.fromfile(shared_data / "ct-head-quarter" / f"quarter.{i}", "<u2")
                   .reshape(64, 64) for i in range(1, 94)])
    path = tmp_path / "ct.zarr"
    write_volume(ArraySource(ct, Geometry(spacing=(1.5, 3.2, 3.2))), path, progress=False)
    classify(path, ClassifyParams(tf=TransferFunction.parse("thesis-skull")), progress=False)
    params = RenderParams.from_dict({"printer": {"views": 5}, "width": 64,
                                     "shading": {"preset": "thesis-skull"}})
    frames = render(path, tmp_path / "f.zarr", params, progress=False)
    op, grad, _, s = _arrays(path)
    cam = make_camera(s, params)
    rows = slice(20, 44)  # the reference is slow: a band through the skull
    ref_c, ref_a = reference_render(op[:, rows], grad[:, rows], s.spacing,
                                    ref_views(cam, "shear", cam.shear),
                                    ref_shading(params.shading))
    assert np.abs(frames.color[:, rows] - ref_c).max() <= 1e-4
    assert np.abs(frames.coverage[:, rows] - ref_a).max() <= 1e-4
    assert frames.coverage[:].max() > 0.5, "the skull must be visible"


def test_turntable_views(store: Path, tmp_path: Path) -> None:
    params = _params(turntable=(-30.0, 0.0, 30.0))
    frames = render(store, tmp_path / "t.zarr", params, progress=False)
    op, grad, occ, s = _arrays(store)
    cam = make_camera(s, params)
    color, cov = render_in_memory(op, grad, occ, s.spacing, cam, params.shading)
    assert frames.views == 3 and np.array_equal(frames.color[:], color)




def _cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "holostream.cli", "-q", *args],
                          capture_output=True, text=True, timeout=300, cwd=cwd)


def _no_frames_left(folder: Path) -> None:
    assert not [p for p in folder.iterdir() if p.name.startswith((".f.zarr", "f.zarr"))]


def test_cli_render_and_bad_input(store: Path, tmp_path: Path) -> None:
    out = tmp_path / "f.zarr"
    r = _cli("render", str(store), "-o", str(out), "--views", "4", "--width", "10")
    assert r.returncode == 0, r.stderr
    assert open_frames(out).shape == (4, 12, 10)
    r = _cli("render", str(store), "-o", str(out), "--views", "4")
    assert r.returncode == 2 and "exists" in r.stderr
    assert _cli("render", str(store), "-o", str(out), "--views", "4", "--width", "10",
                "--overwrite").returncode == 0
    out.rename(tmp_path / "kept.zarr")
    cases = [
        (["--preset", "no-such"], "invalid choice"),
        (["--views", "0"], "--views must be at least 1"),
        (["--memory-limit", "20MiB"], "the minimum for this render is"),
        (["--samples-per-voxel", "0"], "samples_per_voxel"),
    ]
    for extra, message in cases:
        r = _cli("render", str(store), "-o", str(out), *extra)
        assert r.returncode == 2 and message in r.stderr, (extra, r.stderr)
        assert "Traceback" not in r.stderr
        _no_frames_left(tmp_path)
    bad = tmp_path / "bad.toml"
    bad.write_text("[render]\nsamples_per_voxl = 2\n")
    r = _cli("render", str(store), "-o", str(out), "--config", str(bad))
    assert r.returncode == 2 and "samples_per_voxl" in r.stderr
    bad.write_text("[render\n")
    r = _cli("render", str(store), "-o", str(out), "--config", str(bad))
    assert r.returncode == 2 and "malformed TOML" in r.stderr
    bad.write_text('[render.shading]\nmaterial = { k_a = 0.1, shine = 3 }\n')
    r = _cli("render", str(store), "-o", str(out), "--config", str(bad))
    assert r.returncode == 2 and "shine" in r.stderr
    _no_frames_left(tmp_path)


def test_unclassified_read_only_store_is_refused(tmp_path: Path) -> None:
    import os

    if os.geteuid() != 0:
        pytest.skip("needs root to bind-mount a read-only store")
    path = tmp_path / "v.zarr"
    write_volume(ArraySource(_volume()), path, progress=False)
    ro = tmp_path / "ro.zarr"
    ro.mkdir()
    ok = subprocess.run(["mount", "--bind", str(path), str(ro)]).returncode == 0 and \
        subprocess.run(["mount", "-o", "remount,ro,bind", str(ro)]).returncode == 0
    if not ok:
        pytest.skip("this sandbox refuses bind mounts")
    try:
        r = _cli("render", str(ro), "-o", str(tmp_path / "f.zarr"), "--views", "3")
        assert r.returncode == 2 and "cannot be rebuilt" in r.stderr, r.stderr
        _no_frames_left(tmp_path)
    finally:
        subprocess.run(["umount", str(ro)])


def test_unclassified_store_without_a_mapping_is_refused(tmp_path: Path) -> None:
    """No silent CT bone mapping: the render names the classify command, and renders
    with the mapping it is given."""
    path = tmp_path / "v.zarr"
    write_volume(ArraySource(_volume()), path, progress=False)
    params = RenderParams.from_dict({"printer": {"views": 2}})
    with pytest.raises(StoreError, match="run holostream classify"):
        render(path, tmp_path / "f.zarr", params, progress=False)
    assert not open_volume(path).has("opacity") and not (tmp_path / "f.zarr").exists()
    r = _cli("render", str(path), "-o", str(tmp_path / "f.zarr"), "--views", "2")
    assert r.returncode == 2 and "holostream classify" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    frames = render(path, tmp_path / "f.zarr", params, progress=False,
                    classify_params=ClassifyParams(tf=TF))
    assert frames.views == 2 and open_volume(path).has("opacity")


def test_render_params_validation() -> None:
    with pytest.raises(ParameterError, match="unknown key"):
        RenderParams.from_dict({"nope": 1})
    with pytest.raises(ParameterError, match="a_max"):
        RenderParams.from_dict({"a_max": 1.5})
    with pytest.raises(ParameterError, match="views"):
        RenderParams.from_dict({"printer": {"views": 0}})


def test_demo_runs_the_whole_pipeline(tmp_path: Path) -> None:
    r = _cli("demo", "--out", str(tmp_path / "demo"), "--size", "24", "--views", "5")
    assert r.returncode == 0, r.stderr
    frames = open_frames(tmp_path / "demo" / "frames.zarr")
    assert frames.views == 5 and frames.coverage[:].max() > 0.5
    assert (tmp_path / "demo" / "views.png").stat().st_size > 0
    doc = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert "holostream" in doc["project"]["scripts"]


def test_render_takes_its_cameras_from_the_printer_description(store: Path,
                                                               tmp_path: Path) -> None:
    from holostream.hw.printer import load_printer

    printer = tmp_path / "printer.toml"
    r = _cli("printer", "show", "--toml")
    assert r.returncode == 0, r.stderr
    printer.write_text(r.stdout.replace("views = 100", "views = 7")
                       .replace("viewing_distance = 500.0", "viewing_distance = 90.0"))
    out = tmp_path / "f.zarr"
    r = _cli("render", str(store), "-o", str(out), "--printer", str(printer), "--width", "12")
    assert r.returncode == 0, r.stderr
    frames = open_frames(out)
    assert frames.attrs["printer"] == load_printer(printer).geometry.to_dict()
    assert frames.views == 7 and frames.attrs["printer"]["viewing_distance"] == 90.0


def test_sharded_arrays_render_the_same_frames(store: Path, tmp_path: Path) -> None:
    """``shard_rows``: planes stored as one shard of row chunks (the last one clipped);
    same values, same frames for bands that do or do not line up with the chunks."""
    from holostream.params import GradientParams

    sharded = tmp_path / "sharded.zarr"
    write_volume(ArraySource(_volume(), Geometry(spacing=(1.2, 1.0, 0.9))), sharded,
                 progress=False)
    classify(sharded, ClassifyParams(tf=TF, shard_rows=5), GradientParams(shard_rows=5),
             progress=False)
    a, b = open_volume(store), open_volume(sharded)
    for name in ("gradient", "opacity"):
        assert b.array(name).chunks[1] == 5 and b.array(name).shards[1] == 15
        assert a.array(name).shards is None
        assert np.array_equal(a.array(name)[:], b.array(name)[:]), name
    base = render(store, tmp_path / "a.zarr", _params(), progress=False)
    for band in (12, 5, 7, 3):
        other = render(sharded, tmp_path / f"s{band}.zarr", _params(), band=band,
                       progress=False)
        assert np.array_equal(base.color[:], other.color[:]), band
        assert np.array_equal(base.coverage[:], other.coverage[:]), band
    # the layout is part of the key: asking for another one recomputes, the default
    # layout keeps the keys of stores made before the option existed
    assert b.key_of("gradient") != a.key_of("gradient")
    with pytest.raises(ParameterError, match="shard rows"):
        ClassifyParams(tf=TF, shard_rows=0)
