"""Whole cold ``holostream render`` processes, by phase (issue 16, goal 1's start-up share).

Each run is a new interpreter (``python -m holostream.cli render STORE -o OUT -v``) on a
classified store; its wall time is measured from here and its phases are read from the
render's ``-v`` log lines ``render phase NAME: S s``:

- ``started``: the process's age as the render starts (interpreter start-up, imports,
  argument parsing),
- ``kernel``: the sweep kernel loaded from numba's cache (or compiled),
- ``planning``: the store's checks, camera, warm-up slab, memory plan, graph,
- ``sweep``: the graph less its frame writes,
- ``write``: frame writes and publishing the frame store,
- ``exit``: from the ``write`` line's arrival here to the process's end (the
  interpreter's shutdown).

``--compare TREE`` runs another checkout's holostream (its root on ``PYTHONPATH``) in
alternating runs, A = this tree, B = ``TREE``, and prints B / A per phase. The store is
made once (ingest + classify as the README gives them) under ``--scratch`` unless it is
there::

    python scripts/bench_startup.py --runs 5 [--compare /work/main]
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: ``../shared/data`` beside the project (a worktree of it one level deeper)
DATA = next((p / "shared" / "data" / "ct-head-quarter" for p in ROOT.parents[:2]
             if (p / "shared" / "data").is_dir()), ROOT.parent / "shared" / "data")
PHASES = ("started", "kernel", "planning", "sweep", "write", "exit")
LINE = re.compile(r"render phase (\w+): ([0-9.]+) s")


def holostream(tree: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    # -P: not the working directory's holostream, the one on PYTHONPATH
    return subprocess.run([sys.executable, "-P", "-m", "holostream.cli", *args], env=env,
                          capture_output=True, text=True, check=False)


def ingest_args(data: Path, store: Path, preset: str) -> tuple[str, ...]:
    """The README's ingest of the CT head at 0.8 mm, facing the viewer; in HU (the README's
    ``--rescale 1,-1024`` for VTK's head) for a preset in HU such as ``ct-bone``."""
    from holostream.config import preset_units

    hu = ("--rescale", "1,-1024") if preset_units(preset) == "HU" else ()
    return ("ingest", str(data), "--format", "raw-slices", "--shape", "64,64", "--dtype",
            "uint16", "--input-spacing", "1.5,3.2,3.2", "--isotropic", "0.8", "--axes",
            "y,z,x", *hu, "-o", str(store), "-q")


def make_store(tree: Path, scratch: Path, data: Path, preset: str = "ct-bone") -> Path:
    """The reference job's store (:func:`ingest_args`), classified with ``preset``."""
    store = scratch / ("head.zarr" if preset == "ct-bone" else f"head-{preset}.zarr")
    if store.exists():
        return store
    scratch.mkdir(parents=True, exist_ok=True)
    for args in (ingest_args(data, store, preset),
                 ("classify", str(store), "--preset", preset, "-q")):
        done = holostream(tree, *args)
        if done.returncode:
            sys.exit(f"{' '.join(args[:1])} failed: {done.stderr.strip()}")
    return store


def run(tree: Path, store: Path, out: Path, views: int, width: int,
        preset: str = "ct-bone") -> dict[str, float]:
    """One cold render process: its phases (s) and wall time. ``exit`` is timed from here:
    from the arrival of the last phase line (``write``) to the process's end."""
    shutil.rmtree(out, ignore_errors=True)
    env = {**os.environ, "PYTHONPATH": str(tree)}
    t0 = time.perf_counter()
    # -P: not the working directory's holostream, the one on PYTHONPATH
    proc = subprocess.Popen([sys.executable, "-P", "-m", "holostream.cli", "render", str(store),
                             "-o", str(out), "--preset", preset, "--views", str(views),
                             "--width", str(width), "-v"], env=env, text=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    assert proc.stderr is not None
    lines, last = [], t0
    for line in proc.stderr:
        lines.append(line)
        if line.startswith("render phase write"):
            last = time.perf_counter()
    proc.wait()
    end = time.perf_counter()
    if proc.returncode:
        sys.exit(f"render failed ({tree}): {lines[-1].strip() if lines else ''}")
    phases = {name: float(s) for name, s in LINE.findall("".join(lines))}
    missing = [p for p in PHASES[:-1] if p not in phases]
    if missing:
        sys.exit(f"{tree}: no 'render phase' log line for {', '.join(missing)}")
    phases["exit"] = end - last
    phases["wall"] = end - t0
    shutil.rmtree(out, ignore_errors=True)
    return phases


def row(label: str, values: dict[str, float]) -> str:
    return f"{label:<10}" + "".join(f"{values[p]:>10.3f}" for p in (*PHASES, "wall"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--views", type=int, default=100)
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--compare", type=Path, help="another checkout (B) to alternate with")
    ap.add_argument("--scratch", type=Path, default=Path("/tmp/startup"))
    ap.add_argument("--data", type=Path, default=DATA)
    args = ap.parse_args()
    trees = {"A": ROOT} | ({"B": args.compare.resolve()} if args.compare else {})
    store = make_store(ROOT, args.scratch, args.data)
    # one untimed render per tree: numba's cache of each tree's kernel exists, as a
    # user's second command finds it
    for tree in trees.values():
        run(tree, store, args.scratch / "frames-warm.zarr", args.views, args.width)
    print(f"cold `holostream render` of {store} ({args.views} views x {args.width}), "
          f"{args.runs} runs each, alternating; seconds")
    print(f"{'run':<10}" + "".join(f"{p:>10}" for p in (*PHASES, "wall")))
    results: dict[str, list[dict[str, float]]] = {k: [] for k in trees}
    for i in range(args.runs):
        for label, tree in trees.items():
            r = run(tree, store, args.scratch / f"frames-{label}.zarr", args.views, args.width)
            results[label].append(r)
            print(row(f"{label}{i + 1}", r), flush=True)
    medians = {label: {p: statistics.median(r[p] for r in rs) for p in (*PHASES, "wall")}
               for label, rs in results.items()}
    for label, m in medians.items():
        print(row(f"median {label}", m) + f"   ({trees[label]})")
    if "B" in medians:
        a, b = medians["A"], medians["B"]
        print(f"{'B / A':<10}" + "".join(f"{b[p] / a[p] if a[p] > 0 else float('nan'):>10.2f}"
                                         for p in (*PHASES, "wall")))
        up_a, up_b = (m["started"] + m["kernel"] + m["planning"] for m in (a, b))
        print(f"start-up (started + kernel + planning): A {up_a:.3f} s, B {up_b:.3f} s, "
              f"B / A {up_b / up_a:.2f}")


if __name__ == "__main__":
    main()
