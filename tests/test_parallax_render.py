"""The render stage with view grids and hogels: equal to the in-memory general sweep,
split-invariant (view groups, bands with halos, memory limits, worker processes), the
frame-store contract (grid, camera, hogels) and the command line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_render import _arrays, _params, store  # noqa: F401 (fixture)

from holostream.errors import ParameterError
from holostream.memstat import process_base
from holostream.params import HogelGeometry
from holostream.raycast.camera import make_camera
from holostream.raycast.rays import hogel_images
from holostream.raycast.render import render
from holostream.raycast.render_hogels import directions_path
from holostream.raycast.render_plan import BASE_OVERHEAD, RUNTIME_OVERHEAD
from holostream.raycast.sweep_rays import render_rays_in_memory
from holostream.store.frames import open_frames

HOGELS = {"columns": 6, "rows": 5, "pitch": 1.5, "directions": [4, 3],
          "field_of_view": [50.0, 40.0]}


def _memory(store_path: Path, params):
    op, grad, occ, s = _arrays(store_path)
    cam = make_camera(s, params)
    return cam, render_rays_in_memory(op, grad, occ, s.spacing, cam, params.shading,
                                      params.samples_per_voxel)


@pytest.mark.parametrize("family", ["sheared", "perspective"])
def test_grid_render_equals_in_memory_sweep_however_split(store: Path, tmp_path: Path,  # noqa: F811
                                                          family: str) -> None:
    params = _params(grid=[3, 4], camera=family, slab=4)
    cam, (color, cov) = _memory(store, params)
    whole = render(store, tmp_path / "a.zarr", params, progress=False)
    assert whole.shape == (12, 12, 18)
    assert np.array_equal(whole.color[:], color) and np.array_equal(whole.coverage[:], cov)
    assert whole.attrs["grid"] == [3, 4]
    kind = "sheared-grid" if family == "sheared" else "perspective"
    assert whole.attrs["camera"]["kind"] == kind
    split = render(store, tmp_path / "b.zarr", params, group=5, band=4, progress=False)
    assert split.attrs["plan"]["group"] == 5 and split.attrs["plan"]["band"] == 4
    assert np.array_equal(split.color[:], color) and np.array_equal(split.coverage[:], cov)


def test_grid_render_under_a_memory_limit_and_on_two_workers(store: Path,  # noqa: F811
                                                             tmp_path: Path) -> None:
    params = _params(grid=[3, 3], camera="perspective", slab=4)
    _, (color, cov) = _memory(store, params)
    # the limit over what this (long-lived test) process already holds, as the planner sees it
    limit = process_base(RUNTIME_OVERHEAD, BASE_OVERHEAD) + (48 << 20)
    capped = render(store, tmp_path / "m.zarr", params, memory_limit=limit, progress=False)
    assert np.array_equal(capped.color[:], color) and np.array_equal(capped.coverage[:], cov)
    par = render(store, tmp_path / "w.zarr", params, group=4, band=5, workers=2,
                 progress=False)
    assert np.array_equal(par.color[:], color) and np.array_equal(par.coverage[:], cov)


def test_hogel_render_writes_hogel_images(store: Path, tmp_path: Path) -> None:  # noqa: F811
    params = _params(hogels=HOGELS, slab=4)
    hogels = HogelGeometry.from_dict(HOGELS)
    cam, (color, cov) = _memory(store, params)
    assert cam.kind == "hogel" and cam.views == 12 and (cam.height, cam.width) == (5, 6)
    out = tmp_path / "h.zarr"
    frames = render(store, out, params, group=5, band=2, progress=False)
    assert frames.shape == (30, 3, 4)
    assert frames.attrs["grid"] == [5, 6]
    assert frames.attrs["camera"]["kind"] == "hogel"
    assert frames.attrs["hogels"] == hogels.to_dict()
    assert np.array_equal(frames.color[:], hogel_images(color, hogels))
    assert np.array_equal(frames.coverage[:], hogel_images(cov, hogels))
    assert cov.max() > 0.3
    assert not Path(directions_path(out)).exists()
    with pytest.raises(ParameterError, match="init-from"):
        render(store, tmp_path / "i.zarr", params, init_from=out, progress=False)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "holostream.cli", "-q", *args],
                          capture_output=True, text=True, timeout=300)


def test_cli_views_grid_camera_and_one_step_printer(store: Path, tmp_path: Path) -> None:  # noqa: F811
    out = tmp_path / "g.zarr"
    r = _cli("render", str(store), "-o", str(out), "--views", "3x2", "--camera",
             "perspective", "--width", "10")
    assert r.returncode == 0, r.stderr
    frames = open_frames(out)
    assert frames.shape == (6, 12, 10) and frames.attrs["grid"] == [2, 3]
    assert frames.attrs["camera"]["kind"] == "perspective"
    printer = tmp_path / "one-step.toml"
    printer.write_text("[hogels]\ncolumns = 4\nrows = 3\npitch = 2.0\n"
                       "directions = [3, 2]\nfield_of_view = [40.0, 30.0]\n")
    r = _cli("render", str(store), "-o", str(tmp_path / "h.zarr"), "--printer", str(printer))
    assert r.returncode == 0, r.stderr
    hog = open_frames(tmp_path / "h.zarr")
    assert hog.shape == (12, 2, 3) and hog.attrs["hogels"]["columns"] == 4
    bad = tmp_path / "bad.toml"
    bad.write_text("[hogels]\ncolumns = 0\n")
    r = _cli("render", str(store), "-o", str(tmp_path / "x.zarr"), "--printer", str(bad))
    assert r.returncode != 0 and "hogels.columns" in r.stderr and "bad.toml" in r.stderr
    r = _cli("render", str(store), "-o", str(tmp_path / "y.zarr"), "--views", "3x")
    assert r.returncode != 0 and "--views" in r.stderr
    assert not (tmp_path / "x.zarr").exists() and not (tmp_path / "y.zarr").exists()
