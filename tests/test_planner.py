"""The memory planner's choices, the chains' order in the graph (lanes), and the
store-free ``holostream plan`` command."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from holostream.cli import main
from holostream.params import ClassifyParams, RenderParams
from holostream.raycast import render as render_mod
from holostream.raycast import render_plan as planner
from holostream.raycast.derive import classify
from holostream.raycast.render import render
from holostream.raycast.transfer import TransferFunction
from holostream.store.ingest import write_volume
from holostream.store.layout import chunk_layout
from holostream.store.source import ArraySource, Geometry
from holostream.store.volume import blosc

MiB = 1 << 20


@pytest.fixture
def store(tmp_path: Path) -> Path:
    rng = np.random.default_rng(7)
    v = ndimage.gaussian_filter(rng.normal(size=(20, 12, 16)), 1.2)
    vol = np.clip(2000 + 5000 * v, 0, 4095).astype(np.uint16)
    path = tmp_path / "v.zarr"
    write_volume(ArraySource(vol, Geometry(spacing=(1.0, 1.0, 1.0))), path, progress=False)
    classify(path, ClassifyParams(tf=TransferFunction.parse("0:0,1500:0,2200:0.6,4095:1")),
             progress=False)
    return path


def _params() -> RenderParams:
    return RenderParams.from_dict({"printer": {"views": 6, "viewing_distance": 60.0},
                                   "width": 14, "slab": 4})


def _opened_and_closed(log: Path) -> list[int]:
    """Chains holding state after each logged task (first step to write)."""
    started, finished, out = set(), set(), []
    for line in log.read_text().splitlines():
        kind, name, _ = line.split()
        (started if kind == "step" else finished).add(name)
        out.append(len(started - finished))
    return out


@pytest.mark.parametrize("concurrent", [1, 2])
def test_at_most_lanes_chains_hold_state(store: Path, tmp_path: Path, monkeypatch,
                                          concurrent: int) -> None:
    ref = render(store, tmp_path / "ref.zarr", _params(), progress=False)
    real = render_mod.plan_render

    def plan(*args, **kwargs):
        return dataclasses.replace(real(*args, **kwargs), concurrent=concurrent)

    monkeypatch.setattr(render_mod, "plan_render", plan)
    log = tmp_path / "tasks.log"
    monkeypatch.setenv("HOLOSTREAM_TASK_LOG", str(log))
    out = render(store, tmp_path / "f.zarr", _params(), group=2, band=3, threads=2,
                 progress=False)
    held = _opened_and_closed(log)
    assert max(held) == concurrent, held  # 12 chains of 5 slabs on 2 threads
    assert np.array_equal(out.color[:], ref.color[:])
    assert np.array_equal(out.coverage[:], ref.coverage[:])


def test_planner_prefers_taller_bands_to_more_chains_at_once() -> None:
    kw = dict(slab=16, prefetch=1, threads=2, nz=1024, numba_threads=2, base=228 * MiB)
    plan = planner.plan_render(100, 1024, 1024, 1024, memory_limit=1 << 30, **kw)
    assert (plan.group, plan.band, plan.concurrent) == (100, 256, 1)
    assert plan.peak <= 1 << 30
    roomy = planner.plan_render(100, 1024, 1024, 1024, memory_limit=6 << 30, **kw)
    assert (roomy.band, roomy.concurrent) == (1024, 1)  # one chain: one at once
    two = planner.plan_render(100, 1024, 1024, 1024, memory_limit=6 << 30, band=256, **kw)
    assert two.concurrent == 2  # room for two chains of a forced split


def test_worker_plans_give_every_worker_a_chain() -> None:
    kw = dict(slab=16, prefetch=1, threads=1, nz=512, numba_threads=1, base=300 * MiB)
    plan = planner.plan_render(100, 512, 512, 512, memory_limit=4 << 30, processes=2, **kw)
    assert plan.groups * plan.bands >= 2 and plan.lanes == 2
    assert "per worker" in plan.describe()


@pytest.mark.parametrize("chunk_rows", [None, 128])
def test_decode_allowance_covers_what_a_band_read_holds(tmp_path: Path,
                                                        chunk_rows: int | None) -> None:
    """A load's read of a band of gradient planes (as ``load_slab`` makes it) holds, beyond
    the slab it fills, at most the planner's decode allowance, whole-plane chunks or
    sharded row chunks (whose reads hold a second copy of the band), and not far less."""
    import tracemalloc

    import zarr

    rng = np.random.default_rng(16)
    nz, ny, nx, band = 6, 512, 512, 128
    g = np.round(rng.normal(0, 60, (nz, ny, nx, 3)) / 40).astype(np.float32) * 40
    g[:, :, :100] = 0  # compressible, as gradients are
    arr = zarr.create_array(tmp_path / "g.zarr", shape=g.shape, dtype="float32",
                            compressors=blosc("lz4", 4), **chunk_layout(g.shape, chunk_rows))
    arr[:] = g
    rows = planner.decoded_rows(ny, chunk_rows or ny, band, 2 * band)
    n = planner.planes_per_read(rows * nx * 12, nz)
    planned = planner.decode_bytes(nx, rows, nz, band, sharded=chunk_rows is not None)
    out = np.empty((n, band, nx, 3), np.float32)
    out[:] = arr[0:n, band:2 * band]  # warm: codecs, the event loop
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        out[:] = arr[0:n, band:2 * band]
        held = tracemalloc.get_traced_memory()[1] - before
    finally:
        tracemalloc.stop()
    assert np.array_equal(out, g[0:n, band:2 * band])
    # below: zarr decodes a call's chunks one after another or together, as its threads
    # allow; the allowance is for all of them at once
    assert n >= 2 and 0.5 * planned <= held <= planned, (held / MiB, planned / MiB)


def test_plan_command(capsys) -> None:
    assert main(["plan", "--shape", "1024,1024,1024", "--views", "100", "--width", "1024",
                 "--memory-limit", "1GiB"]) == 0
    out = capsys.readouterr().out
    assert "1 view group(s) of 100, 4 row band(s) of 256" in out
    assert "1 chain(s) at once" in out and "planned peak: " in out
    # classify's default layout for 1024² planes: 256-row chunks, so a band decodes its rows
    assert "decodes 256 rows a plane" in out and "2 x 20.8 MiB decode" in out
    assert main(["plan", "--shape", "1024,1024,1024", "--views", "100", "--width", "1024",
                 "--memory-limit", "1GiB", "--chunk-rows", "1024"]) == 0
    out = capsys.readouterr().out  # one chunk a plane: every band decodes whole planes
    assert "decodes 1024 rows a plane" in out and "4.0 passes over the volume" in out
    assert main(["plan", "--shape", "1024,1024,1024", "--views", "100", "--width", "1024",
                 "--memory-limit", "1GiB", "--workers", "2", "--chunk-rows", "64"]) == 0
    out = capsys.readouterr().out
    assert "2 at once" in out and "per worker" in out and "decodes 256 rows" in out
    assert main(["plan", "--shape", "512,512,512", "--views", "100", "--width", "512",
                 "--memory-limit", "1GiB"]) == 0
    assert "decodes 512 rows a plane" in capsys.readouterr().out  # 512²: one chunk a plane
    assert main(["plan", "--shape", "1024,1024,1024", "--views", "100", "--width", "1024",
                 "--memory-limit", "200MiB"]) == 2
    assert "too small" in capsys.readouterr().err


def test_planner_loads_a_slab_more_ahead_where_the_split_leaves_room() -> None:
    kw = dict(slab=16, threads=2, nz=1024, numba_threads=2, base=228 * MiB)
    plan = planner.plan_render(100, 1024, 1024, 1024, memory_limit=1 << 30, prefetch=1, **kw)
    assert (plan.band, plan.prefetch) == (256, planner.PREFETCH_MAX) and plan.peak <= 1 << 30
    one = planner.plan_render(100, 1024, 1024, 1024, memory_limit=1 << 30, prefetch=1,
                              chunk_rows=256, **kw)
    # whole planes: one 12 MiB plane a read, decoded (x 1.3) and its band returned; sharded
    # in 256 rows: two planes' 3 MiB chunks a read, each band returned and copied once more
    assert plan.parts["decode"] == int(1.05 * (1.3 * 12 + 3) * MiB)
    assert one.parts["decode"] == int(1.05 * 2 * (1.3 * 3 + 2 * 3) * MiB)
    # no room for the extra slab: the same split with the prefetch asked for
    tight = planner.plan_render(100, 1024, 1024, 1024, memory_limit=plan.peak - 1,
                                prefetch=1, **kw)
    assert (tight.band, tight.group, tight.prefetch) == (256, 100, 1)
    assert planner.plan_render(100, 1024, 1024, 1024, memory_limit=1 << 30, prefetch=3,
                               **kw).prefetch == 3  # never fewer than asked


def test_raised_prefetch_renders_the_same_frames(store: Path, tmp_path: Path,
                                                 monkeypatch) -> None:
    ref = render(store, tmp_path / "ref.zarr", _params(), band=3, progress=False)
    assert ref.attrs["plan"]["prefetch"] == planner.PREFETCH_MAX
    monkeypatch.setattr(planner, "PREFETCH_MAX", 1)
    one = render(store, tmp_path / "one.zarr", _params(), band=3, progress=False)
    assert one.attrs["plan"]["prefetch"] == 1
    assert one.attrs["render_key"] == ref.attrs["render_key"]  # not in the frames' key
    assert np.array_equal(one.color[:], ref.color[:])
    assert np.array_equal(one.coverage[:], ref.coverage[:])
