"""Ingest at scale: a memory cap that holds (VmHWM of the ingest process), tasks over a
real local Dask cluster giving the serial result bit for bit, and kill-and-resume.

Volumes are generated plane by plane with ``scripts/make_phantom.py`` (its planes
repeated, to keep generation short on 2 cores) or read from ``../shared/data``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zarr
from memtools import run_with_peak

from holostream.errors import StoreError
from holostream.store.ingest import ingest, partial_ingest_path
from holostream.store.preprocess import PreprocessParams
from holostream.store.readers import ReaderOptions
from holostream.store.volume import open_volume

ROOT = Path(__file__).resolve().parent.parent


def make_raw(path: Path, shape: tuple[int, int, int], repeat: int) -> Path:
    gen = subprocess.run([sys.executable, str(ROOT / "scripts" / "make_phantom.py"), path,
                          "--shape", ",".join(map(str, shape)), "--repeat-planes", str(repeat)],
                         capture_output=True, text=True, timeout=120)
    assert gen.returncode == 0, gen.stderr
    return path


def raw_args(raw: Path, shape: tuple[int, int, int]) -> list[str]:
    return [str(raw), "--format", "raw", "--shape", ",".join(map(str, shape)),
            "--dtype", "uint16"]


def assert_same_store(a: Path, b: Path) -> None:
    """Same data bit for bit, same content key, histogram and value range."""
    ga, gb = zarr.open_group(a, mode="r"), zarr.open_group(b, mode="r")
    da, db = np.asarray(ga["data"][:]), np.asarray(gb["data"][:])
    assert da.dtype == db.dtype and da.shape == db.shape
    assert np.array_equal(da, db, equal_nan=da.dtype.kind == "f")
    for key in ("content_key", "histogram", "value_range", "shape", "spacing", "origin"):
        assert ga.attrs[key] == gb.attrs[key], key
    assert ga.attrs["holostream"]["complete"] and gb.attrs["holostream"]["complete"]


def test_capped_ingest_stays_under_the_limit(tmp_path: Path) -> None:
    """An out-of-core reorientation of 64 planes of 1024 x 1024 under a cap that makes the
    planner shrink its scratch chunks: VmHWM stays under the cap, the data are right; a
    cap below the minimum is refused up front with the minimum, leaving nothing."""
    shape = (64, 1024, 1024)
    raw = make_raw(tmp_path / "v.raw", shape, repeat=8)
    out = tmp_path / "out"
    out.mkdir()
    limit = 100 << 20  # below what 8-plane stacks need on top of the process's base
    rc, peak, _, err = run_with_peak(
        tmp_path / "report", module="holostream.cli",
        args=["ingest", *raw_args(raw, shape), "--axes", "y,z,x", "--memory-limit", "100MiB",
              "-o", str(out / "v.zarr")])
    assert rc == 0, err
    assert peak < limit, f"peak {peak / 2**20:.1f} MiB over the 100 MiB cap"
    g = zarr.open_group(out / "v.zarr", mode="r")
    stage = [s for s in g.attrs["provenance"]["params"]["preprocess_stages"]
             if s["stage"] == "reorient"][0]
    assert stage["out_of_core"] and stage["stack"] < 8  # the cap changed the plan
    src = np.memmap(raw, "<u2", mode="r", shape=shape)
    for j in (0, 511, 1023):  # output plane j is row j of every input plane
        np.testing.assert_array_equal(g["data"][j], src[:, j, :])
    assert sorted(p.name for p in out.iterdir()) == ["v.zarr"]

    rc, _, _, err = run_with_peak(
        tmp_path / "report", module="holostream.cli",
        args=["ingest", *raw_args(raw, shape), "--memory-limit", "40MiB",
              "-o", str(out / "w.zarr")])
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1, err
    assert "memory limit 40.0 MiB is too small" in lines[0] and "the minimum is" in lines[0]
    assert sorted(p.name for p in out.iterdir()) == ["v.zarr"]


def test_workers_equal_serial_raw(tmp_path: Path) -> None:
    """Auto-crop and an out-of-core reorientation (prior passes), a 3-D box filter (a
    window across task borders): two worker processes give the serial store exactly."""
    shape = (40, 96, 80)
    raw = make_raw(tmp_path / "v.raw", shape, repeat=1)
    reader = ReaderOptions(format="raw", shape=shape, dtype="uint16")
    params = PreprocessParams(axes="y,z,x", auto_crop=100.0, crop_margin=2, box=3)
    ingest(raw, tmp_path / "serial.zarr", reader=reader, preprocess=params, progress=False)
    ingest(raw, tmp_path / "par.zarr", reader=reader, preprocess=params, progress=False,
           workers=2)
    assert_same_store(tmp_path / "serial.zarr", tmp_path / "par.zarr")
    shape_out = zarr.open_group(tmp_path / "par.zarr", mode="r").attrs["shape"]
    assert shape_out[0] < 96 or shape_out[2] < 80  # the crop applied


def test_workers_equal_serial_dicom(shared_data: Path, tmp_path: Path) -> None:
    """A real DICOM series, low-passed to float32 (a second histogram pass, as tasks)."""
    src = shared_data / "dicom-pacsman"
    params = PreprocessParams(lowpass_sigma=1.0, dtype="float32")
    ingest(src, tmp_path / "serial.zarr", preprocess=params, progress=False)
    ingest(src, tmp_path / "par.zarr", preprocess=params, progress=False, workers=2)
    assert_same_store(tmp_path / "serial.zarr", tmp_path / "par.zarr")
    assert zarr.open_group(tmp_path / "par.zarr", mode="r").attrs["modality"] == "MR"


def _cli(*args: object, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "holostream.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=120, env=env)


def interrupt_after(args: list[str], log: Path, sig: int, after: int) -> subprocess.Popen:
    """Start an ingest, send ``sig`` once ``after`` tasks are logged; the finished process."""
    env = {**os.environ, "HOLOSTREAM_TASK_LOG": str(log)}
    proc = subprocess.Popen([sys.executable, "-m", "holostream.cli", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 60:
        if log.is_file() and len(log.read_text().splitlines()) >= after:
            break
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.005)
    proc.send_signal(sig)
    proc.wait(timeout=30)
    return proc


def _tasks(log: Path) -> list[str]:
    return log.read_text().splitlines() if log.is_file() else []


def test_kill_and_resume(tmp_path: Path) -> None:
    """SIGKILL mid-ingest, run again: finished tasks are not recomputed and the store is
    the uninterrupted one. A changed parameter is refused (naming --restart), Ctrl-C
    says how to resume, and --restart starts cleanly."""
    shape = (128, 512, 512)
    raw = make_raw(tmp_path / "v.raw", shape, repeat=16)
    base = [*raw_args(raw, shape), "--box", "3"]
    out = tmp_path / "resumed.zarr"
    args = ["-q", "ingest", *base, "-o", str(out)]
    log1, log2 = tmp_path / "run1.log", tmp_path / "run2.log"
    proc = interrupt_after(args, log1, signal.SIGKILL, after=2)
    assert proc.returncode == -signal.SIGKILL
    partial = partial_ingest_path(out)
    assert partial.is_dir() and not out.exists()
    finished = _tasks(log1)
    assert 2 <= len(finished) < 8
    with pytest.raises(StoreError, match="incomplete"):
        open_volume(partial)  # a partial store never opens as a volume

    rerun = _cli(*args, env={**os.environ, "HOLOSTREAM_TASK_LOG": str(log2)})
    assert rerun.returncode == 0, rerun.stderr
    again = _tasks(log2)
    assert not set(finished) & set(again)  # nothing finished was recomputed
    assert len(set(finished) | set(again)) == 8 and len(again) == len(set(again))
    assert not partial.exists()
    whole = tmp_path / "whole.zarr"
    assert _cli("-q", "ingest", *base, "-o", whole).returncode == 0
    assert_same_store(out, whole)

    other = tmp_path / "other.zarr"
    proc = interrupt_after(["ingest", *base, "-o", str(other)], tmp_path / "run3.log",
                      signal.SIGINT, after=2)
    err = proc.stderr.read()
    assert proc.returncode == 130, err
    assert "run the same command again to resume" in err.strip().splitlines()[-1]
    assert partial_ingest_path(other).is_dir()
    changed = _cli("-q", "ingest", *raw_args(raw, shape), "--box", "5", "-o", other)
    lines = changed.stderr.strip().splitlines()
    assert changed.returncode == 2 and len(lines) == 1, changed.stderr
    assert "preprocess option box changed" in lines[0] and "--restart" in lines[0]
    assert partial_ingest_path(other).is_dir()  # refused, not touched
    fresh = _cli("-q", "ingest", *raw_args(raw, shape), "--box", "5", "--restart",
                 "-o", other)
    assert fresh.returncode == 0, fresh.stderr
    assert not partial_ingest_path(other).exists()
    g = zarr.open_group(other, mode="r")
    assert g.attrs["provenance"]["params"]["preprocess"]["box"] == 5


def test_a_lost_worker_does_not_change_the_store(tmp_path: Path) -> None:
    """Kill one of two worker processes mid-ingest: Dask reruns its tasks elsewhere and
    the store equals the serial one bit for bit."""
    import psutil

    shape = (128, 512, 512)
    raw = make_raw(tmp_path / "v.raw", shape, repeat=16)
    reader = ReaderOptions(format="raw", shape=shape, dtype="uint16")
    ingest(raw, tmp_path / "serial.zarr", reader=reader, preprocess=PreprocessParams(box=3),
           progress=False)
    log = tmp_path / "tasks.log"
    out = tmp_path / "par.zarr"
    env = {**os.environ, "HOLOSTREAM_TASK_LOG": str(log)}
    proc = subprocess.Popen([sys.executable, "-m", "holostream.cli", "-q", "ingest",
                             *raw_args(raw, shape), "--box", "3", "--workers", "2",
                             "-o", str(out)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    parent = psutil.Process(proc.pid)

    def workers() -> list[psutil.Process]:
        try:  # the nannies live in the ingest's process; each spawns one worker process
            return [k for k in parent.children() if "spawn_main" in " ".join(k.cmdline())]
        except psutil.NoSuchProcess:
            return []

    t0 = time.monotonic()
    while not (len(workers()) >= 2 and len(_tasks(log)) >= 1) and proc.poll() is None:
        assert time.monotonic() - t0 < 120, "the ingest did not start its tasks"
        time.sleep(0.005)
    assert proc.poll() is None, "the ingest finished before a worker could be killed"
    workers()[0].kill()
    before = len(_tasks(log))
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert_same_store(tmp_path / "serial.zarr", out)
    assert before < 8, "every task had finished before the kill"
    assert len(set(_tasks(log))) == 8  # every task ran, some maybe twice
