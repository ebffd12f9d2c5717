"""The render stage: one streaming sweep per view group, as a Dask graph over the volume
store, written to a frame store.

A render is split into chains, one per (view group, row band). Each chain walks the
volume's slabs front to back: ``load`` tasks read a slab's opacity, gradient and
occupancy rows (a load may run only ``prefetch`` slabs ahead of its chain: it depends
on a token of an earlier step), ``step`` tasks pass the compositing state along the
chain through the sweep kernel, and a ``write`` task stores the finished state in the
frame store and marks the chain done. Tasks take paths, not open objects, so the same
graph runs on a cluster. Slabs whose planes are all empty (``plane_max``) are skipped.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import threading
import time
import zipfile
from pathlib import Path
from typing import Any

import dask
import numpy as np

from holostream import __version__
from holostream.errors import Interrupted, ParameterError, ReadOnlyStoreError, StoreError
from holostream.execute import process_count, run_graph, worker_threads
from holostream.params import ClassifyParams, Execution, RenderParams, jsonable
from holostream.progress import Progress
from holostream.raycast.camera import Camera
from holostream.raycast.derive import classify, open_array, require_classified
from holostream.raycast.kernel import sample_count, sweep_slab
from holostream.raycast.planner import (
    CHECKPOINT_BUFFER,
    CHECKPOINT_EVERY,
    CHECKPOINT_RATIO,
    WRITE_BYTES,
    Plan,
    decoded_rows,
    plan_render,
    planes_per_read,
    settle_allocator,
)
from holostream.store.frames import FrameStore, FrameWriter, mark_task_done, open_frames
from holostream.store.location import Location, atomic_writer, locate, open_group
from holostream.store.volume import VolumeStore, open_volume

log = logging.getLogger("holostream")
#: one sweep kernel call at a time per process: the kernel is itself parallel over the
#: cores (numba), and loads overlap it on the other Dask thread
_KERNEL_LOCK = threading.Lock()
CKPT_DIR = "_checkpoints"


def make_camera(store: VolumeStore, params: RenderParams) -> Camera:
    shape, spacing = store.shape, store.spacing
    if params.turntable is not None:
        return Camera.turntable(params.turntable, shape, spacing, width=params.width,
                                z_c=params.shear_plane,
                                viewing_distance=params.printer.viewing_distance)
    return Camera.stereogram(params.printer, shape, spacing, width=params.width,
                             z_c=params.shear_plane)


def camera_attrs(camera: Camera) -> dict[str, Any]:
    return jsonable({f.name: getattr(camera, f.name) for f in dataclasses.fields(camera)})


# ---------------------------------------------------------------- tasks

def _load(store: str, k0: int, k1: int, y0: int, y1: int, with_data: bool,
          _after: Any = None) -> dict[str, np.ndarray]:
    """Rows ``y0:y1`` of planes ``k0:k1``: opacity and gradient (as float32, the kernel's
    type, so a step never converts a copy), occupancy (and data)."""
    _settle_process()

    def rd(name: str, dtype: Any = None) -> np.ndarray:
        # a few planes per call: zarr decodes whole chunks to slice a band, and a slab read
        # in one call would hold every plane of the slab decoded at once (16 gradient
        # planes of 1024²: 295 MiB, against 34 MiB plane by plane), while small planes
        # read one by one pay zarr's per-call overhead (256²: 1.9 against 0.7 ms a plane)
        arr = open_array(f"{store}/{name}", mode="r")  # opened once while unchanged
        out = np.empty((k1 - k0, y1 - y0, *arr.shape[2:]), dtype or arr.dtype)
        n = planes_per_read(decoded_rows(arr.shape[1], arr.chunks[1], y0, y1)
                            * math.prod(arr.chunks[2:]) * arr.dtype.itemsize, k1 - k0)
        for k in range(k0, k1, n):
            e = min(k + n, k1)
            out[k - k0:e - k0] = arr[k:e, y0:y1]
        return out

    slab = {"opacity": rd("opacity", np.float32), "gradient": rd("gradient", np.float32),
            "occupancy": rd("occupancy")}
    if with_data:
        slab["data"] = rd("data")
    return slab


_SETTLED = False


def _settle_process() -> None:
    """Once per process (the render's, or a cluster worker's): freed large buffers go back
    to the operating system (see :func:`planner.settle_allocator`)."""
    global _SETTLED
    if not _SETTLED:
        _SETTLED = True
        settle_allocator()


def _log_task(kind: str, name: str, k0: int) -> None:
    """Append to ``$HOLOSTREAM_TASK_LOG`` (tests count recomputed tasks with it)."""
    path = os.environ.get("HOLOSTREAM_TASK_LOG")
    if path:
        with open(path, "a") as f:
            f.write(f"{kind} {name} {k0}\n")


def checkpoint_path(frames: str | Path | Location, name: str, index: int) -> Path | Location:
    """The checkpoint of chain ``name`` after slab ``index``. Each index has its own
    file, so the one a resumed chain started from stays readable while the chain writes
    newer ones: a restore that Dask recomputes (a lost worker) reads the state it was
    planned for, never a later one."""
    return locate(frames) / CKPT_DIR / f"{name}.{index:06d}.npz"


def chain_checkpoints(frames: str | Path | Location, name: str) -> dict[int, Path | Location]:
    """The checkpoint files of chain ``name`` by slab index."""
    folder = locate(frames) / CKPT_DIR
    if not folder.is_dir():
        return {}
    out = {}
    for p in folder.iterdir():
        stem, _, rest = p.name.partition(".")
        index, _, ext = rest.partition(".")
        if stem == name and ext == "npz" and index.isdigit():
            out[int(index)] = p
    return out


def _checkpoint(state: tuple[np.ndarray, np.ndarray], *, frames: str, name: str,
                index: int, keep: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """Save a chain's state after slab ``index`` (atomically) and pass it on: an ``.npz``
    written straight from the arrays' memory in pieces of ``CHECKPOINT_BUFFER`` (numpy's
    savez copies through 16 MiB buffers), then delete the chain's older checkpoints but
    ``keep`` (the one this run resumed from). Skipped while the chain's last checkpoint
    in this process is recent against its cost (``CHECKPOINT_RATIO``)."""
    start = time.monotonic()
    last = _LAST_CHECKPOINT.get(name)
    if last is not None and start - last[0] < CHECKPOINT_RATIO * last[1]:
        return state
    path = checkpoint_path(frames, name, index)
    path.parent.mkdir(exist_ok=True)
    arrays = {"color": state[0], "coverage": state[1], "index": np.asarray(index, np.int64)}
    # a synced sibling renamed over it, or one upload
    with atomic_writer(path) as f, \
            zipfile.ZipFile(f, "w", zipfile.ZIP_STORED, allowZip64=True) as z:
        for key, arr in arrays.items():
            arr = arr if arr.flags.c_contiguous else np.ascontiguousarray(arr)
            with z.open(f"{key}.npy", "w", force_zip64=True) as entry:
                np.lib.format.write_array_header_1_0(
                    entry, np.lib.format.header_data_from_array_1_0(arr))
                data = memoryview(arr.reshape(-1)).cast("B")
                for i in range(0, len(data), CHECKPOINT_BUFFER):
                    entry.write(data[i:i + CHECKPOINT_BUFFER])
    for old, p in chain_checkpoints(frames, name).items():
        if old < index and old != keep:
            p.unlink(missing_ok=True)
    end = time.monotonic()
    _LAST_CHECKPOINT[name] = (end, end - start)
    return state


#: per chain: when its last checkpoint in this process ended, and how long it took
_LAST_CHECKPOINT: dict[str, tuple[float, float]] = {}


def _restore(frames: str, name: str, index: int) -> tuple[np.ndarray, np.ndarray]:
    """The state of chain ``name`` after slab ``index``, from its checkpoint."""
    path = checkpoint_path(frames, name, index)
    with path.open("rb") as f, np.load(f) as z:
        if int(z["index"]) != index:
            raise StoreError(f"checkpoint {path.name} holds slab {int(z['index'])}, not "
                             f"{index}; run again with --restart", path)
        return (np.ascontiguousarray(z["color"]), np.ascontiguousarray(z["coverage"]))


def latest_checkpoint(frames: str | Path | Location, name: str, shape: tuple[int, int, int]) -> int:
    """The last slab index a chain's checkpoints reached, or -1 (none that is whole and
    this chain's)."""
    for index, path in sorted(chain_checkpoints(frames, name).items(), reverse=True):
        try:
            with path.open("rb") as f, np.load(f) as z:
                if (z["coverage"].shape == shape and z["color"].shape == (*shape, 3)
                        and int(z["index"]) == index):
                    return index
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            pass  # a checkpoint cut short by a kill: try the one before
    return -1


