"""Resilience: kill and resume, a changed input between kill and resume, Ctrl-C, a local
cluster of real worker processes, and losing a worker mid-render."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from scipy import ndimage

from holostream.params import ClassifyParams
from holostream.raycast.derive import classify
from holostream.raycast.transfer import TransferFunction
from holostream.store.frames import open_frames, partial_frames_path
from holostream.store.ingest import write_volume
from holostream.store.source import ArraySource, Geometry

ARGS = ["--views", "24", "--width", "40", "--view-group", "6", "--band-rows", "4",
        "--config"]


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rng = np.random.default_rng(5)
    v = ndimage.gaussian_filter(rng.normal(size=(48, 32, 40)), 1.5)
    vol = np.clip(2000 + 5000 * v, 0, 4095).astype(np.uint16)
    path = tmp_path_factory.mktemp("vol") / "v.zarr"
    write_volume(ArraySource(vol, Geometry(spacing=(1.0, 1.0, 1.0))), path, progress=False)
    classify(path, ClassifyParams(tf=TransferFunction.parse("0:0,1500:0,2200:0.4,4095:1")),
             progress=False)
    return path


def _config(tmp_path: Path, slab: int = 4) -> Path:
    cfg = tmp_path / "render.toml"
    cfg.write_text(f"[render]\nslab = {slab}\n[render.printer]\nviewing_distance = 80.0\n")
    return cfg


def _cmd(store: Path, out: Path, cfg: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "holostream.cli", "render", str(store), "-o", str(out),
            *ARGS, str(cfg), *extra]


def _log(path: Path) -> list[tuple[str, str, int]]:
    if not path.exists():
        return []
    return [(a, b, int(c)) for a, b, c in (line.split() for line in path.read_text().split("\n")
                                           if line.strip())]


def _wait_for(pred, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise AssertionError("timed out")
        time.sleep(0.01)


@pytest.fixture(scope="module")
def reference(store: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("ref")
    out = tmp / "ref.zarr"
    r = subprocess.run(_cmd(store, out, _config(tmp), "-q"), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    return out


def _same(a: Path, b: Path) -> bool:
    fa, fb = open_frames(a), open_frames(b)
    return np.array_equal(fa.color[:], fb.color[:]) and \
        np.array_equal(fa.coverage[:], fb.coverage[:])


def test_sigkill_then_resume_recomputes_nothing_finished(store: Path, reference: Path,
                                                         tmp_path: Path) -> None:
    out, log1, log2 = tmp_path / "f.zarr", tmp_path / "run1.log", tmp_path / "run2.log"
    cfg = _config(tmp_path)
    env = {**os.environ, "HOLOSTREAM_TASK_LOG": str(log1)}
    proc = subprocess.Popen(_cmd(store, out, cfg, "-q"), env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    # kill once several chains are written and some checkpoints exist
    ckpts = partial_frames_path(out) / "_checkpoints"
    _wait_for(lambda: sum(k == "write" for k, _, _ in _log(log1)) >= 3 and ckpts.is_dir()
              and any(ckpts.iterdir()) or proc.poll() is not None)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the render finished before it could be killed"
    assert not out.exists() and partial_frames_path(out).exists()
    first = _log(log1)
    written = {n for k, n, _ in first if k == "write"}
    checkpoints = {p.name.split(".")[0]: p for p in ckpts.glob("*.npz")}
    env["HOLOSTREAM_TASK_LOG"] = str(log2)
    r = subprocess.run(_cmd(store, out, cfg), env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert "resuming" in r.stderr
    second = _log(log2)
    # no finished chain ran again, not even one step of it
    assert not {n for _, n, _ in second} & written
    # a checkpointed chain restarted after its checkpoint, not from the front
    for name in set(checkpoints) - written:
        if any(n == name for _, n, _ in second):
            assert min(k0 for kind, n, k0 in second if n == name and kind == "step") > 0
    total = {n for k, n, _ in second if k == "write"} | written
    assert len(total) == 4 * 8  # 24 views / 6 x 32 rows / 4
    assert _same(out, reference)
    assert not partial_frames_path(out).exists()


def test_changed_transfer_function_between_kill_and_resume_is_refused(
        store: Path, tmp_path: Path) -> None:
    import shutil

    store = Path(shutil.copytree(store, tmp_path / "own.zarr"))  # this test reclassifies it
    out = tmp_path / "f.zarr"
    cfg = _config(tmp_path)
    proc = subprocess.Popen(_cmd(store, out, cfg, "-q"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    _wait_for(lambda: (partial_frames_path(out) / "_done").is_dir() or
              proc.poll() is not None)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    other = tmp_path / "other.toml"
    other.write_text(cfg.read_text() + '[classify]\ntf = "0:0,1500:0,2500:0.5,4095:1"\n')
    r = subprocess.run(_cmd(store, out, other), capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "interrupted render of different inputs" in r.stderr
    assert "--restart" in r.stderr
    r = subprocess.run(_cmd(store, out, other, "--restart", "-q"), capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert open_frames(out).complete


def test_ctrl_c_stops_cleanly_and_says_how_to_resume(store: Path, reference: Path,
                                                     tmp_path: Path) -> None:
    out = tmp_path / "f.zarr"
    cfg = _config(tmp_path)
    proc = subprocess.Popen(_cmd(store, out, cfg, "-q"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    _wait_for(lambda: (partial_frames_path(out) / "_done").is_dir() or
              proc.poll() is not None)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "run the same command again to resume" in err and "Traceback" not in err
    r = subprocess.run(_cmd(store, out, cfg, "-q"), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert _same(out, reference)


def test_local_cluster_matches_threads_and_survives_a_lost_worker(
        store: Path, reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "f.zarr"
    cfg = _config(tmp_path)
    log = tmp_path / "tasks.log"
    env = {**os.environ, "HOLOSTREAM_TASK_LOG": str(log)}
    proc = subprocess.Popen(_cmd(store, out, cfg, "--workers", "2"), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    parent = psutil.Process(proc.pid)

    def workers() -> list[psutil.Process]:
        # the nannies live in the render's process; each spawns one worker process
        try:
            return [k for k in parent.children() if "spawn_main" in " ".join(k.cmdline())]
        except psutil.NoSuchProcess:
            return []

    _wait_for(lambda: len(workers()) >= 2 and sum(k == "step" for k, _, _ in _log(log)) >= 10
              or proc.poll() is not None)
    assert proc.poll() is None, "the render finished before a worker could be killed"
    victim = workers()[0]
    victim.kill()
    outp, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert "Dask dashboard: http" in outp
    assert _same(out, reference)


def test_a_resumed_chain_keeps_the_checkpoint_it_started_from(tmp_path: Path) -> None:
    """A restore recomputed mid-run (its worker was lost) must read the state it was
    planned for, not a checkpoint the chain wrote since; a checkpoint cut short falls
    back to the one before."""
    from holostream.raycast import render_tasks as r
    from holostream.store import checkpoint as c

    frames, name, shape = tmp_path / "frames", "v00000-00002_y00000-00003", (2, 3, 4)
    frames.mkdir()
    states = {i: (np.full((*shape, 3), i, np.float32), np.full(shape, i / 10, np.float32))
              for i in (2, 5, 8)}
    r._LAST_CHECKPOINT.clear()
    r.checkpoint_state(states[2], frames=str(frames), name=name, index=2)
    assert c.latest_checkpoint(frames, name, shape) == 2
    for i in (5, 8):  # the resumed run (from 2) moves on
        r._LAST_CHECKPOINT.clear()
        r.checkpoint_state(states[i], frames=str(frames), name=name, index=i, keep=2)
    assert sorted(c.chain_checkpoints(frames, name)) == [2, 8]
    assert c.latest_checkpoint(frames, name, shape) == 8
    color, coverage = c.load_checkpoint(str(frames), name, 2)
    assert np.array_equal(color, states[2][0]) and np.array_equal(coverage, states[2][1])
    path = c.checkpoint_path(frames, name, 8)
    path.write_bytes(path.read_bytes()[:100])  # a kill during the upload of the next one
    assert c.latest_checkpoint(frames, name, shape) == 2
    assert c.latest_checkpoint(frames, name, (2, 3, 5)) == -1  # another chain's shape


def test_a_chain_writes_its_first_checkpoint_once_it_has_run_long_enough(tmp_path: Path
                                                                          ) -> None:
    """A chain's first checkpoint waits until the chain has run CHECKPOINT_RATIO times the
    checkpoint's estimated cost (its bytes at CHECKPOINT_SPEED) since its first step, so
    a short render writes none; a chain without a recorded start checkpoints as before."""
    from holostream.raycast import render_tasks as r
    from holostream.raycast.render_plan import CHECKPOINT_RATIO, CHECKPOINT_SPEED
    from holostream.store import checkpoint as c

    frames, name, shape = tmp_path / "frames", "v00000-00016_y00000-00064", (16, 64, 512)
    frames.mkdir()
    r._LAST_CHECKPOINT.clear()
    state = (np.zeros((*shape, 3), np.float32), np.zeros(shape, np.float32))
    wait = CHECKPOINT_RATIO * (state[0].nbytes + state[1].nbytes) / CHECKPOINT_SPEED
    assert wait >= 2.0  # 8 MiB: the chain below has run far less than that
    assert r.sweep_step(state, None, k0=0, y0=0, camera=None, settings=None,  # type: ignore
                        name=name) is state  # the chain's first step: its start
    r.checkpoint_state(state, frames=str(frames), name=name, index=3)
    assert c.latest_checkpoint(frames, name, shape) == -1
    key = (name, id(state[1]))
    r._CHAIN_START[key] = time.monotonic() - 2 * wait  # the chain has run long enough
    r.checkpoint_state(state, frames=str(frames), name=name, index=7)
    assert c.latest_checkpoint(frames, name, shape) == 7
    # another state of the same name, never stepped here: checkpointed at once
    r._LAST_CHECKPOINT.clear()
    other = (state[0].copy(), state[1].copy())
    r.checkpoint_state(other, frames=str(frames), name=name, index=11)
    assert c.latest_checkpoint(frames, name, shape) == 11
    r._CHAIN_START.pop(key, None)
