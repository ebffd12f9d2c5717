"""Measure ``holostream ingest`` on a large raw volume: peak memory and throughput, against
a same-run baseline that only copies the planes into a Zarr array.

    python scripts/bench_ingest.py [--shape 512,1024,1024] [--repeat-planes 4]
        [--raw FILE] [--workdir DIR] [--runs 1] [--keep]
        [--scale [--workers 2] [--cap 120MiB]] [-- EXTRA INGEST OPTIONS]

Without ``--raw`` a phantom of ``--shape`` (uint16, 1 GiB by default) is generated plane
by plane with ``scripts/make_phantom.py`` (which see for ``--repeat-planes``). Then, each
in its own process, measured from the operating system (``wait4``: wall time, CPU time,
peak RSS of that process alone):

- baseline: read the raw file plane by plane (seek + readinto) and write the same planes,
  unchanged, to a Zarr v3 array with the store's chunks (one plane) and compressor
  (Blosc lz4 + shuffle); nothing else;
- ingest: ``python -m holostream.cli -q ingest RAW --format raw --shape ... -o OUT``
  (plus the extra options), i.e. the whole pipeline: reader, stages, histogram,
  content key, publish.

With ``--scale``, also (issue 5): the same ingest with ``--workers N`` (a local Dask
cluster; its wall time includes starting the cluster, printed apart) as a ratio to the
serial one, checked to give the same content key; and a capped ingest
(``--memory-limit CAP``) with its peak RSS against the cap.

Throughput is input bytes / wall time, in MB/s (10^6 bytes). The raw file was just
written, so both read it from the page cache: the numbers are the processing cost, not
the disk's. With ``--runs N`` the runs alternate and the fastest of each is reported.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SCRIPTS = Path(__file__).resolve().parent


@dataclass
class Run:
    """One measured child process."""

    wall_s: float
    cpu_s: float
    peak_rss: int  # bytes

    def mbps(self, nbytes: int) -> float:
        return nbytes / 1e6 / self.wall_s


#: waits for its command and writes "exit-code peak-rss-KiB cpu-seconds" to argv[1]. A child's
#: ru_maxrss counts the memory of the process it was forked from (Linux keeps the larger of
#: the old and new image's peaks at exec), so the measured process is started by this small
#: fresh interpreter (about 10 MiB), never by a parent holding a volume.
LAUNCHER = (
    "import os, subprocess, sys\n"
    "p = subprocess.Popen(sys.argv[2:])\n"
    "_, status, u = os.wait4(p.pid, 0)\n"
    "with open(sys.argv[1], 'w') as f:\n"
    "    f.write(f'{os.waitstatus_to_exitcode(status)} {u.ru_maxrss} {u.ru_utime + u.ru_stime}')\n"
)


def run_measured(cmd: list[str], report: Path) -> Run:
    """Run ``cmd``; its wall time, CPU time and peak RSS (``wait4`` in a small launcher)."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-I", "-S", "-c", LAUNCHER, str(report), *cmd],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    wall = time.perf_counter() - t0
    rc, maxrss_kib, cpu = report.read_text().split()
    if proc.returncode != 0 or int(rc) != 0:
        sys.stdout.write(proc.stdout.decode(errors="replace"))
        raise SystemExit(f"bench_ingest: {' '.join(cmd[:4])} ... failed ({rc})")
    return Run(wall, float(cpu), int(maxrss_kib) * 1024)  # Linux reports KiB


def copy_planes(raw: Path, out: Path, shape: tuple[int, int, int], dtype: str) -> None:
    """The baseline: planes of ``raw`` into a Zarr array, unchanged (runs in a child)."""
    import zarr
    from zarr.codecs import BloscCodec

    dt = np.dtype(dtype)
    arr = zarr.create_array(store=str(out), shape=shape, chunks=(1, *shape[1:]), dtype=dt,
                            fill_value=0, dimension_names=("z", "y", "x"),
                            compressors=[BloscCodec(cname="lz4", clevel=5, shuffle="shuffle",
                                                    typesize=dt.itemsize)])
    plane = np.empty(shape[1:], dt)
    with raw.open("rb") as f:
        for k in range(shape[0]):
            f.seek(k * plane.nbytes)
            if f.readinto(memoryview(plane).cast("B")) != plane.nbytes:
                raise SystemExit(f"{raw}: truncated at plane {k}")
            arr[k] = plane


def _du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def _key(store: Path) -> str:
    import json

    return json.loads((store / "zarr.json").read_text())["attributes"]["content_key"]


