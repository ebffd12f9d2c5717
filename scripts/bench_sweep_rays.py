"""A/B benchmark of the general sweep's kernel (:mod:`holostream.raycast.sweep_rays`):
copies of the module loaded side by side in one process, alternating, best of N.

The job: the CT head store of ``scripts/bench_parallax.py`` (``--store``, classified with
``thesis-skull``), its opacity, gradient and occupancy read into memory once; a grid of
perspective views (``--grid NxM``, default 4x4, ``--width`` 256), rendered by each
variant's ``render_rays_in_memory`` (slabs of 16, S = 2, ``thesis-skull`` shading) on
``--threads`` numba threads (default 1: the steadiest on a shared machine). Printed per
variant: best and median process CPU seconds, the ratio of the best to the first
variant's, and whether its frames equal the first variant's bit for bit (else the largest
difference). Variants are files (e.g. ``git show main:holostream/raycast/sweep_rays.py >
/tmp/old.py``); numba caches each next to its file.

    python scripts/bench_sweep_rays.py --store DIR/ct-head.zarr [--grid 4x4] [--repeat 3]
        [--threads 1] [--width 256] holostream/raycast/sweep_rays.py /tmp/old.py ...
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import time
from pathlib import Path
from types import ModuleType

import numba
import numpy as np

from holostream.params import PrinterGeometry
from holostream.raycast import sweep_rays
from holostream.raycast.rays import view_grid
from holostream.raycast.shading import Shading
from holostream.store.volume import open_volume


def load(path: Path) -> ModuleType:
    """Import a copy of sweep_rays.py under a name of its own (the package's own file as
    ``holostream.raycast.sweep_rays``: numba's cache records the module's name)."""
    if path.resolve() == Path(sweep_rays.__file__).resolve():
        return sweep_rays
    name = "sweep_variant_" + path.stem
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        sys.exit(f"bench_sweep_rays: cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variants", nargs="+", type=Path, help="copies of sweep_rays.py")
    ap.add_argument("--store", type=Path, required=True, help="classified CT head store")
    ap.add_argument("--grid", default="4x4", help="N horizontal x M vertical views")
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    n, m = (int(v) for v in args.grid.lower().split("x"))
    numba.set_num_threads(args.threads)
    modules = [load(p) for p in args.variants]
    store = open_volume(args.store)
    opacity = np.asarray(store.array("opacity")[:]).astype(np.float32)
    gradient = np.asarray(store.array("gradient")[:]).astype(np.float32)
    occupancy = np.asarray(store.array("occupancy")[:])
    spacing = store.spacing
    geometry = PrinterGeometry()
    cam = view_grid(geometry, (m, n), store.shape, spacing, family="perspective",
                    width=args.width)
    shading = Shading.preset("thesis-skull")
    tiny = view_grid(geometry, (1, 2), (3, 4, 5), (1.0, 1.0, 1.0), family="perspective",
                     width=3)
    for module in modules:  # compile or load each variant's cache first
        module.render_rays_in_memory(np.zeros((3, 4, 5), np.float32),
                                     np.zeros((3, 4, 5, 3), np.float32), None,
                                     (1.0, 1.0, 1.0), tiny, shading)
    times: list[list[float]] = [[] for _ in modules]
    frames: list[tuple[np.ndarray, np.ndarray]] = []
    for rep in range(args.repeat):
        for i, module in enumerate(modules):
            c0 = time.process_time()
            out = module.render_rays_in_memory(opacity, gradient, occupancy, spacing, cam,
                                               shading, 2, slab=16)
            times[i].append(time.process_time() - c0)
            if rep == 0:
                frames.append(out)
    print(f"{cam.views} perspective views of {cam.width}×{cam.height}, {args.threads} "
          f"thread(s), best of {args.repeat}, CPU s; load average {os.getloadavg()[0]:.1f}")
    best0 = min(times[0])
    for i, path in enumerate(args.variants):
        (color, cov), (c0, v0) = frames[i], frames[0]
        same = np.array_equal(color, c0) and np.array_equal(cov, v0)
        diff = max(float(np.abs(color - c0).max()), float(np.abs(cov - v0).max()))
        print(f"  {str(path):40s} best {min(times[i]):7.3f}  median "
              f"{sorted(times[i])[len(times[i]) // 2]:7.3f}  ratio {min(times[i]) / best0:.3f}  "
              + ("bit-identical" if same else f"differs, max {diff:.2e}"))


if __name__ == "__main__":
    main()
