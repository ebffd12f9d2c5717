"""Benchmark the renderer over stores (issue 4): volume store → classify → render() → frames.

The reference job: the CT head of ``shared/data/ct-head-quarter`` (93 raw slices of
64 × 64 uint16, 1.5 × 3.2 × 3.2 mm) ingested with holostream's ingest API, resampled to
0.8 mm isotropic voxels (173 × 253 × 253: resampling stops at the last input sample),
classified with the ``thesis-skull`` mapping (gradient, opacity, occupancy in the store), then
rendered by :func:`holostream.raycast.render.render` into a frame store: the thesis's
100 stereogram views, 256 columns wide and as tall as the volume has rows (253), S = 2
samples per voxel, ``thesis-skull`` shading (one headlight).

What is timed, and how:

- classification is run (and timed) beforehand, outside the render's time;
- each render runs in a child process (``--child``), which first renders 3 views of the
  same store (warm-up: numba compile or cache load, not counted), resets its peak RSS
  (``/proc/self/clear_refs``), times the ``render()`` call (wall and process CPU, all
  threads; best of ``--repeat``) and reports its own ``VmHWM`` (peak RSS) from
  ``/proc/self/status`` (``ru_maxrss`` would count the parent; see tests/memtools.py);
- a Dask callback records when each task of the render ran: kernel steps, loads (and how
  much load time no step overlapped), the frame write, setup before the first task;
- ``positions/s``: ray-sample positions (views × rows × columns × ((Z − 1)·S + 1)) per
  second of the render, visited or skipped (as ``scripts/bench_kernel.py`` counts them);
- the in-memory kernel on the same arrays read back from the store (bench_kernel's
  ``bench_holostream``) and VTK's ``vtkFixedPointVolumeRayCastMapper`` on the store's data
  (bench_kernel's ``bench_vtk``: same mapping, gradient opacity scaled by the store's
  ``g_ref``, Phong coefficients, headlight, sample distance sz/S = 0.4 mm, offscreen,
  parallel projection), both in this process;
- the head's render again with ``checkpoint_every=0`` (no per-chain checkpoints), to
  show what checkpointing costs;
- scaling: 25 / 50 / 100 views of the head (the view zone kept at 390 mm: slit width
  3 mm × 100 / N), 100 views of the head at frame widths ``--widths``, and
  128³ / 256³ / 512³ head phantoms (``PhantomSource``, a 200 mm head) at 100 views with
  width = the volume's X; each time with its ratio to the first row.

The machine is shared: compare the ratios printed within one run, never absolute times.

    python scripts/bench_render.py [--repeat N] [--no-vtk] [--no-inmemory] [--no-scaling]
        [--no-checkpoint-compare] [--sizes 128,256,512] [--widths 128,256,512,1024]
        [--workdir DIR (keep and reuse stores)]
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_kernel import DATA, TF_OPACITY, TF_VALUES, bench_holostream, bench_vtk  # noqa: E402

from holostream.params import PrinterGeometry  # noqa: E402
from holostream.raycast.kernel import sample_count  # noqa: E402

HEAD_INPUT_SPACING = (1.5, 3.2, 3.2)
ISOTROPIC = 0.8
SPV = 2
WARMUP_VIEWS = 3
MIB = 1 << 20


def printer(views: int) -> PrinterGeometry:
    """The thesis's printer with ``views`` views over the same 390 mm view zone."""
    return PrinterGeometry(views=views, slit_width=3.0 * 100 / views)


# ---------------------------------------------------------------- child: one timed render

def _vmhwm() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return -1


