"""holostream against VTK as whole processes, the way a user runs them (issue 16, goals 1–2).

The reference job: the CT head of ``shared/data/ct-head-quarter`` ingested as the README
gives it (``--isotropic 0.8 --axes y,z,x --rescale 1,-1024``: VTK's head stores HU + 1024),
classified ``--preset ct-bone``, rendered ``--preset ct-bone --views 100 --width 256``
(S = 2). Each round runs, one after another (so both see the same load):

- **render**: a cold ``holostream render`` process on the classified store (numba's cache
  exists, as for a user's second command), with its phases from ``-v``
  (``scripts/bench_startup.py``'s ``run``): ``started`` (interpreter, imports, parsing),
  ``kernel`` (numba cache load), ``planning``, ``sweep``, ``write``, ``exit``;
- **VTK**: a whole plain VTK process (``scripts/vtk_scene.py``: numpy + vtk only) that reads
  the same volume (a raw int16 file), builds ``vtkFixedPointVolumeRayCastMapper`` with the
  store's mapping (points, ``g_ref``), the preset's tissue colours, material and
  headlight, sample distance sz/S, renders the same 100 views (computing its own
  gradients in the first) and writes each view as a PNG;
- **end to end** (``--end-to-end``, default on): ``holostream ingest``, ``classify`` and
  ``render``, each a README command in its own process, into a fresh store.

Printed per run: seconds and the 1-minute load average as the run ended; then medians and
the ratios goal 1 = render / VTK (aim ≤ 0.5) and goal 2 = (ingest + classify + render) /
VTK (aim ≤ 1.0). ``vtk`` is not a project dependency: without it the VTK lines are skipped.

``--compare TREE`` adds, to each round, a render by another checkout's holostream (its
root on ``PYTHONPATH``), printed as ``B run`` with the ratios B / this per phase.

    python scripts/bench_vs_vtk.py [--runs 3] [--no-end-to-end] [--compare TREE]
        [--preset ct-bone] [--scratch DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_startup import (  # noqa: E402
    DATA,
    PHASES,
    ROOT,
    holostream,
    ingest_args,
    make_store,
    run,
)

from holostream.params import render_params  # noqa: E402
from holostream.raycast.camera import make_camera  # noqa: E402
from holostream.store.volume import open_volume  # noqa: E402


def children_cpu() -> float:
    """CPU seconds (user + system) of this process's finished children so far."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def have_vtk() -> bool:
    return subprocess.run([sys.executable, "-c", "import vtk"], capture_output=True,
                          check=False).returncode == 0


def vtk_job(store_path: Path, scratch: Path, views: int, width: int, preset: str) -> Path:
    """The VTK process's job file: the store's volume as raw int16, its mapping, the preset's
    shading and the render's views (as ``holostream render`` builds them)."""
    store = open_volume(store_path)
    data = np.asarray(store.array("data")[:])
    if data.min() < -32768 or data.max() > 32767:
        sys.exit("bench_vs_vtk: the volume does not fit int16")
    raw = scratch / "head-int16.raw"
    data.astype("<i2").tofile(raw)
    attrs = dict(store.array("opacity").attrs)
    params, _ = render_params(preset, views=views, width=width)
    sh = params.shading
    s_per = params.samples_per_voxel
    cam = make_camera(store, params)
    m = sh.material
    job = {
        "raw": str(raw), "shape": list(data.shape), "dtype": "<i2",
        "spacing": list(store.spacing),
        "tf": attrs["params"]["tf"]["points"],
        "g_ref": attrs.get("g_ref"),
        "colours": [[v, list(rgb)] for v, rgb in (sh.tissue_colours or ())],
        "material": [m.k_a, m.k_d, m.k_s, m.n],
        "background": list(sh.background),
        "light_colour": list(sh.lights[0].colour),
        "viewing_distance": cam.viewing_distance,
        "sample_distance": store.spacing[0] / s_per,
        "shears": [float(s) for s in cam.shear],
        "size": [cam.width, cam.height],
        "out": str(scratch / "vtk-views"),
    }
    path = scratch / "vtk-job.json"
    path.write_text(json.dumps(job))
    return path


def run_vtk(job: Path) -> dict[str, float]:
    t0, c0 = time.perf_counter(), children_cpu()
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "vtk_scene.py"), str(job)],
                          capture_output=True, text=True, check=False)
    wall, cpu = time.perf_counter() - t0, children_cpu() - c0
    if done.returncode:
        sys.exit(f"vtk process failed: {done.stderr.strip()[-500:]}")
    out = json.loads(done.stdout.strip().splitlines()[-1])
    out["wall"], out["cpu"] = wall, cpu
    return out


