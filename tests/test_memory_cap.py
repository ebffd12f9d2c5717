"""``--memory-limit`` bounds the whole render process, measured by the operating system.

A generated 256³ phantom (classified) is rendered at 100 views twice through the CLI,
each in a child that reports its own peak RSS (VmHWM; see tests/memtools.py): once with
no limit (the reference), then with a limit a little above what the process holds
before any chain (the base the reference's planner measured, in its plan), far below
the volume's arrays and frames (~330 MiB), so that the plan needs several row bands and
view groups. The capped render must stay under its limit and give the reference's
frames bit for bit. A one-view render first fills numba's cache when the run starts
cold (a process that compiled the kernel holds ~90 MiB more; perf notes).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from memtools import run_with_peak

from holostream.phantom import PhantomSource
from holostream.raycast.derive import classify
from holostream.store.frames import open_frames
from holostream.store.ingest import write_volume

MiB = 1 << 20
SIZE, VIEWS = 256, 100
#: room above the base for the chains: 100 views x 32 rows (one chain at a time: ~54 MiB
#: with the decode buffers) does not fit, 50 views x 32 rows (~45 MiB) does (planner.py's
#: model)
ROOM = 50 * MiB


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cap") / "phantom.zarr"
    write_volume(PhantomSource((SIZE, SIZE, SIZE)), path, progress=False)
    classify(path, progress=False)
    return path


def _render(store: Path, out: Path, *extra: str) -> int:
    t0 = time.perf_counter()
    code, peak, _, err = run_with_peak(out.with_suffix(".peak"), module="holostream.cli",
                                       args=["-q", "render", str(store), "-o", str(out),
                                             "--views", str(VIEWS), *extra], timeout=600)
    assert code == 0, err
    print(f"{out.name}: {time.perf_counter() - t0:.1f} s")
    return peak


def test_memory_limit_bounds_the_whole_render_process(store: Path, tmp_path: Path) -> None:
    _render(store, tmp_path / "warm.zarr", "--views", "1", "--width", "8", "--planes", "0:2")
    ref_peak = _render(store, tmp_path / "ref.zarr")
    ref = open_frames(tmp_path / "ref.zarr")
    base = ref.attrs["plan"]["parts"]["base"]
    limit = base + ROOM
    peak = _render(store, tmp_path / "capped.zarr", "--memory-limit", f"{limit}B")
    capped = open_frames(tmp_path / "capped.zarr")
    plan = capped.attrs["plan"]
    groups, bands = -(-VIEWS // plan["group"]), -(-SIZE // plan["band"])
    print(f"reference peak {ref_peak / MiB:.0f} MiB; limit {limit / MiB:.0f} MiB: plan "
          f"{groups} groups x {bands} bands, planned {plan['peak'] / MiB:.0f} MiB, "
          f"peak {peak / MiB:.0f} MiB")
    assert groups > 1 and bands > 1, plan
    assert plan["peak"] <= limit == plan["limit"]
    assert peak <= limit, f"peak RSS {peak / MiB:.0f} MiB over the {limit / MiB:.0f} MiB limit"
    assert ref_peak > limit, "the reference render must need more than the limit"
    assert np.array_equal(capped.color[:], ref.color[:])
    assert np.array_equal(capped.coverage[:], ref.coverage[:])
