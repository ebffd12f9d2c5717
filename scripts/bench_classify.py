"""Classification benchmark: peak RSS and time of gradient + opacity on a generated
volume, against a pure-I/O floor measured in the same run.

    python scripts/bench_classify.py [--size 512] [--workdir DIR]

Each job runs in its own process and reports its own peak RSS (``VmHWM`` from
``/proc/self/status``: the kernel's high-water mark of that process alone; ``ru_maxrss``
would include the memory of the process it was started from). The I/O floor reads every
``data`` plane and writes the same number of output bytes (a real gradient plane and a
real opacity plane, stored Z times with the same chunks and codec, in the same slab
tasks on the same Dask scheduler) with no computation.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PEAK = """
def peak_kib():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
"""

JOB_CLASSIFY = PEAK + """
import json, sys, time
from holostream.params import ClassifyParams
from holostream.raycast.derive import classify
t = time.perf_counter()
r = classify(sys.argv[1], ClassifyParams(), progress=False)
dt = time.perf_counter() - t
print(json.dumps({"seconds": dt, "peak_mib": peak_kib() / 1024, "g_ref": r.g_ref}))
"""

JOB_IO = PEAK + """
import json, sys, time
import dask, numpy as np, zarr
from holostream.raycast.slab_plan import plan_slabs
from holostream.store.cached import open_cached_array as open_array
from holostream.store.volume import open_volume, blosc
path = sys.argv[1]
store = open_volume(path, mode="r+")
nz, ny, nx = store.shape
k = nz // 2
gplane = np.asarray(store.array("gradient")[k])
oplane = np.asarray(store.array("opacity")[k])
store.group.create_array("_io_gradient", shape=(nz, ny, nx, 3), chunks=(1, ny, nx, 3),
                         dtype="float32", compressors=blosc("lz4", 4), overwrite=True)
store.group.create_array("_io_opacity", shape=(nz, ny, nx), chunks=(1, ny, nx),
                         dtype="float32", compressors=blosc("lz4", 4), overwrite=True)

def task(k0, k1):
    data = np.asarray(open_array(path + "/data", "r")[k0:k1])
    n = k1 - k0
    open_array(path + "/_io_gradient", "r+")[k0:k1] = np.broadcast_to(
        gplane, (n, *gplane.shape))
    open_array(path + "/_io_opacity", "r+")[k0:k1] = np.broadcast_to(
        oplane, (n, *oplane.shape))
    return data.shape[0]

t = time.perf_counter()
dask.compute([dask.delayed(task)(k0, k1) for k0, k1 in plan_slabs(nz, ny * nx)],
             scheduler="threads")
dt = time.perf_counter() - t
print(json.dumps({"seconds": dt, "peak_mib": peak_kib() / 1024}))
"""


def run(job: str, store: Path) -> dict:
    out = subprocess.run([sys.executable, "-c", job, str(store)], capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--workdir", type=Path, default=None)
    args = ap.parse_args()
    from holostream.phantom import PhantomSource
    from holostream.store.ingest import write_volume

    work = Path(tempfile.mkdtemp(dir=args.workdir))
    try:
        store = work / "bench.zarr"
        n = args.size
        t = time.perf_counter()
        write_volume(PhantomSource((n, n, n)), store, progress=False)
        print(f"generated {n}^3 uint16 phantom ({n ** 3 * 2 / 2**20:.0f} MiB of data) in "
              f"{time.perf_counter() - t:.1f} s")
        cls = run(JOB_CLASSIFY, store)
        io = run(JOB_IO, store)
        gib = n ** 3 * 12 / 2**30
        print(f"gradient ({gib:.2f} GiB float32) + opacity + occupancy:")
        print(f"  classification  {cls['seconds']:8.1f} s   peak RSS {cls['peak_mib']:7.0f} MiB"
              f"   (g_ref {cls['g_ref']:.4g})")
        print(f"  pure I/O floor  {io['seconds']:8.1f} s   peak RSS {io['peak_mib']:7.0f} MiB")
        print(f"  ratio classification / pure I/O = {cls['seconds'] / io['seconds']:.2f}")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
