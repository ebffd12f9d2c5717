"""Benchmark full-parallax rendering (issue 15): many perspective views in one sweep against
VTK rendering them one at a time, the growth of the sweep's time with the view count, and
a one-step printer's hogel render under a memory limit.

The job: the CT head of ``shared/data/ct-head-quarter`` ingested as the README does (raw
slices, 0.8 mm isotropic: 173 × 253 × 253) and classified with ``thesis-skull``
(``scripts/bench_render.py``'s ``head_store`` and ``classify_store``; reused from
``--workdir``), ``thesis-skull`` shading (one headlight), S = 2.

1. **Perspective grid against VTK**: 16 × 8 = 128 off-axis perspective views
   (:func:`holostream.raycast.rays.view_grid`, the default printer's eye spacing and
   viewing distance), 256 columns × 253 rows, rendered by the general sweep
   (:func:`holostream.raycast.sweep_rays.render_rays_in_memory`, the arrays read from
   the store into memory first) in one sweep, against the same 128 views rendered one at
   a time by VTK's ``vtkFixedPointVolumeRayCastMapper`` (``scripts/bench_kernel.py``'s
   ``bench_vtk``, imported: same mapping with gradient opacity scaled by the store's
   ``g_ref``, Phong coefficients, headlight, sample distance 0.4 mm = sz/S; here with a
   perspective camera at each eye aimed at the image centre with the frustum's vertical
   angle: a symmetric frustum, which costs VTK as much as the off-axis one). Printed: both
   times (wall and process CPU, all threads) and the ratio holostream / VTK (aim ≤ 0.5).
2. **Growth**: the time for 8 × 4 = 32, 16 × 8 = 128 and 32 × 16 = 512 views, and each
   one's ratio to the 32-view time, wall and CPU (linear would be 4 and 16), measured two
   ways. *In memory*: the general sweep over arrays already read (the kernel's work per
   view; the volume is not read). *Whole processes*: what a user runs, ``holostream render
   STORE -o FRAMES --views NxM --camera perspective --preset thesis-skull --width W`` as
   a new process from the classified store (the README's way; cold start: interpreter,
   imports, numba's cache, reading the volume once, planning, writing the frame store),
   so the fixed cost shows (numba's on-disk cache is filled first by a 2 × 2 render, as
   by any earlier run); CPU is the child's user + system time
   (``getrusage(RUSAGE_CHILDREN)``). The OS file cache is not dropped (it is shared).
   The CPU column is the steadier one on a loaded machine.
3. **Hogels**: ``holostream render STORE -o FRAMES --printer one-step.toml --memory-limit
   1GiB`` in a child process for a plate of 64 × 64 hogels of 64 × 64 directions (pitch
   3.2 mm: the plate covers the head; 40° × 40° field of view): wall time, and the
   render process's peak RSS as the OS reports it (``getrusage(RUSAGE_CHILDREN).ru_maxrss``
   in a small process that starts it: see ``PEAK_OF_CHILD``).

The machine is shared: compare the ratios within one run, not absolute times. ``vtk`` is not
a project dependency (``pip install vtk``); without it the VTK lines are skipped.

    python scripts/bench_parallax.py [--workdir DIR] [--no-vtk] [--no-growth] [--no-cli]
        [--no-hogels] [--hogels 64] [--directions 64] [--width 256]
"""

from __future__ import annotations

import argparse
import math
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_kernel import bench_vtk  # noqa: E402
from bench_render import classify_store, head_store  # noqa: E402

from holostream.params import PrinterGeometry  # noqa: E402
from holostream.raycast.rays import view_grid  # noqa: E402
from holostream.raycast.shading import Shading  # noqa: E402
from holostream.raycast.sweep_rays import render_rays_in_memory  # noqa: E402
from holostream.store.volume import open_volume  # noqa: E402

SPV = 2
MIB = 1 << 20
#: run a command and print its peak RSS as the OS reports it (ru_maxrss, kB). A small
#: process forks the render: a child forked from this one (which holds the 512-view
#: frames) would report this process's memory at the fork as its own peak.
PEAK_OF_CHILD = ("import resource, subprocess, sys; r = subprocess.run(sys.argv[1:]).returncode; "
                 "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss); sys.exit(r)")