def _token(state: Any) -> None:
    """A tiny dependency standing for a finished step (bounds prefetch)."""
    return None


def _after(value: Any, *_done: Any) -> Any:
    """``value``, once the tasks given after it are done (orders chains)."""
    return value


def _init_state(init: str | None, v0: int, v1: int, y0: int, y1: int, width: int
                ) -> tuple[np.ndarray, np.ndarray]:
    shape = (v1 - v0, y1 - y0, width)
    if init is None:
        return np.zeros((*shape, 3), np.float32), np.zeros(shape, np.float32)
    frames = open_frames(init)
    return (np.ascontiguousarray(frames.color[v0:v1, y0:y1], dtype=np.float32),
            np.ascontiguousarray(frames.coverage[v0:v1, y0:y1], dtype=np.float32))


def _step(state: tuple[np.ndarray, np.ndarray], slab: dict[str, np.ndarray] | None, *,
          k0: int, y0: int, camera: Camera, ctx: dict[str, Any], name: str = ""
          ) -> tuple[np.ndarray, np.ndarray]:
    _log_task("step", name, k0)
    if slab is None:
        return state
    color, coverage = state
    _settle_process()
    if ctx.get("numba_threads"):
        import numba

        numba.set_num_threads(ctx["numba_threads"])
    with _KERNEL_LOCK:
        sweep_slab(color, coverage, slab["opacity"], slab["gradient"], slab["occupancy"],
                   first_plane=k0, first_row=y0, volume_shape=ctx["shape"],
                   spacing=ctx["spacing"], camera=camera, shading=ctx["shading"],
                   samples_per_voxel=ctx["spv"], opacity_correction=ctx["correction"],
                   a_max=ctx["a_max"], sample_range=ctx["samples"], data=slab.get("data"))
    return color, coverage


