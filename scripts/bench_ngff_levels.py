"""What the OME-Zarr levels cost an ingest: time and disk, against an ingest of the same
volume without levels measured in the same run.

    python scripts/bench_ngff_levels.py [--size 256] [--repeat 3]

The volume is the procedural head phantom (uint16), read through the ingest's tasks
in this process; "without levels" sets :data:`holostream.store.ngff.MAX_LEVELS` to 0.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from holostream.phantom import PhantomSource
from holostream.store import ngff
from holostream.store.ingest import ingest


def _bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def _ingest(src: Path, out: Path) -> float:
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    ingest(src, out, progress=False)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    n = args.size
    with tempfile.TemporaryDirectory(prefix="bench-ngff-") as tmp:
        d = Path(tmp)
        ph = PhantomSource((n, n, n))
        np.save(d / "v.npy", np.stack([ph.read_plane(k) for k in range(n)]))
        times: dict[str, list[float]] = {"without levels": [], "with levels": []}
        sizes: dict[str, int] = {}
        default = ngff.MAX_LEVELS
        for _ in range(args.repeat):  # interleaved, so drifting load hits both alike
            for label, levels in (("without levels", 0), ("with levels", default)):
                ngff.MAX_LEVELS = levels
                out = d / f"{levels}.zarr"
                times[label].append(_ingest(d / "v.npy", out))
                sizes[label] = _bytes(out)
        ngff.MAX_LEVELS = default
        shapes = ngff.level_shapes((n, n, n))
        print(f"phantom {n}^3 uint16; levels {', '.join('x'.join(map(str, s)) for s in shapes)}")
        base = min(times["without levels"])
        for label, ts in times.items():
            print(f"  {label:<15} best {min(ts):6.2f} s  ({min(ts) / base:.2f}x)  "
                  f"store {sizes[label] / 2**20:7.1f} MiB "
                  f"({sizes[label] / sizes['without levels']:.3f}x)")


if __name__ == "__main__":
    main()