def sweep(arrays, spacing, cam, shading) -> tuple[float, float, tuple[np.ndarray, np.ndarray]]:
    """One in-memory general sweep of ``cam``'s views: wall and CPU seconds, frames."""
    opacity, gradient, occupancy = arrays
    t0, c0 = time.perf_counter(), time.process_time()
    out = render_rays_in_memory(opacity, gradient, occupancy, spacing, cam, shading, SPV,
                                slab=16)
    return time.perf_counter() - t0, time.process_time() - c0, out


def vtk_perspective(data, spacing, g_ref, cam, shading):
    """VTK's renders of ``cam``'s perspective views, one at a time (bench_kernel.bench_vtk)."""
    d = cam.viewing_distance
    angle = 2.0 * math.degrees(math.atan(cam.height * spacing[1] / 2.0 / d))
    centre = np.array([cam.x_c, cam.y_c, cam.z_c])

    def place(camera, v: int) -> None:
        camera.SetPosition(*cam.eye[v])
        camera.SetFocalPoint(*centre)
        camera.SetViewUp(0.0, -1.0, 0.0)
        camera.SetViewAngle(angle)

    return bench_vtk(data, spacing, g_ref, cam, shading, (cam.width, cam.height), 1,
                     place_view=place, views=cam.views)


def cli_render(store: Path, workdir: Path, n: int, m: int, width: int) -> tuple[float, float]:
    """``holostream render --views NxM --camera perspective`` as a new process: wall
    seconds and the child's CPU seconds (user + system)."""
    out = workdir / f"grid-{n}x{m}.zarr"
    shutil.rmtree(out, ignore_errors=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "holostream.cli", "-q", "render", str(store),
                           "-o", str(out), "--views", f"{n}x{m}", "--camera", "perspective",
                           "--preset", "thesis-skull", "--width", str(width)],
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        sys.exit(f"bench_parallax: render --views {n}x{m} failed: {proc.stderr.strip()}")
    shutil.rmtree(out, ignore_errors=True)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def growth_table(title: str, rows: list[tuple[str, float, float]]) -> None:
    """Print times for 32, 128, 512 views and their ratios to the 32-view time."""
    print(title)
    print(f"  {'views':>12s} {'wall s':>8s} {'CPU s':>8s} {'CPU ms/view':>11s} "
          f"{'wall × 32':>9s} {'CPU × 32':>9s}")
    rows = sorted(rows, key=lambda r: int(r[0].split("×")[0]))
    base, base_cpu = rows[0][1], rows[0][2]
    for name, w, c in rows:
        n, m = (int(v) for v in name.split("×"))
        print(f"  {name + ' = ' + str(n * m):>12s} {w:8.1f} {c:8.1f} "
              f"{c / (n * m) * 1e3:11.0f} {w / base:9.2f} {c / base_cpu:9.2f}")


