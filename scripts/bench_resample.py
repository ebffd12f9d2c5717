"""Resampling benchmark: time and held memory of nearest / linear / cubic resampling,
streamed plane by plane, as ratios to linear measured in the same run.

    python scripts/bench_resample.py [--planes 64] [--size 256] [--factor 2]

A smooth generated volume (``planes`` x ``size`` x ``size`` float32 at 2 mm x 1 mm x
1 mm) is resampled along z to ``2 / factor`` mm, and separately in-plane to
``1 / factor`` mm, draining every output plane. Times are the best of three runs;
"held" is the stage's planes kept between reads, from the ingest memory model
(``holostream.store.ingest_tasks.working_set``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy import ndimage

from holostream.store.ingest_tasks import working_set
from holostream.store.preprocess.resample import INTERPOLATIONS, InplaneResample, ZResample
from holostream.store.source import ArraySource, Geometry


def drain(stage) -> float:
    t = time.perf_counter()
    for k in range(stage.shape[0]):
        stage.read_plane(k)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planes", type=int, default=64)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--factor", type=float, default=2.0)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    vol = ndimage.gaussian_filter(rng.random((args.planes, args.size, args.size)), 2.0)
    vol = (vol * 1000).astype(np.float32)
    g = Geometry(spacing=(2.0, 1.0, 1.0))
    print(f"volume {vol.shape} float32, upsampling x{args.factor:g}")
    print(f"{'stage':<8} {'interp':<8} {'seconds':>8} {'/linear':>8} {'model MiB':>10}")
    for name, make in (
            ("z", lambda i: ZResample(ArraySource(vol, g), 2.0 / args.factor,
                                      interpolation=i)),
            ("in-plane", lambda i: InplaneResample(ArraySource(vol[:16], g),
                                                   spacing=(1 / args.factor,) * 2,
                                                   interpolation=i))):
        base = None
        for interp in ("linear", *[i for i in INTERPOLATIONS if i != "linear"]):
            best = min(drain(make(interp)) for _ in range(3))
            base = best if base is None else base
            model = working_set(make(interp), 1, 1) / 2 ** 20
            print(f"{name:<8} {interp:<8} {best:8.3f} {best / base:8.2f} {model:10.1f}")


if __name__ == "__main__":
    main()