def _reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _union(intervals: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[tuple[float, float]] = []
    for a, b in sorted(intervals):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def _outside(intervals: list[tuple[float, float]], cover: list[tuple[float, float]]) -> float:
    """Total length of ``intervals`` not covered by the (disjoint, sorted) ``cover``."""
    total = 0.0
    for a, b in _union(intervals):
        inside = sum(max(0.0, min(b, d) - max(a, c)) for c, d in cover)
        total += (b - a) - inside
    return total


def child_main(spec: dict[str, Any]) -> None:
    """Warm up, reset the peak, time ``render()``; print one JSON line."""
    import numba
    from dask.callbacks import Callback

    from holostream.params import RenderParams
    from holostream.raycast.render import render

    out = Path(spec["out"])
    width = spec["width"]
    t0 = time.perf_counter()
    render(spec["store"], out / "warmup.zarr",
           RenderParams(printer=printer(WARMUP_VIEWS), width=width, samples_per_voxel=SPV),
           overwrite=True, progress=False)
    warmup = time.perf_counter() - t0
    shutil.rmtree(out / "warmup.zarr", ignore_errors=True)
    reset = _reset_peak()
    params = RenderParams(printer=printer(spec["views"]), width=width, samples_per_voxel=SPV)
    extra = {} if spec.get("checkpoint_every") is None else \
        {"checkpoint_every": spec["checkpoint_every"]}

    class Timeline(Callback):
        def __init__(self) -> None:
            super().__init__()
            self.start: dict[Any, float] = {}
            self.tasks: list[tuple[str, float, float]] = []

        def _pretask(self, key: Any, dsk: Any, state: Any) -> None:
            self.start[key] = time.perf_counter()

        def _posttask(self, key: Any, result: Any, dsk: Any, state: Any, id: Any) -> None:
            kind = str(key[0] if isinstance(key, tuple) else key).split("-")[0]
            self.tasks.append((kind, self.start.pop(key), time.perf_counter()))

    best: dict[str, Any] = {"wall": math.inf}
    cpu_best = math.inf
    for i in range(spec["repeat"]):
        target = out / f"frames-{i}.zarr"
        timeline = Timeline()
        with timeline:
            t0, c0 = time.perf_counter(), time.process_time()
            frames = render(spec["store"], target, params, overwrite=True, progress=False,
                            **extra)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        cpu_best = min(cpu_best, cpu)
        if wall < best["wall"]:
            tasks = timeline.tasks
            steps = _union([(a, b) for k, a, b in tasks if k == "step"])
            loads = [(a, b) for k, a, b in tasks if k == "load"]

            def busy(kind: str, tasks: list[tuple[str, float, float]] = tasks) -> float:
                return sum(b - a for k, a, b in tasks if k == kind)

            first = min(a for _, a, _ in tasks) if tasks else t0
            last = max(b for _, _, b in tasks) if tasks else t0 + wall
            plan = frames.attrs["plan"]
            best = {
                "wall": wall, "shape": list(frames.shape),
                "plan": {k: plan[k] for k in ("group", "band", "slab", "prefetch", "threads")},
                "chains": math.ceil(plan["views"] / plan["group"])
                * math.ceil(plan["height"] / plan["band"]),
                "setup": first - t0, "tail": t0 + wall - last,
                "step": busy("step"), "load": busy("load"), "loads": len(loads),
                "load_exposed": _outside(loads, steps), "write": busy("write"),
                "checkpoint": busy("checkpoint"), "init": busy("init"),
            }
        shutil.rmtree(target, ignore_errors=True)
    best.update(cpu=cpu_best, warmup=warmup, peak=_vmhwm(), peak_reset=reset,
                threads=numba.get_num_threads())
    print(json.dumps(best))


def run_child(store: Path, workdir: Path, views: int, width: int, repeat: int,
              checkpoint_every: int | None = None) -> dict[str, Any]:
    """One render in a fresh process (see :func:`child_main`): its report."""
    spec = {"store": str(store), "out": str(workdir), "views": views, "width": width,
            "repeat": repeat, "checkpoint_every": checkpoint_every}
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child",
                           json.dumps(spec)], capture_output=True, text=True)
    if proc.returncode:
        sys.exit(f"bench_render: the render child failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------- stores

def head_store(workdir: Path) -> tuple[Path, float]:
    """The CT head ingested (raw slices, isotropic 0.8 mm); reused if already in workdir."""
    from holostream.store.ingest import ingest
    from holostream.store.preprocess import PreprocessParams
    from holostream.store.readers import ReaderOptions

    path = workdir / "ct-head.zarr"
    if path.exists():
        return path, 0.0
    src = DATA / "ct-head-quarter"
    if not src.is_dir():
        sys.exit(f"bench_render: {src} is absent")
    t0 = time.perf_counter()
    ingest(src, path, reader=ReaderOptions(format="raw-slices", shape=(64, 64), dtype="uint16",
                                           spacing=HEAD_INPUT_SPACING),
           preprocess=PreprocessParams(isotropic=ISOTROPIC), progress=False)
    return path, time.perf_counter() - t0


def phantom_store(workdir: Path, n: int) -> tuple[Path, float]:
    from holostream.phantom import PhantomSource
    from holostream.store.ingest import write_volume

    path = workdir / f"phantom-{n}.zarr"
    if path.exists():
        return path, 0.0
    t0 = time.perf_counter()
    write_volume(PhantomSource((n, n, n)), path, progress=False)
    return path, time.perf_counter() - t0


def classify_store(path: Path) -> tuple[float, Any]:
    from holostream.params import ClassifyParams
    from holostream.raycast.derive import classify
    from holostream.raycast.transfer import TransferFunction

    tf = TransferFunction.parse("thesis-skull")
    assert [p[0] for p in tf.points] == TF_VALUES and [p[1] for p in tf.points] == TF_OPACITY
    t0 = time.perf_counter()
    result = classify(path, ClassifyParams(tf=tf), progress=False)
    return time.perf_counter() - t0, result


# ---------------------------------------------------------------- report

def positions(views: int, shape: tuple[int, int, int], width: int) -> int:
    nz, ny, _ = shape
    return views * ny * width * sample_count(nz, SPV)


def describe(r: dict[str, Any], pos: int) -> None:
    plan = r["plan"]
    print(f"  plan: {r['chains']} chain(s) (view group {plan['group']}, band {plan['band']} rows), "
          f"slabs of {plan['slab']}, prefetch {plan['prefetch']}, {plan['threads']} Dask "
          f"threads; numba {r['threads']} threads")
    print(f"  warm-up render of {WARMUP_VIEWS} views (numba compile or cache load, not "
          f"counted): {r['warmup']:.2f} s")
    peak = "since the warm-up (peak reset)" if r["peak_reset"] else "including the warm-up"
    print(f"  render(): {r['wall']:.2f} s wall, CPU {r['cpu']:.2f} s, peak RSS "
          f"{r['peak'] / MIB:.0f} MiB (child's VmHWM {peak})")
    print(f"  positions/s {pos / r['wall']:.3e} ({pos:.3e} ray-sample positions)")
    print(f"  task timeline: setup before the first task {r['setup']:.2f} s; kernel steps "
          f"{r['step']:.2f} s; {r['loads']} loads {r['load']:.2f} s, of which "
          f"{r['load_exposed']:.2f} s with no step running; checkpoints {r['checkpoint']:.2f} s; "
          f"frame write {r['write']:.2f} s; after the last task {r['tail']:.2f} s")


def table(title: str, rows: list[tuple[str, int, dict[str, Any], int]]) -> None:
    print(f"\n{title}")
    print("| job | views | frame W×H | samples/ray | positions | wall s | ×first | CPU s | ×first "
          "| positions/s | peak RSS MiB |")
    print("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    w0, c0 = rows[0][2]["wall"], rows[0][2]["cpu"]
    for label, views, r, pos in rows:
        _, h, w = r["shape"]
        print(f"| {label} | {views} | {w}×{h} | {pos // (views * h * w)} | {pos:.2e} | "
              f"{r['wall']:.2f} | {r['wall'] / w0:.2f} | {r['cpu']:.2f} | {r['cpu'] / c0:.2f} | "
              f"{pos / r['wall']:.2e} | {r['peak'] / MIB:.0f} |")
    print("\nwhere the wall time went (task timeline, s; loads overlap steps unless 'alone'):")
    print("| job | views | wall | setup | kernel steps | loads | loads alone | checkpoints "
          "| frame write | after tasks |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for label, views, r, _ in rows:
        print(f"| {label} | {views} | {r['wall']:.2f} | {r['setup']:.2f} | {r['step']:.2f} | "
              f"{r['load']:.2f} | {r['load_exposed']:.2f} | {r['checkpoint']:.2f} | "
              f"{r['write']:.2f} | {r['tail']:.2f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=100)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=1, help="best of N timed renders")
    ap.add_argument("--no-vtk", action="store_true", help="skip the VTK comparison")
    ap.add_argument("--no-inmemory", action="store_true", help="skip the in-memory kernel")
    ap.add_argument("--no-scaling", action="store_true", help="skip the scaling tables")
    ap.add_argument("--sizes", default="128,256,512", help="phantom sizes (N for N³)")
    ap.add_argument("--widths", default="128,256,512,1024",
                    help="frame widths of the CT head's width table (100 views)")
    ap.add_argument("--no-checkpoint-compare", dest="checkpoint_compare",
                    action="store_false",
                    help="skip the head's render with checkpoint_every=0")
    ap.add_argument("--workdir", type=Path,
                    help="keep the stores here and reuse them (default: a temporary folder)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child_main(json.loads(args.child))
        return

    import numba

    from holostream import __version__
    from holostream.params import RenderParams
    from holostream.raycast.camera import make_camera
    from holostream.store.volume import open_volume

    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="bench_render-"))
    workdir.mkdir(parents=True, exist_ok=True)
    try:
        t_start = time.perf_counter()
        print(f"bench_render: holostream {__version__}, numba {numba.__version__} "
              f"({numba.get_num_threads()} threads); wall = perf_counter, CPU = process time "
              "of all threads; shared machine: compare ratios within this run")
        path, t_ingest = head_store(workdir)
        store = open_volume(path)
        nz, ny, nx = store.shape
        t_class, result = classify_store(path)
        opacity = np.asarray(store.array("opacity")[:])
        print(f"CT head: ingest raw-slices 93×64×64 uint16 {HEAD_INPUT_SPACING} mm, isotropic "
              f"{ISOTROPIC} mm → {nz}×{ny}×{nx} {store.dtype}, spacing {store.spacing} mm "
              f"(ingest {t_ingest:.2f} s{'' if t_ingest else ', reused'})")
        print(f"classify thesis-skull (gradient + opacity + occupancy, not in the render time): "
              f"{t_class:.2f} s wall, g_ref {result.g_ref:.1f}/mm, opacity > 0 in "
              f"{np.mean(opacity > 0):.1%} of voxels")
        params = RenderParams(printer=printer(args.views), width=args.width,
                              samples_per_voxel=SPV)
        cam = make_camera(store, params)
        pos = positions(args.views, store.shape, cam.width)
        print(f"\nrender(): {args.views} views of {cam.width}×{ny} (height = the volume's {ny} "
              f"rows), S={SPV}, thesis-skull shading (1 headlight), store → frame store")
        head = run_child(path, workdir, args.views, args.width, args.repeat)
        describe(head, pos)
        if args.checkpoint_compare:
            bare = run_child(path, workdir, args.views, args.width, args.repeat, 0)
            print(f"  render(checkpoint_every=0), for comparison: {bare['wall']:.2f} s wall, "
                  f"CPU {bare['cpu']:.2f} s: checkpoints cost ×{head['wall'] / bare['wall']:.2f} "
                  f"wall, ×{head['cpu'] / bare['cpu']:.2f} CPU")

        if not args.no_inmemory:
            grad = np.asarray(store.array("gradient")[:])
            mem, mem_cpu, _, composited = bench_holostream(
                opacity, grad, store.spacing, cam, params.shading, params.slab, args.repeat)
            del grad
            print(f"in-memory kernel (render_in_memory on the store's arrays, slabs of "
                  f"{params.slab}): {mem:.2f} s wall, CPU {mem_cpu:.2f} s; "
                  f"{composited:.3e} samples composited ({composited / pos:.1%} of positions)")
            print(f"  ratio render()/in-memory = {head['wall'] / mem:.2f} (wall), "
                  f"{head['cpu'] / mem_cpu:.2f} (CPU)")

        if not args.no_vtk:
            sz = store.spacing[0]
            if abs(sz / SPV - 0.4) > 1e-9:
                print(f"  note: bench_vtk samples every 0.4 mm, holostream every {sz / SPV} mm")
            data = np.asarray(store.array("data")[:])
            out = bench_vtk(data, store.spacing, result.g_ref, cam, params.shading,
                            (cam.width, ny), args.repeat)
            if out is None:
                print("vtk: not installed (pip install vtk): no comparison")
            else:
                vtk_time, vtk_cpu, first, _, version, threads = out
                print(f"vtk {version} vtkFixedPointVolumeRayCastMapper, {threads} threads, "
                      f"same {args.views} views: {vtk_time:.2f} s wall, CPU {vtk_cpu:.2f} s "
                      f"(first render, with its gradients, {first:.2f} s, not counted)")
                print(f"ratio holostream render() / VTK = {head['wall'] / vtk_time:.2f} (wall), "
                      f"{head['cpu'] / vtk_cpu:.2f} (CPU)   goal ≤ 1.0")
        del opacity

        if not args.no_scaling:
            rows = []
            for views in (25, 50, 100):
                r = head if views == args.views else run_child(path, workdir, views,
                                                                args.width, args.repeat)
                rows.append((f"CT head {nz}×{ny}×{nx}", views, r,
                             positions(views, store.shape, cam.width)))
            table(f"views (CT head, width {cam.width}, view zone 390 mm: slit width "
                  "3 mm × 100 / views):", rows)
            rows = []
            for width in (int(s) for s in args.widths.split(",") if s):
                r = head if (width == args.width and args.views == 100) else run_child(
                    path, workdir, 100, width, args.repeat)
                rows.append((f"CT head {nz}×{ny}×{nx}", 100, r,
                             positions(100, store.shape, r["shape"][2])))
            if rows:
                table(f"frame width (CT head, 100 views, height = the volume's {ny} rows):",
                      rows)
            rows = []
            for n in (int(s) for s in args.sizes.split(",") if s):
                p, t_write = phantom_store(workdir, n)
                t_cls, _ = classify_store(p)
                print(f"phantom {n}³: written {t_write:.1f} s{'' if t_write else ' (reused)'}, "
                      f"classified {t_cls:.1f} s")
                r = run_child(p, workdir, 100, n, args.repeat)
                rows.append((f"phantom {n}³", 100, r, positions(100, (n, n, n), n)))
            if rows:
                table("volume size (head phantom, 100 views, width = the volume's X, height = "
                      "its Y):", rows)
        print(f"\n(whole benchmark {time.perf_counter() - t_start:.0f} s)")
    finally:
        if args.workdir is None:
            shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
