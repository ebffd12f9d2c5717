"""Interrupted gradient/classify passes resume (finished slabs kept, not recomputed) and
run on a local cluster of worker processes with the same results."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from holostream.phantom import PhantomSource
from holostream.raycast.derive import classify
from holostream.store.ingest import write_volume
from holostream.store.volume import open_volume


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("ref") / "v.zarr"
    write_volume(PhantomSource((192, 96, 96)), path, progress=False)
    classify(path, progress=False)
    return path


def _fresh(tmp_path: Path) -> Path:
    path = tmp_path / "v.zarr"
    write_volume(PhantomSource((192, 96, 96)), path, progress=False)
    return path


def _same(a: Path, b: Path) -> None:
    sa, sb = open_volume(a), open_volume(b)
    for name in ("gradient", "opacity", "occupancy", "plane_max"):
        assert np.array_equal(sa.array(name)[:], sb.array(name)[:]), name
        assert sa.key_of(name) == sb.key_of(name)
    assert all(s.current for s in sa.status())


def test_killed_classify_resumes_without_redoing_finished_slabs(reference: Path,
                                                                tmp_path: Path) -> None:
    path = _fresh(tmp_path)
    cmd = [sys.executable, "-m", "holostream.cli", "classify", str(path), "--preset",
           "thesis-skull"]  # 6 slabs of 32 planes
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    t0 = time.monotonic()

    def markers() -> list[Path]:
        return [p for d in path.glob("_partial_gradient_*/_done") for p in d.iterdir()]

    while len(markers()) < 2 and proc.poll() is None and time.monotonic() - t0 < 120:
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    if proc.returncode != -signal.SIGKILL:
        pytest.fail("classification finished before it could be killed")
    before = {p.name: p.stat().st_mtime_ns for p in markers()}
    assert before and not open_volume(path).has("gradient")
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "resuming the gradient" in r.stderr
    _same(path, reference)
    assert not [p for p in path.iterdir() if p.name.startswith("_")]


def test_ctrl_c_keeps_finished_slabs(reference: Path, tmp_path: Path) -> None:
    path = _fresh(tmp_path)
    cmd = [sys.executable, "-m", "holostream.cli", "classify", str(path), "--preset",
           "thesis-skull"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not list(path.glob("_partial_gradient_*/_done/*")) and proc.poll() is None and \
            time.monotonic() - t0 < 120:
        time.sleep(0.005)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "run the same command again to resume" in err and "Traceback" not in err
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    _same(path, reference)


def test_classify_on_a_local_cluster_matches_threads(reference: Path, tmp_path: Path) -> None:
    path = _fresh(tmp_path)
    r = subprocess.run([sys.executable, "-m", "holostream.cli", "classify", str(path),
                        "--preset", "thesis-skull", "--workers", "2"], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "Dask dashboard: http" in r.stdout
    _same(path, reference)