def cluster_start_s(workers: int) -> float:
    """Wall time to start and stop a LocalCluster of ``workers`` (in a child)."""
    code = ("from holostream.execute import cluster_client\n"
            "from holostream.params import Execution\n"
            f"with cluster_client(Execution(workers={workers})): pass\n")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def scale_runs(ingest_cmd: list[str], store_out: Path, work: Path, serial: Run, nbytes: int,
               workers: int, cap: str) -> None:
    """The --workers and --memory-limit runs of issue 5, against the serial ingest."""
    from holostream.store.limits import parse_byte_size

    mib = 1 << 20
    key = _key(store_out)
    par_out = work / "par.zarr"
    cmd = [*ingest_cmd[:ingest_cmd.index("-o")], "-o", str(par_out), "--workers", str(workers)]
    shutil.rmtree(par_out, ignore_errors=True)
    par = run_measured(cmd, work / "rusage")
    start = cluster_start_s(workers)
    same = _key(par_out) == key
    print(f"ingest --workers {workers}: {par.wall_s:.2f} s wall (of which ~{start:.1f} s "
          f"starting the cluster), {par.mbps(nbytes):.0f} MB/s; content key "
          f"{'identical' if same else 'DIFFERENT'}")
    print(f"ratio --workers {workers} / serial wall time: {par.wall_s / serial.wall_s:.2f}x "
          f"({(par.wall_s - start) / serial.wall_s:.2f}x without the cluster start)")
    shutil.rmtree(par_out, ignore_errors=True)
    cap_out = work / "cap.zarr"
    cmd = [*ingest_cmd[:ingest_cmd.index("-o")], "-o", str(cap_out), "--memory-limit", cap]
    capped = run_measured(cmd, work / "rusage")
    limit = parse_byte_size(cap)
    print(f"ingest --memory-limit {cap}: {capped.wall_s:.2f} s wall, peak RSS "
          f"{capped.peak_rss / mib:.1f} MiB ({capped.peak_rss / limit:.0%} of the cap); "
          f"content key {'identical' if _key(cap_out) == key else 'DIFFERENT'}")
    shutil.rmtree(cap_out, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--copy-planes"]:  # the baseline child
        raw, out, shape, dtype = argv[1:5]
        copy_planes(Path(raw), Path(out), tuple(int(v) for v in shape.split(",")), dtype)
        return 0
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shape", default="512,1024,1024", help="Z,Y,X of the volume")
    ap.add_argument("--repeat-planes", type=int, default=4,
                    help="phantom planes repeated N times (generation speed only)")
    ap.add_argument("--raw", type=Path, help="an existing uint16 raw file of --shape to use")
    ap.add_argument("--workdir", type=Path, help="folder for the files (default: a temp dir)")
    ap.add_argument("--runs", type=int, default=1, help="alternating runs; fastest reported")
    ap.add_argument("--keep", action="store_true", help="keep the generated files")
    ap.add_argument("--scale", action="store_true", help="also --workers and a capped ingest")
    ap.add_argument("--workers", type=int, default=2, help="workers of the --scale run")
    ap.add_argument("--cap", default="120MiB", help="--memory-limit of the --scale run")
    args = ap.parse_args(argv)
    shape = tuple(int(v) for v in args.shape.split(","))
    if len(shape) != 3 or args.runs < 1:
        raise SystemExit("bench_ingest: --shape needs Z,Y,X and --runs >= 1")
    work = Path(tempfile.mkdtemp(prefix="bench-ingest-", dir=args.workdir))
    try:
        raw = args.raw
        if raw is None:
            sys.path.insert(0, str(SCRIPTS))
            from make_phantom import phantom_source, write_raw

            raw = work / "phantom.raw"
            t0 = time.perf_counter()
            write_raw(phantom_source(shape, repeat=args.repeat_planes), raw)
            print(f"generated {raw.name}: {args.shape} uint16 phantom (planes repeated "
                  f"{args.repeat_planes}x) in {time.perf_counter() - t0:.1f} s")
        nbytes = int(np.prod(shape)) * 2
        if raw.stat().st_size < nbytes:
            raise SystemExit(f"bench_ingest: {raw} is smaller than {args.shape} uint16")
        copy_out, store_out = work / "copy.zarr", work / "ingest.zarr"
        base_cmd = [sys.executable, str(Path(__file__).resolve()), "--copy-planes", str(raw),
                    str(copy_out), args.shape, "uint16"]
        ingest_cmd = [sys.executable, "-m", "holostream.cli", "-q", "ingest", str(raw),
                      "--format", "raw", "--shape", args.shape, "--dtype", "uint16",
                      "-o", str(store_out), *extra]
        base: Run | None = None
        ing: Run | None = None
        for _ in range(args.runs):
            for path in (copy_out, store_out):
                shutil.rmtree(path, ignore_errors=True)
            b = run_measured(base_cmd, work / "rusage")
            i = run_measured(ingest_cmd, work / "rusage")
            base = b if base is None or b.wall_s < base.wall_s else base
            ing = i if ing is None or i.wall_s < ing.wall_s else ing
        assert base is not None and ing is not None
        mib = 1 << 20
        print(f"input: {raw.name}, {args.shape} uint16, {nbytes / mib:.0f} MiB "
              f"({nbytes / 1e9:.3f} GB); {os.cpu_count()} cores; runs: {args.runs}")
        print(f"ingest   (holostream ingest{' ' + ' '.join(extra) if extra else ''}): "
              f"{ing.wall_s:.2f} s wall, {ing.cpu_s:.2f} s CPU, "
              f"{ing.mbps(nbytes):.0f} MB/s, peak RSS {ing.peak_rss / mib:.1f} MiB, "
              f"store {_du(store_out) / mib:.0f} MiB")
        print(f"baseline (read planes, write to zarr lz4, no processing): "
              f"{base.wall_s:.2f} s wall, {base.cpu_s:.2f} s CPU, "
              f"{base.mbps(nbytes):.0f} MB/s, peak RSS {base.peak_rss / mib:.1f} MiB, "
              f"array {_du(copy_out) / mib:.0f} MiB")
        print(f"ratio ingest / baseline wall time: {ing.wall_s / base.wall_s:.2f}x "
              f"(throughput {ing.mbps(nbytes) / base.mbps(nbytes):.0%} of the baseline)")
        if args.scale:
            scale_runs(ingest_cmd, store_out, work, ing, nbytes, args.workers, args.cap)
    finally:
        if args.keep:
            print(f"files kept in {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
