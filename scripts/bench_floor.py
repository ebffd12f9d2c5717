"""The sweep kernel against this machine's floor for the same arithmetic (issue 16, goal 3).

Two figures, measured alternately in one process (best of ``--repeat``, wall and process
CPU over all threads, with the 1-minute load average):

- **the kernel**: :func:`holostream.raycast.kernel.render_in_memory` on the reference job's
  arrays (the classified store of ``scripts/bench_vs_vtk.py``: the CT head at 0.8 mm in HU,
  ``ct-bone`` mapping, tissue colours and shading, 100 views 256 wide, S = 2, slabs of
  ``SLAB_PLANES``), timed by ``scripts/bench_kernel.py``'s ``bench_holostream``; its
  composited samples (opacity > 0 on live rays) per second and CPU ns per composited sample;
- **the floor**: :func:`floor_sweep`, a minimal numba kernel that does only what every
  composited sample needs — the ray's x, the bilinear opacity of four voxels, the opacity
  correction ``1 − exp(e·log(1 − α))``, the bilinear colour of four voxels × 3 channels read
  from a precomputed float32 colour volume, front-to-back compositing with float32
  rounding — in the most cache-friendly order (row, plane pair, view, depth, column), on a
  volume of the same shape whose every voxel has opacity in (0, 0.004] (so every in-volume
  sample is composited and no ray terminates), for ``--floor-views`` views. No skipping,
  no shading, no per-view colour cache: what is left of the kernel's cost beyond this is
  skipping empty space and terminated rays, per-view shading and bookkeeping.

    python scripts/bench_floor.py [--repeat 3] [--threads N] [--floor-views 10]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numba
import numpy as np
from numba import njit, prange

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_kernel import bench_holostream  # noqa: E402
from bench_startup import DATA, ROOT, make_store  # noqa: E402

from holostream.params import render_params  # noqa: E402
from holostream.raycast.camera import make_camera  # noqa: E402
from holostream.raycast.kernel import render_in_memory  # noqa: E402
from holostream.store.volume import open_volume  # noqa: E402


@njit(cache=True, parallel=True, error_model="numpy")
def floor_sweep(opac, colour, x0, dx, dxdz, path, z_c, sz, sx, s_per, a_max, color,
                coverage):  # noqa: ANN001
    """Composite every sample of every ray through ``opac`` (Z, Y, X) float32 with colours
    ``colour`` (Z, Y, X, 3) float32 into ``color`` (V, Y, W, 3) / ``coverage`` (V, Y, W):
    the kernel's formulas (module docstring of holostream.raycast.kernel) without any
    skipping. Returns the number of samples composited."""
    n_views, n_rows, width = coverage.shape
    nz, _, nx = opac.shape
    counts = np.zeros(n_rows, dtype=np.int64)
    for r in prange(n_rows):
        n = 0
        for k in range(nz - 1):
            for v in range(n_views):
                expo = path[v] / s_per
                for j in range(k * s_per, (k + 1) * s_per):
                    w = (j - k * s_per) / s_per
                    base = x0[v] + ((j / s_per) * sz - z_c) * dxdz[v]
                    for c in range(width):
                        acc = np.float64(coverage[v, r, c])
                        if acc >= a_max:
                            continue
                        fx = (base + c * dx[v]) / sx
                        i = math.floor(fx)
                        if i < 0 or i + 1 >= nx:
                            continue
                        f = fx - i
                        alpha = ((1.0 - w) * ((1.0 - f) * opac[k, r, i] + f * opac[k, r, i + 1])
                                 + w * ((1.0 - f) * opac[k + 1, r, i] + f * opac[k + 1, r, i + 1]))
                        if alpha <= 0.0:
                            continue
                        alpha_s = 1.0 - math.exp(expo * math.log(1.0 - alpha))
                        t = (1.0 - acc) * alpha_s
                        for ch in range(3):
                            cs = ((1.0 - w) * ((1.0 - f) * colour[k, r, i, ch]
                                               + f * colour[k, r, i + 1, ch])
                                  + w * ((1.0 - f) * colour[k + 1, r, i, ch]
                                         + f * colour[k + 1, r, i + 1, ch]))
                            color[v, r, c, ch] = np.float32(color[v, r, c, ch] + t * cs)
                        coverage[v, r, c] = np.float32(acc + t)
                        n += 1
        counts[r] = n
    return counts.sum()


def bench_floor(shape, spacing, cam, s_per, repeat):
    """Best wall and CPU times of :func:`floor_sweep` over ``cam``'s views, and its count."""
    rng = np.random.default_rng(16)
    opac = (rng.random(shape, dtype=np.float32) * np.float32(0.004) + np.float32(1e-6))
    colour = rng.random((*shape, 3), dtype=np.float32)
    sz, _, sx = spacing
    args = (cam.x0, cam.dx, cam.dxdz, cam.path, float(cam.z_c), float(sz), float(sx), s_per,
            0.98)
    tiny = (slice(0, 3), slice(0, 2))
    floor_sweep(opac[tiny], colour[tiny], *args, np.zeros((1, 2, cam.width, 3), np.float32),
                np.zeros((1, 2, cam.width), np.float32))  # compile or cache load
    best, cpu, count = math.inf, math.inf, 0
    for _ in range(repeat):
        color = np.zeros((cam.views, shape[1], cam.width, 3), np.float32)
        coverage = np.zeros((cam.views, shape[1], cam.width), np.float32)
        t0, c0 = time.perf_counter(), time.process_time()
        count = int(floor_sweep(opac, colour, *args, color, coverage))
        best = min(best, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return best, cpu, count


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", type=int, help="numba threads (default: all)")
    ap.add_argument("--views", type=int, default=100)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--floor-views", type=int, default=10)
    ap.add_argument("--scratch", type=Path, default=Path("/tmp/bench_vs_vtk"))
    ap.add_argument("--data", type=Path, default=DATA)
    args = ap.parse_args()
    if args.threads:
        numba.set_num_threads(args.threads)
    store = open_volume(make_store(ROOT, args.scratch, args.data))
    opacity = np.asarray(store.array("opacity")[:])
    grad = np.asarray(store.array("gradient")[:])
    data = np.asarray(store.array("data")[:])
    params, _ = render_params("ct-bone", views=args.views, width=args.width)
    s_per = params.samples_per_voxel
    cam = make_camera(store, params)
    floor_cam = cam.select(range(0, cam.views, max(1, cam.views // args.floor_views)))

    def render(op, gr, occ, sp, camera, shading, **kw):  # noqa: ANN001, ANN003
        """render_in_memory with the tissue colours' data values of the same planes/rows."""
        return render_in_memory(op, gr, occ, sp, camera, shading,
                                data=data[:op.shape[0], :op.shape[1]], **kw)

    threads = numba.get_num_threads()
    print(f"volume {opacity.shape}, {cam.views} views {cam.width}×{cam.height}, S={s_per}, "
          f"{threads} numba threads; best of {args.repeat}, alternating")
    kern, floor = [], []
    for _ in range(args.repeat):
        wall, cpu, _, samples = bench_holostream(opacity, grad, store.spacing, cam,
                                                 params.shading, params.slab, 1, render)
        kern.append((wall, cpu, samples, os.getloadavg()[0]))
        f_wall, f_cpu, f_count = bench_floor(opacity.shape, store.spacing, floor_cam, s_per, 1)
        floor.append((f_wall, f_cpu, f_count, os.getloadavg()[0]))
    kw, kc = min(k[0] for k in kern), min(k[1] for k in kern)
    fw, fc = min(f[0] for f in floor), min(f[1] for f in floor)
    ks, fs = kern[0][2], floor[0][2]
    print(f"{'':<8}{'samples':>11}{'wall s':>9}{'CPU s':>8}{'samples/s':>11}"
          f"{'ns/sample wall':>16}{'CPU ns/sample':>15}{'loads':>14}")
    for name, n, w, c, runs in (("kernel", ks, kw, kc, kern), ("floor", fs, fw, fc, floor)):
        print(f"{name:<8}{n:>11.3e}{w:>9.3f}{c:>8.3f}{n / w:>11.3e}{w / n * 1e9:>16.2f}"
              f"{c / n * 1e9:>15.2f}{'  ' + '/'.join(f'{r[3]:.1f}' for r in runs):>14}")
    print(f"kernel / floor per composited sample: {(kw / ks) / (fw / fs):.2f} (wall), "
          f"{(kc / ks) / (fc / fs):.2f} (CPU)   aim <= 3")


if __name__ == "__main__":
    main()
