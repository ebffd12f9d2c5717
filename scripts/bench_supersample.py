"""What ``--supersample N`` costs and what it does to silhouettes, on the real CT head.

The CT head of ``../shared/data/ct-head-quarter`` is ingested as the README does (0.8 mm
isotropic voxels, turned to face the viewer with ``--axes y,z,x``), classified with the
``thesis-skull`` mapping, and rendered by :func:`holostream.api.render` with
``--supersample 1, 2, 4`` (``--views`` stereogram views, the printer's default width)
in this process, after one warm-up render (numba's compile or cache load), in
``--repeat`` rounds of N = 1, 2, 4. Printed per N: the render's wall time and the
process's CPU time (all threads; each the best of the rounds) and their ratios to
N = 1 measured in the same run; the share of pixels with partial coverage
``0 < A < 1`` (jagged silhouettes have few: a pixel is either hit or not), of all
pixels and of the covered ones, and with ``0.02 < A < 0.98`` (not counting rays
stopped at ``a_max`` = 0.98 or barely touched); and the largest difference from the
N = 4 frames in 8-bit levels of coverage.

The machine is shared: compare the ratios printed within one run, never absolute times.

    python scripts/bench_supersample.py [--data ../shared/data] [--views 25] [--repeat 3]
        [--work DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
NS = (1, 2, 4)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--views", type=int, default=25)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--work", type=Path, default=None, help="scratch folder (default: a temp)")
    args = ap.parse_args()

    from holostream import api
    from holostream.params import ingest_params

    work = Path(tempfile.mkdtemp(dir=args.work))
    try:
        store = work / "head.zarr"
        api.ingest(args.data / "ct-head-quarter", store, ingest_params(
            format="raw-slices", shape=(64, 64), dtype="uint16",
            input_spacing=(1.5, 3.2, 3.2), isotropic=0.8, axes="y,z,x"), progress=False)
        params, cparams = api.render_params("thesis-skull", views=args.views)
        api.classify(store, cparams, progress=False)
        warm, _ = api.render_params("thesis-skull", views=3)
        api.render(store, work / "warm.zarr", warm, progress=False)
        vol = api.open_volume(store)
        print(f"CT head (ct-head-quarter), 0.8 mm isotropic, --axes y,z,x: "
              f"{' x '.join(map(str, vol.shape))} voxels, thesis-skull, {args.views} views")
        best = {n: float("inf") for n in NS}
        cpu = {n: float("inf") for n in NS}
        coverage = {}
        for r in range(args.repeat):  # rounds of N = 1, 2, 4: load changes hit all alike
            for n in NS:
                out = work / f"n{n}-{r}.zarr"
                t0, c0 = time.perf_counter(), time.process_time()
                frames = api.render(store, out, dataclasses.replace(params, supersample=n),
                                    progress=False)
                best[n] = min(best[n], time.perf_counter() - t0)
                cpu[n] = min(cpu[n], time.process_time() - c0)
                coverage[n] = np.asarray(frames.coverage[:])
                shutil.rmtree(out)
        rows = [(n, best[n], coverage[n]) for n in NS]
        base, cpu_base = rows[0][1], cpu[1]
        print(f"{'N':>3}{'frames':>16}{'time s':>9}{'ratio':>7}{'cpu s':>8}{'ratio':>7}"
              f"{'0<A<1':>9}"
              f"{'of covered':>12}{'.02<A<.98':>11}{'max |A-A4|':>12}")
        for n, seconds, a in rows:
            partial = (a > 0) & (a < 1)
            covered = a > 0
            edge = (a > 0.02) & (a < 0.98)
            diff = 255 * float(np.abs(a - coverage[4]).max())
            v, h, w = a.shape
            print(f"{n:>3}{f'{v} x {h} x {w}':>16}{seconds:>9.2f}{seconds / base:>7.2f}"
                  f"{cpu[n]:>8.2f}{cpu[n] / cpu_base:>7.2f}"
                  f"{100 * partial.mean():>8.2f}%{100 * partial.sum() / covered.sum():>11.2f}%"
                  f"{100 * edge.mean():>10.2f}%{diff:>12.1f}")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