def end_to_end(scratch: Path, data: Path, views: int, width: int, preset: str
               ) -> dict[str, float]:
    """ingest + classify + render as the README's commands, each a new process (s)."""
    store, frames = scratch / "e2e.zarr", scratch / "e2e-frames.zarr"
    shutil.rmtree(store, ignore_errors=True)
    shutil.rmtree(frames, ignore_errors=True)
    times = {}
    for name, args in (
            ("ingest", ingest_args(data, store, preset)),
            ("classify", ("classify", str(store), "--preset", preset, "-q")),
            ("render", ("render", str(store), "-o", str(frames), "--preset", preset,
                        "--views", str(views), "--width", str(width), "-q"))):
        t0, c0 = time.perf_counter(), children_cpu()
        done = holostream(ROOT, *args)
        times[name] = time.perf_counter() - t0
        times["cpu"] = times.get("cpu", 0.0) + children_cpu() - c0
        if done.returncode:
            sys.exit(f"{name} failed: {done.stderr.strip()[-500:]}")
    times["total"] = times["ingest"] + times["classify"] + times["render"]
    shutil.rmtree(frames, ignore_errors=True)
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--views", type=int, default=100)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--no-end-to-end", dest="e2e", action="store_false")
    ap.add_argument("--scratch", type=Path, default=Path("/tmp/bench_vs_vtk"))
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--compare", type=Path,
                    help="another checkout (B) whose render runs in each round too")
    ap.add_argument("--preset", default="ct-bone",
                    help="the mapping and shading (thesis-skull: the thesis's raw values)")
    args = ap.parse_args()
    store = make_store(ROOT, args.scratch, args.data, args.preset)
    vtk = have_vtk()
    job = vtk_job(store, args.scratch, args.views, args.width, args.preset) if vtk else None
    if not vtk:
        print("vtk: not installed (pip install vtk): no VTK lines, no ratios")
    # untimed: numba's cache of this tree's kernel, the files in the page cache
    trees = {"": ROOT} | ({"B ": args.compare.resolve()} if args.compare else {})
    for tree in trees.values():
        run(tree, store, args.scratch / "frames-warm.zarr", args.views, args.width, args.preset)
    if job:
        run_vtk(job)
    print(f"{args.runs} rounds, alternating; seconds; load = 1-min load average after the run "
          f"({os.cpu_count()} CPUs, shared with other work)")
    cols = (*PHASES, "wall")
    print(f"{'holostream render':<18}" + "".join(f"{p:>9}" for p in (*cols, "cpu"))
          + f"{'load':>7}")
    h_runs: list[dict[str, float]] = []
    v_runs: list[dict[str, float]] = []
    e_runs: list[dict[str, float]] = []
    lines: list[str] = []
    b_runs: list[dict[str, float]] = []
    for i in range(args.runs):
        for label, tree in trees.items():
            c0 = children_cpu()
            r = run(tree, store, args.scratch / "frames.zarr", args.views, args.width,
                    args.preset)
            r["cpu"], r["load"] = children_cpu() - c0, os.getloadavg()[0]
            (b_runs if label else h_runs).append(r)
            print(f"{'  ' + label + 'run ' + str(i + 1):<18}"
                  + "".join(f"{r[p]:>9.3f}" for p in (*cols, "cpu")) + f"{r['load']:>7.1f}",
                  flush=True)
        if job:
            v = run_vtk(job)
            v["load"] = os.getloadavg()[0]
            v_runs.append(v)
            lines.append(f"  vtk {i + 1}: imports {v['imports']:.3f}  read {v['read']:.3f}  "
                         f"setup {v['setup']:.3f}  views {v['views']:.3f}  write "
                         f"{v['write']:.3f}  wall {v['wall']:.3f}  cpu {v['cpu']:.3f}  (load "
                         f"{v['load']:.1f})")
            print(lines[-1], flush=True)
        if args.e2e:
            e = end_to_end(args.scratch, args.data, args.views, args.width, args.preset)
            e["load"] = os.getloadavg()[0]
            e_runs.append(e)
            print(f"  end to end {i + 1}: ingest {e['ingest']:.3f}  classify {e['classify']:.3f}"
                  f"  render {e['render']:.3f}  total {e['total']:.3f}  cpu {e['cpu']:.3f}  "
                  f"(load {e['load']:.1f})",
                  flush=True)
    med = {p: statistics.median(r[p] for r in h_runs) for p in (*cols, "cpu", "load")}
    print(f"{'median render':<18}" + "".join(f"{med[p]:>9.3f}" for p in (*cols, "cpu"))
          + f"{med['load']:>7.1f}")
    print(f"  start-up (started + kernel + planning) {med['started'] + med['kernel']:.3f}"
          f" + {med['planning']:.3f} s; exit {med['exit']:.3f} s")
    if b_runs:
        mb = {p: statistics.median(r[p] for r in b_runs) for p in (*cols, "cpu", "load")}
        print(f"{'median B render':<18}" + "".join(f"{mb[p]:>9.3f}" for p in (*cols, "cpu"))
              + f"{mb['load']:>7.1f}   (B = {args.compare})")
        print(f"{'B / this':<18}" + "".join(
            f"{mb[p] / med[p] if med[p] > 0 else float('nan'):>9.2f}" for p in (*cols, "cpu")))
    if v_runs:
        vw = statistics.median(v["wall"] for v in v_runs)
        vc = statistics.median(v["cpu"] for v in v_runs)
        vv = statistics.median(v["views"] for v in v_runs)
        print(f"median VTK process {vw:.3f} s, CPU {vc:.3f} s (its views {vv:.3f} s; VTK "
              f"{v_runs[0]['version']}, {v_runs[0]['threads']} threads)")
        print(f"  CPU: holostream render / VTK process = {med['cpu'] / vc:.2f}")
        print(f"goal 1: holostream render / VTK process = {med['wall'] / vw:.2f}   "
              f"(aim <= 0.5; per run: "
              + ", ".join(f"{h['wall'] / v['wall']:.2f}" for h, v in zip(h_runs, v_runs,
                                                                          strict=True)) + ")")
        if e_runs:
            et = statistics.median(e["total"] for e in e_runs)
            ec = statistics.median(e["cpu"] for e in e_runs)
            print(f"  CPU: ingest + classify + render / VTK process = {ec / vc:.2f}")
            print(f"goal 2: ingest + classify + render / VTK process = {et / vw:.2f}   "
                  f"(aim <= 1.0; median total {et:.3f} s; per run: "
                  + ", ".join(f"{e['total'] / v['wall']:.2f}" for e, v in zip(e_runs, v_runs,
                                                                              strict=True))
                  + ")")


if __name__ == "__main__":
    main()