def hogel_render(store: Path, workdir: Path, hogels: int, directions: int, pitch: float
                 ) -> tuple[float, int, str]:
    """The CLI's hogel render in a child process: wall seconds, the child's peak RSS."""
    printer = workdir / "one-step.toml"
    printer.write_text(f"[hogels]\ncolumns = {hogels}\nrows = {hogels}\npitch = {pitch}\n"
                       f"directions = [{directions}, {directions}]\n"
                       "field_of_view = [40.0, 40.0]\n")
    out = workdir / "hogels.zarr"
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", PEAK_OF_CHILD, sys.executable, "-m",
                           "holostream.cli", "-q", "render", str(store), "-o", str(out),
                           "--printer", str(printer), "--preset", "thesis-skull",
                           "--memory-limit", "1GiB"], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"bench_parallax: hogel render failed: {proc.stderr.strip()}")
    peak = int(proc.stdout.split()[-1]) * 1024  # kB on Linux
    return wall, peak, str(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", type=Path, help="keep and reuse the stores here")
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--no-vtk", action="store_true")
    ap.add_argument("--no-growth", action="store_true")
    ap.add_argument("--no-cli", action="store_true",
                    help="skip the growth measured as whole render processes")
    ap.add_argument("--no-hogels", action="store_true")
    ap.add_argument("--hogels", type=int, default=64, help="hogels per side")
    ap.add_argument("--directions", type=int, default=64, help="directions per side")
    args = ap.parse_args()
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="bench_parallax-"))
    workdir.mkdir(parents=True, exist_ok=True)

    path, t_ingest = head_store(workdir)
    t_class, result = classify_store(path)
    store = open_volume(path)
    nz, ny, nx = store.shape
    spacing = store.spacing
    arrays = tuple(np.asarray(store.array(n)[:]) for n in ("opacity", "gradient", "occupancy"))
    arrays = (arrays[0].astype(np.float32), arrays[1].astype(np.float32), arrays[2])
    print(f"CT head {nz}×{ny}×{nx}, spacing {tuple(round(s, 3) for s in spacing)} mm "
          f"(ingest {t_ingest:.1f} s, classify {t_class:.1f} s), thesis-skull, S={SPV}")
    shading = Shading.preset("thesis-skull")
    geometry = PrinterGeometry()
    import numba

    tiny = view_grid(geometry, (1, 2), (3, 4, 5), (1.0, 1.0, 1.0), family="perspective",
                     width=3)
    render_rays_in_memory(np.zeros((3, 4, 5), np.float32), np.zeros((3, 4, 5, 3), np.float32),
                          None, (1.0, 1.0, 1.0), tiny, shading)  # compile / load the cache
    rows: list[tuple[str, float, float]] = []

    def grid(n: int, m: int):
        return view_grid(geometry, (m, n), store.shape, spacing, family="perspective",
                         width=args.width)

    cam = grid(16, 8)
    wall, cpu, (color, coverage) = sweep(arrays, spacing, cam, shading)
    print(f"holostream general sweep, {cam.views} perspective views of {cam.width}×{cam.height}"
          f", {numba.get_num_threads()} threads: {wall:.1f} s wall "
          f"({wall / cam.views * 1e3:.0f} ms/view), CPU {cpu:.1f} s; coverage max "
          f"{coverage.max():.2f}")
    if not args.no_vtk:
        data = np.asarray(store.array("data")[:])
        out = vtk_perspective(data, spacing, result.g_ref, cam, shading)
        if out is None:
            print("vtk: not installed (pip install vtk): no comparison")
        else:
            v_wall, v_cpu, first, _, version, threads = out
            print(f"vtk {version} vtkFixedPointVolumeRayCastMapper, {threads} threads, the "
                  f"same {cam.views} views one at a time: {v_wall:.1f} s wall "
                  f"({v_wall / cam.views * 1e3:.0f} ms/view), CPU {v_cpu:.1f} s "
                  f"(first render {first:.2f} s, not counted)")
            print(f"ratio holostream/vtk = {wall / v_wall:.2f} (wall), {cpu / v_cpu:.2f} (CPU)"
                  "  [aim ≤ 0.5]")
    if not args.no_growth:
        rows.append(("16×8", wall, cpu))
        for n, m in ((8, 4), (32, 16)):
            w, c, _ = sweep(arrays, spacing, grid(n, m), shading)
            rows.append((f"{n}×{m}", w, c))
        growth_table("growth, in memory (the general sweep over arrays already read; "
                     "perspective, one sweep each):", rows)
    if not args.no_growth and not args.no_cli:
        cli_render(path, workdir, 2, 2, 16)  # fills numba's cache (as any earlier run has)
        cli_rows = []
        for n, m in ((8, 4), (16, 8), (32, 16)):
            w, c = cli_render(path, workdir, n, m, args.width)
            cli_rows.append((f"{n}×{m}", w, c))
        growth_table("growth, whole processes (holostream render STORE --views NxM --camera "
                     "perspective, cold start from the classified store):", cli_rows)
    if not args.no_hogels:
        pitch = round(nx * spacing[2] / args.hogels, 3)
        w, peak, out = hogel_render(path, workdir, args.hogels, args.directions, pitch)
        n = args.hogels * args.hogels
        print(f"hogel render (CLI, --memory-limit 1GiB): {args.hogels}×{args.hogels} hogels of "
              f"{args.directions}×{args.directions} directions, pitch {pitch} mm: {w:.1f} s "
              f"wall ({w / n * 1e3:.1f} ms/hogel), peak RSS {peak / MIB:.0f} MiB ({out})")
    if args.workdir is None:
        shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
