"""Benchmark the sweep kernel on the CT head against VTK's fixed-point ray caster.

Loads ``shared/data/ct-head-quarter`` (93 slices of 64 × 64, 1.5 mm × 3.2 mm × 3.2 mm),
resamples it to ~0.8 mm (174 × 256 × 256, linear), computes central-difference gradients
and ``opacity = min(1, |∇d|/g_ref)·tf(d)`` with the CT-bone mapping, all in memory, then
renders the thesis's 100 stereogram views, 256 columns wide, ``thesis-skull`` shading, S = 2.

Printed figures:
- ``positions/s``: every ray's sample positions (views × rows × columns × (Z−1)·S+1),
  whether the kernel visited them or skipped them as empty or behind terminated rays;
- ``composited/s``: the samples actually interpolated and composited.

Times are the best of ``--repeat`` runs, wall clock and process CPU (all threads); on a
machine shared with other work the CPU ratio is the steadier figure.

If ``vtk`` imports, the same 100 views are rendered offscreen by
``vtkFixedPointVolumeRayCastMapper`` (parallel projection rotated by each view's angle
``atan(s_i)``, which costs VTK as much as a shear; same scalar opacity mapping with
gradient opacity, same Phong coefficients and headlight, sample distance 0.4 mm) and the
time ratio holostream / VTK is printed (goal ≤ 1). VTK's first render, which computes
its gradients, is timed separately and left out, as our gradients are precomputed too.
``vtk`` is not a project dependency: ``pip install vtk`` to compare.

``--against FILE`` compares with another revision of ``kernel.py`` (e.g.
``git show HEAD~1:holostream/raycast/kernel.py > /tmp/kernel_old.py``), loaded into the
same process: the two render the same job in alternation, ``--repeat`` times each, and
the ratio of their best times (wall and CPU) is printed, with whether the frames are
bit-identical. ``--threads 1`` gives the steadiest CPU figures on a shared machine.

    python scripts/bench_kernel.py [--views N] [--slab P] [--png DIR] [--against FILE]
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

from holostream.params import PrinterGeometry
from holostream.raycast.camera import Camera
from holostream.raycast.kernel import occupancy_of, render_in_memory, sample_count
from holostream.raycast.shading import Shading

sys.path.insert(0, str(Path(__file__).resolve().parent))
from vtk_scene import scene  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(os.environ.get("HOLOSTREAM_SHARED_DATA", ROOT.parent / "shared" / "data"))
TF_VALUES = [0.0, 1200.0, 1300.0, 3000.0, 4000.0]
TF_OPACITY = [0.0, 0.0, 1.0, 1.0, 0.0]


def load_head() -> tuple[np.ndarray, tuple[float, float, float]]:
    folder = DATA / "ct-head-quarter"
    if not folder.is_dir():
        sys.exit(f"bench_kernel: {folder} is absent")
    planes = [np.fromfile(folder / f"quarter.{n}", dtype="<u2").reshape(64, 64)
              for n in range(1, 94)]
    raw = np.stack(planes).astype(np.float32)
    spacing = (1.5, 3.2, 3.2)
    factors = [s / 0.8 for s in spacing]
    vol = ndimage.zoom(raw, factors, order=1)
    # zoom maps the end samples onto each other: the true spacing is extent / (n − 1)
    new = tuple(s * (n - 1) / (m - 1) for s, n, m in zip(spacing, raw.shape, vol.shape,
                                                         strict=True))
    return vol, new  # type: ignore[return-value]


def classify(vol: np.ndarray, spacing) -> tuple[np.ndarray, np.ndarray, float]:
    gz, gy, gx = np.gradient(vol, *spacing)
    grad = np.stack([gx, gy, gz], axis=-1).astype(np.float32)
    mag = np.sqrt(gx * gx + gy * gy + gz * gz)
    tf = np.interp(vol, TF_VALUES, TF_OPACITY, left=0.0, right=0.0)
    g_ref = float(np.percentile(mag[tf > 0], 99.5))
    opacity = (np.minimum(1.0, mag / g_ref) * tf).astype(np.float32)
    return opacity, grad, g_ref


def bench_holostream(opacity, grad, spacing, cam, shading, slab, repeat, render=None):
    render = render_in_memory if render is None else render
    occ = occupancy_of(opacity)
    tiny = (slice(0, 3), slice(0, 2))
    render(opacity[tiny], grad[tiny], None, spacing,
           Camera.turntable(0.0, opacity[tiny].shape, spacing), shading)  # compile
    best, cpu, result, stats = math.inf, math.inf, None, {}
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        result = render(opacity, grad, occ, spacing, cam, shading,
                        samples_per_voxel=2, slab=slab, stats=stats)
        best = min(best, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return best, cpu, result, stats["samples"]


def load_kernel(path: Path):
    """Another revision of ``kernel.py``, imported from ``path`` as its own module."""
    spec = importlib.util.spec_from_file_location("kernel_against", path)
    if spec is None or spec.loader is None:
        sys.exit(f"bench_kernel: cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # numba's cache finds the module's globals by name
    spec.loader.exec_module(module)
    return module


def bench_against(path, opacity, grad, spacing, cam, shading, slab, repeat) -> None:
    """This kernel and the one in ``path``, alternately, ``repeat`` rounds; best times."""
    other = load_kernel(path)
    runs = {"this": [math.inf, math.inf], "against": [math.inf, math.inf]}
    frames = {}
    for _ in range(repeat):
        for name, render in (("this", render_in_memory), ("against", other.render_in_memory)):
            wall, cpu, frames[name], _ = bench_holostream(opacity, grad, spacing, cam,
                                                          shading, slab, 1, render)
            runs[name] = [min(runs[name][0], wall), min(runs[name][1], cpu)]
    same = all(np.array_equal(a, b) for a, b in zip(frames["this"], frames["against"],
                                                      strict=True))
    for name, (wall, cpu) in runs.items():
        print(f"  {name:8s} best of {repeat}: {wall:.3f} s wall, {cpu:.3f} s CPU")
    print(f"ratio this/against = {runs['this'][0] / runs['against'][0]:.3f} (wall), "
          f"{runs['this'][1] / runs['against'][1]:.3f} (CPU); frames "
          f"{'bit-identical' if same else 'DIFFER'} ({path})")


def bench_vtk(vol, spacing, g_ref, cam, shading, size, repeat, place_view=None, views=None):
    """VTK's ray caster (``vtk_scene.scene``) on the same views: best of ``repeat`` wall and
    CPU times of the views, the first render's time (with VTK's gradients), the last view,
    VTK's version and threads; ``None`` without ``vtk``. ``place_view(camera, v)`` and
    ``views`` replace the parallel sheared placement (scripts/bench_parallax.py:
    perspective views)."""
    m = shading.material
    sc = scene(vol, spacing, g_ref, size, tf=list(zip(TF_VALUES, TF_OPACITY, strict=True)),
               colours=None, material=(m.k_a, m.k_d, m.k_s, m.n), background=shading.background,
               light_colour=shading.lights[0].colour, viewing_distance=cam.viewing_distance,
               sample_distance=0.4)
    if sc is None:
        return None
    n_views = cam.views if views is None else views
    renderer = sc.window.GetRenderers().GetFirstRenderer()

    def place(v: int) -> None:
        if place_view is None:
            sc.place(cam.shear[v])
            return
        camera = renderer.GetActiveCamera()
        camera.ParallelProjectionOff()
        place_view(camera, v)
        renderer.ResetCameraClippingRange()

    place(n_views // 2)
    t0 = time.perf_counter()
    sc.window.Render()
    first = time.perf_counter() - t0
    elapsed, cpu = math.inf, math.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        for v in range(n_views):
            place(v)
            sc.window.Render()
        elapsed = min(elapsed, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return (elapsed, cpu, first, sc.grab(), sc.vtk.vtkVersion.GetVTKVersion(),
            sc.mapper.GetNumberOfThreads())


def save_png(path: Path, rgb: np.ndarray) -> None:
    from PIL import Image

    Image.fromarray(np.clip(rgb * 255 + 0.5, 0, 255).astype(np.uint8)).save(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=100)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--slab", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--no-vtk", action="store_true")
    ap.add_argument("--threads", type=int, help="numba threads (default: all)")
    ap.add_argument("--against", type=Path,
                    help="another kernel.py to time against this one (skips VTK)")
    ap.add_argument("--png", type=Path, help="write the last view of each renderer here")
    args = ap.parse_args()

    t0 = time.perf_counter()
    vol, spacing = load_head()
    opacity, grad, g_ref = classify(vol, spacing)
    prep = time.perf_counter() - t0
    nz, ny, nx = vol.shape
    print(f"volume {nz}×{ny}×{nx}, spacing {tuple(round(s, 4) for s in spacing)} mm, "
          f"g_ref {g_ref:.1f}/mm, opacity>0 in {np.mean(opacity > 0):.1%} of voxels "
          f"(prepared in {prep:.1f} s)")

    import numba

    if args.threads:
        numba.set_num_threads(args.threads)
    shading = Shading.preset("thesis-skull")
    cam = Camera.stereogram(PrinterGeometry(views=args.views), vol.shape, spacing,
                            width=args.width)
    if args.against:
        print(f"{cam.views} views of {cam.width}×{ny}, S=2, slab {args.slab}, "
              f"{numba.get_num_threads()} threads, alternating:")
        bench_against(args.against, opacity, grad, spacing, cam, shading, args.slab,
                      args.repeat)
        return
    elapsed, cpu, (color, coverage), composited = bench_holostream(
        opacity, grad, spacing, cam, shading, args.slab, args.repeat)
    positions = cam.views * ny * cam.width * sample_count(nz, 2)
    print(f"holostream: {cam.views} views of {cam.width}×{ny}, S=2, slab {args.slab}, "
          f"{numba.get_num_threads()} threads: {elapsed:.2f} s "
          f"({elapsed / cam.views * 1e3:.0f} ms/view), CPU {cpu:.2f} s")
    print(f"  positions/s  {positions / elapsed:.3e}  ({positions:.3e} ray-sample positions)")
    print(f"  composited/s {composited / elapsed:.3e}  ({composited:.3e} samples composited, "
          f"{composited / positions:.1%} of positions)")
    if args.png:
        args.png.mkdir(parents=True, exist_ok=True)
        bg = np.asarray(shading.background)
        v = cam.views - 1
        save_png(args.png / "holostream.png", color[v] + (1 - coverage[v, ..., None]) * bg)
    if args.no_vtk:
        return
    out = bench_vtk(vol, spacing, g_ref, cam, shading, (cam.width, ny), args.repeat)
    if out is None:
        print("vtk: not installed (pip install vtk) — no comparison")
        return
    vtk_time, vtk_cpu, first, shot, version, threads = out
    print(f"vtk {version} vtkFixedPointVolumeRayCastMapper, {threads} threads: "
          f"{vtk_time:.2f} s ({vtk_time / cam.views * 1e3:.0f} ms/view), CPU {vtk_cpu:.2f} s "
          f"(first render, with gradients, {first:.2f} s, not counted)")
    print(f"ratio holostream/vtk = {elapsed / vtk_time:.2f} (wall), "
          f"{cpu / vtk_cpu:.2f} (CPU)")
    if args.png:
        save_png(args.png / "vtk.png", shot[..., :3] / 255.0)


if __name__ == "__main__":
    main()
