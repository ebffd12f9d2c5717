"""Ingest streams: a 1 GiB volume goes through ``holostream ingest`` in a child process
whose peak resident memory, as the operating system reports it, stays under 200 MB.

The volume (512 x 1024 x 1024 uint16 = 1 GiB) is written plane by plane by
``scripts/make_phantom.py``, each of 32 phantom planes 16 times (``--repeat-planes 16``)
to keep the generation to a couple of seconds on a 2-core machine: the ingest reads,
hashes, counts and compresses every plane whatever it holds. Both files are deleted
afterwards.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import zarr
from memtools import run_with_peak

ROOT = Path(__file__).resolve().parent.parent
SHAPE = (512, 1024, 1024)
#: the bound asserted on the ingest process's peak RSS (bytes); the input is 5x larger
PEAK_LIMIT = 200 * 10**6


def run_with_peak_rss(cmd: list[str], report: Path) -> tuple[int, int, str]:
    """Run ``python -m MODULE ARGS`` (``cmd``); ``(exit code, peak RSS in bytes of that
    process alone from its VmHWM, its output)``."""
    assert cmd[0] == sys.executable and cmd[1] in ("-m", "-c")
    kw = {"module": cmd[2]} if cmd[1] == "-m" else {"code": cmd[2]}
    rc, peak, out, err = run_with_peak(report, args=cmd[3:], **kw)
    return rc, peak, out + err


def test_ingest_of_1_gib_stays_under_200_mb(tmp_path: Path) -> None:
    raw, store = tmp_path / "phantom.raw", tmp_path / "phantom.zarr"
    shape = ",".join(map(str, SHAPE))
    try:
        gen = subprocess.run([sys.executable, str(ROOT / "scripts" / "make_phantom.py"), raw,
                              "--shape", shape, "--repeat-planes", "16"],
                             capture_output=True, text=True, timeout=600)
        assert gen.returncode == 0, gen.stderr
        nbytes = int(np.prod(SHAPE)) * 2
        assert raw.stat().st_size == nbytes == 1 << 30
        assert nbytes > 5 * PEAK_LIMIT

        rc, peak, output = run_with_peak_rss(
            [sys.executable, "-m", "holostream.cli", "-q", "ingest", str(raw), "--format", "raw",
             "--shape", shape, "--dtype", "uint16", "--input-spacing", "0.4,0.2,0.2",
             "-o", str(store)], tmp_path / "rusage")
        assert rc == 0, output
        assert peak < PEAK_LIMIT, f"ingest peak RSS {peak / 2**20:.0f} MiB"

        data = zarr.open_group(store, mode="r")["data"]
        assert data.shape == SHAPE and data.dtype == np.uint16
        plane_bytes = SHAPE[1] * SHAPE[2] * 2
        with raw.open("rb") as f:
            for k in (0, 255, 511):  # spot checks, plane by plane
                f.seek(k * plane_bytes)
                want = np.frombuffer(f.read(plane_bytes), "<u2").reshape(SHAPE[1:])
                np.testing.assert_array_equal(data[k], want)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["phantom.raw", "phantom.zarr",
                                                               "rusage"]
    finally:
        raw.unlink(missing_ok=True)
        shutil.rmtree(store, ignore_errors=True)


def test_peak_rss_is_the_measured_process_alone(tmp_path: Path) -> None:
    """The instrument: it sees a child's 256 MiB, and not this process's own memory."""
    hold = np.ones(256 << 17)  # 256 MiB resident here, while the children run
    report = tmp_path / "rusage"
    rc, small, _ = run_with_peak_rss([sys.executable, "-c", "pass"], report)
    assert rc == 0 and small < 64 << 20
    rc, big, _ = run_with_peak_rss(
        [sys.executable, "-c", "import numpy; a = numpy.ones(256 << 17); a.sum()"], report)
    assert rc == 0 and big > 256 << 20
    assert hold.sum() == hold.size