def _write(state: tuple[np.ndarray, np.ndarray], *, frames: str, name: str, v0: int, v1: int,
           y0: int, y1: int) -> str:
    """Store a finished chain's state and mark the chain done, a few views per zarr call
    (``WRITE_BYTES``): zarr encodes a call's chunks concurrently, and 100 views of
    128 × 1024 written at once held ~20 MiB of buffers, one view ~1 MiB; but one call per
    view of a short band costs ~3 ms a view."""
    color, coverage = state
    group = open_group(frames, mode="r+")
    c_arr, a_arr = group["color"], group["coverage"]
    n = max(1, WRITE_BYTES // max(coverage[0].nbytes * 4, 1))
    for i in range(0, v1 - v0, n):
        e = min(i + n, v1 - v0)
        c_arr[v0 + i:v0 + e, y0:y1] = color[i:e]
        a_arr[v0 + i:v0 + e, y0:y1] = coverage[i:e]
    mark_task_done(frames, name)
    for path in chain_checkpoints(frames, name).values():
        path.unlink(missing_ok=True)
    _log_task("write", name, 0)
    return name


# ---------------------------------------------------------------- graph

def slabs_for(nz: int, slab: int, planes: tuple[int, int]) -> list[tuple[int, int]]:
    """Slabs ``[k0, k1)`` covering planes ``planes[0]..planes[1]``, overlapping by one."""
    lo, hi = planes
    out, k0 = [], lo
    while True:
        k1 = min(hi + 1, k0 + slab)
        out.append((k0, k1))
        if k1 >= hi + 1:
            return out
        k0 = k1 - 1


def build_graph(store: VolumeStore, frames_path: str | Path | Location, camera: Camera,
                params: RenderParams, plan: Plan, init: str | None, done: set[str], *,
                checkpoint_every: int = CHECKPOINT_EVERY, cluster: bool = False,
                units: dict[str, int] | None = None
                ) -> tuple[list[Any], list[dict]]:
    """The delayed write tasks of every unfinished chain (resuming each from its last
    checkpoint), and the table of all chains. ``units``, if given, receives the progress
    each pending step and write stands for (views × planes it advances) and the total.

    At most ``plan.lanes`` chains hold state at once: a chain's state is made only once
    the chain ``lanes`` before it has written its frames, and its first loads start once
    that chain's last step is done (they overlap its write); otherwise idle threads would
    load the first slabs of every chain ahead. A step updates its state in place, on a
    cluster too: a state has one consumer, and a lost worker loses it with its copy."""
    units = {} if units is None else units
    nz, ny, nx = store.shape
    spv = int(params.samples_per_voxel)
    k_lo, k_hi = params.planes or (0, nz - 1)
    if not 0 <= k_lo < k_hi <= nz - 1:
        raise ParameterError(f"planes {k_lo}:{k_hi} must lie within 0:{nz - 1}")
    j_hi = sample_count(nz, spv) if k_hi == nz - 1 else k_hi * spv
    with_data = bool(params.shading.tissue_colours)
    ctx = {"shape": store.shape, "spacing": store.spacing, "shading": params.shading,
           "spv": spv, "correction": bool(params.opacity_correction),
           "a_max": float(params.a_max), "samples": (k_lo * spv, j_hi)}
    pmax = np.asarray(store.array("plane_max")[:])
    slabs = slabs_for(nz, params.slab, (k_lo, k_hi))
    units["total"] = camera.views * -(-ny // plan.band) * (k_hi - k_lo)
    src = str(store.path)
    tasks, writes, lasts = [], [], []
    lanes = plan.lanes if cluster or plan.concurrent else 0  # 0: plans made before lanes
    for v0 in range(0, camera.views, plan.group):
        v1 = min(v0 + plan.group, camera.views)
        cam = camera.select(np.arange(v0, v1))
        for y0 in range(0, ny, plan.band):
            y1 = min(y0 + plan.band, ny)
            name = f"v{v0:05d}-{v1:05d}_y{y0:05d}-{y1:05d}"
            tasks.append({"name": name, "v0": v0, "v1": v1, "y0": y0, "y1": y1})
            if name in done:
                continue
            resume_at = latest_checkpoint(frames_path, name, (v1 - v0, y1 - y0, camera.width))
            ahead = len(writes) >= lanes > 0  # the chain `lanes` before this one
            gate = lasts[-lanes] if ahead else None
            first = str(frames_path) if resume_at >= 0 else init
            if ahead:
                first = dask.delayed(_after, pure=True)(first, writes[-lanes],
                                                        dask_key_name=f"after-{name}")
            if resume_at >= 0:
                state = dask.delayed(_restore, pure=True)(first, name, resume_at,
                                                          dask_key_name=f"restore-{name}")
            else:
                state = dask.delayed(_init_state, pure=True)(
                    first, v0, v1, y0, y1, camera.width, dask_key_name=f"init-{name}")
            tokens: list[Any] = [None] * len(slabs)
            for i, (k0, k1) in enumerate(slabs):
                if i <= resume_at:
                    continue
                if pmax[k0:k1].max() <= 0:
                    slab = None
                else:
                    j = i - 1 - params.prefetch
                    after = tokens[j] if j > resume_at else gate
                    slab = dask.delayed(_load, pure=True)(
                        src, k0, k1, y0, y1, with_data, after,
                        dask_key_name=f"load-{name}-{k0}")
                state = dask.delayed(_step, pure=True)(
                    state, slab, k0=k0, y0=y0, camera=cam, ctx=ctx, name=name,
                    dask_key_name=f"step-{name}-{k0}")
                units[f"step-{name}-{k0}"] = (v1 - v0) * (k1 - k0 - 1)
                units[f"write-{name}"] = units.get(f"write-{name}", 0) + units[
                    f"step-{name}-{k0}"]
                if checkpoint_every and (i + 1) % checkpoint_every == 0 and i < len(slabs) - 1:
                    state = dask.delayed(_checkpoint, pure=True)(
                        state, frames=str(frames_path), name=name, index=i, keep=resume_at,
                        dask_key_name=f"checkpoint-{name}-{k0}")
                tokens[i] = dask.delayed(_token, pure=True)(
                    state, dask_key_name=f"token-{name}-{k0}")
            writes.append(dask.delayed(_write, pure=True)(
                state, frames=str(frames_path), name=name, v0=v0, v1=v1, y0=y0, y1=y1,
                dask_key_name=f"write-{name}"))
            lasts.append(tokens[-1])
    return writes, tasks


def render_key(store: VolumeStore, camera: Camera, params: RenderParams,
               init: str | None) -> str:
    doc = {"opacity": store.key_of("opacity"), "gradient": store.key_of("gradient"),
           "data": store.content_key, "camera": camera_attrs(camera),
           "params": params.to_attrs(), "init": None if init is None else
           open_frames(init).attrs.get("render_key")}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:32]


# ---------------------------------------------------------------- stage

def render(store_path: str | Path, out: str | Path, params: RenderParams | None = None, *,
           classify_params: ClassifyParams | None = None, memory_limit: int | None = None,
           init_from: str | Path | None = None, overwrite: bool = False,
           restart: bool = False, progress: bool = True, group: int | None = None,
           band: int | None = None, threads: int = 2, workers: int | None = None,
           scheduler: str | None = None, checkpoint_every: int = CHECKPOINT_EVERY) -> FrameStore:
    """Render every view of a stereogram (or turntable) in one streaming sweep per view
    group, into the frame store ``out``.

    Opacity (and gradient) are computed first when missing or stale, or when
    ``classify_params`` asks for another mapping. An interrupted render of the same
    inputs and parameters resumes: finished chains are kept, unfinished ones continue
    from their last checkpoint; a different one in the way is refused unless
    ``restart``. ``workers`` starts a local cluster of that many processes;
    ``scheduler`` is the address of a running Dask scheduler.
    """
    params = params or RenderParams()
    out = locate(out)
    _settle_process()  # before zarr's and Dask's threads start (memory planner)
    _ensure_classified(store_path, classify_params, progress)
    store = open_volume(store_path)
    nz, ny, nx = store.shape
    if nz < 2:
        raise StoreError("a volume needs at least two planes to render", store_path)
    camera = make_camera(store, params)
    init = None if init_from is None else str(init_from)
    if init is not None:
        _check_init(init, camera)
    execution = Execution(threads=threads, workers=workers, scheduler=scheduler,
                          memory_limit=memory_limit)
    cluster = execution.cluster
    # on a cluster the limit and the plan are per worker process (one Dask thread each)
    plan = _plan(store, camera, params, memory_limit=memory_limit,
                 threads=execution.tasks_per_process, processes=process_count(execution),
                 group=group, band=band, cluster=cluster)
    key = render_key(store, camera, params, init)
    attrs = {"render_key": key, "camera": camera_attrs(camera),
             "printer": params.printer.to_dict(), "params": params.to_attrs(),
             "background": list(params.shading.background), "plan": plan.to_attrs(),
             "volume": {"path": str(store.path), "content_key": store.content_key,
                        "opacity_key": store.key_of("opacity"),
                        "gradient_key": store.key_of("gradient"),
                        "shape": list(store.shape), "spacing": list(store.spacing)},
             "init_from": init, "software": __version__}
    if restart:
        FrameWriter.discard_partial(out)
    writer = FrameWriter(out, camera.views, ny, camera.width, plan.band, attrs,
                         overwrite=overwrite, resume=True)
    if writer.resumed:
        plan = Plan(**writer.group.attrs["plan"])  # the split the store was made with
    done = writer.done
    units: dict[str, int] = {}
    writes, tasks = build_graph(store, writer.tmp, camera, params, plan, init, done,
                                checkpoint_every=checkpoint_every, cluster=cluster, units=units)
    if writer.resumed:
        log.info("resuming %s: %d of %d chains already finished", out, len(done), len(tasks))
    else:
        writer.group.attrs["tasks"] = tasks
    try:
        _run_graph(writes, units, plan, progress, execution)
    except KeyboardInterrupt:
        finished = len(writer.done)
        raise Interrupted(f"render interrupted with {finished} of {len(tasks)} chains "
                          "finished; run the same command again to resume (or add "
                          "--restart to start over)", out) from None
    return writer.publish()


def _plan(store: VolumeStore, camera: Camera, params: RenderParams, *,
          memory_limit: int | None, threads: int, group: int | None, band: int | None,
          cluster: bool, processes: int = 1) -> Plan:
    """The planner's split, after warming up what a render holds whatever its split (the
    allocator's setting, zarr's codecs and event loop, the compiled sweep kernel: ~50 MiB
    once loaded), so that the process it measures is the one that renders."""
    _settle_process()
    _warm_up(store, camera, params)
    nz, ny, nx = store.shape
    chunk_rows = int(store.array("gradient").chunks[1])  # inner chunks, if sharded
    import numba

    return plan_render(camera.views, ny, camera.width, nx, slab=params.slab,
                       prefetch=params.prefetch, threads=threads, memory_limit=memory_limit,
                       with_data=bool(params.shading.tissue_colours), group=group, band=band,
                       nz=nz, chunk_rows=chunk_rows, processes=processes,
                       numba_threads=worker_threads(processes) if cluster
                       else numba.get_num_threads())


def _warm_up(store: VolumeStore, camera: Camera, params: RenderParams) -> None:
    """Load two planes of one row and sweep them for one view (compiles the kernel, or
    loads numba's cache); the frames are not touched."""
    slab = _load(str(store.path), 0, 2, 0, 1, bool(params.shading.tissue_colours))
    spv = int(params.samples_per_voxel)
    with _KERNEL_LOCK:
        sweep_slab(np.zeros((1, 1, camera.width, 3), np.float32),
                   np.zeros((1, 1, camera.width), np.float32), slab["opacity"],
                   slab["gradient"], slab["occupancy"], first_plane=0, first_row=0,
                   volume_shape=store.shape, spacing=store.spacing,
                   camera=camera.select([0]), shading=params.shading, samples_per_voxel=spv,
                   opacity_correction=bool(params.opacity_correction),
                   a_max=float(params.a_max), sample_range=(0, spv), data=slab.get("data"))


def _run_graph(writes: list[Any], units: dict[str, int], plan: Plan, progress: bool,
               execution: Execution) -> None:
    """Compute the graph with a progress bar in view-planes per row band (ETA): by step
    on the local scheduler (``plan.threads`` threads), by finished chain on a cluster."""
    total = units.get("total", 0)
    steps = {k: v for k, v in units.items() if k.startswith("step-")}
    chains = {k: v for k, v in units.items() if k.startswith("write-")}
    with Progress("render", total, unit="view-planes", enabled=progress) as bar:
        bar.update(max(total - sum(steps.values()), 0))  # finished before a resume
        run_graph(writes, dataclasses.replace(execution, threads=plan.threads), bar,
                  units=steps, cluster_units=chains)


def _ensure_classified(path: str | Path, params: ClassifyParams | None, progress: bool) -> None:
    """Classify with ``params`` (a no-op when the opacity of that mapping is current);
    without a mapping, refuse a store whose opacity is missing or stale rather than
    assume one."""
    if params is None:
        store = open_volume(path)
        try:
            require_classified(path)
            if not store.has("plane_max"):
                raise StoreError("the store has no 'plane_max' array", path)
        except StoreError:
            raise StoreError("the opacity volume is missing or stale and cannot be rebuilt "
                             "without a mapping: run holostream classify (or give --preset "
                             "or a [classify] table in --config)", path) from None
        return
    try:
        classify(path, params, progress=progress)
    except ReadOnlyStoreError:
        raise StoreError("the opacity volume is missing or stale and cannot be rebuilt: "
                         "the store is read-only", path) from None


def _check_init(init: str, camera: Camera) -> None:
    frames = open_frames(init)
    if frames.shape != (camera.views, camera.height, camera.width):
        raise ParameterError(f"--init-from frames are {frames.shape}, this render makes "
                             f"{(camera.views, camera.height, camera.width)}", init)
    if frames.attrs.get("camera") != camera_attrs(camera):
        raise ParameterError("--init-from frames were rendered with another camera", init)
