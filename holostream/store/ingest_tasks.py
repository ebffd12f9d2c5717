"""The parts of an ingest that tasks run, and what plans them.

An ingest is split into tasks of consecutive output planes. Every preprocessing stage
gives random access to a plane range once two things are settled by a prior pass in the
process that plans the ingest: the box of an auto-crop, and the scratch transpose of an
out-of-core reorientation (both recorded in :class:`Recipe`). Each task then opens the
source itself from its path, rebuilds the pipeline from the recipe, reads, preprocesses
and writes its own planes (one plane per chunk: tasks never share a chunk) into the
partial store, and leaves a done marker holding its planes' digests and its part of the
histogram, so the content key and histogram do not depend on how the work was split.
The partial store, its record and its markers may be at a URL (an object store, where
a store is written in place): tasks are given its ``str`` and open it themselves.

Memory (:func:`plan_memory`): what a process running tasks holds is its base (the
interpreter, numpy, zarr, scipy: measured as the current RSS) plus, per stage, the planes
it keeps (sliding windows, a reorientation band) plus the largest temporaries of any one
stage, plus the write (zarr's encode buffers, the histogram's ``bincount``).
"""

from __future__ import annotations

import hashlib
import io
import json
import struct
import threading
import zlib
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from holostream.errors import HolostreamError, InputError, ParameterError, StoreError
from holostream.memstat import process_base, set_malloc
from holostream.store.histogram import Histogram
from holostream.store.limits import WINDOW_PLANES, human_size
from holostream.store.location import Location, locate, open_array, write_atomic
from holostream.store.readers import ReaderOptions, open_scan
from holostream.store.source import PlaneSource
from holostream.tasklog import log_task

#: errors that libraries raise on corrupt files, turned into one-line input errors
READ_ERRORS = (ValueError, OSError, EOFError, zlib.error, struct.error, KeyError, IndexError)
DONE_DIR = "_done"
STATE_FILE = "_ingest.json"
#: output bytes per task: small enough to lose little on a kill, large enough that the
#: marker and scheduling cost (~ms) stays far below the task's work
TASK_BYTES = 8 << 20
MAX_TASK_PLANES = 64
#: slack over the modelled working set (allocator rounding, zarr's event loop, numpy)
SLACK = 8 << 20


def naming(exc: InputError, where: str | Path | None) -> InputError:
    """``exc``, or the same error naming ``where`` when it names no file (a stage's)."""
    return exc if exc.path is not None or where is None else InputError(str(exc), where)


def read_checked(source: PlaneSource, k: int, where: str | Path | None) -> np.ndarray:
    """Plane ``k`` of ``source``; library errors become one-line :class:`InputError`."""
    try:
        return source.read_plane(k)
    except InputError as exc:
        raise naming(exc, where) from None
    except HolostreamError:
        raise
    except READ_ERRORS as exc:
        raise InputError(f"cannot read plane {k}: {exc}", where or "input") from exc


# ---------------------------------------------------------------- the recipe

@dataclass(frozen=True)
class Recipe:
    """Everything a task needs to rebuild the pipeline in its own process."""

    src: str
    reader: ReaderOptions
    params: Any  # PreprocessParams
    resolved: dict[str, Any]
    partial: str
    dtype: str
    #: where the pipeline may keep scratch (``partial/_scratch``, or a local folder)
    scratch: str

    @property
    def ident(self) -> str:
        doc = json.dumps([self.src, asdict(self.reader), self.params.to_dict(), self.resolved,
                          self.partial, self.scratch], sort_keys=True, default=str)
        return hashlib.sha256(doc.encode()).hexdigest()[:16]


_local = threading.local()


def adopt_pipeline(recipe: Recipe, pipeline: PlaneSource) -> None:
    """Let tasks run in this thread use ``pipeline`` (the planner's own) for ``recipe``."""
    _local.pipelines = {recipe.ident: pipeline}


def _pipeline(recipe: Recipe) -> PlaneSource:
    """The recipe's pipeline, built once per thread of a process (tasks of one ingest
    reuse it, so its sliding windows carry over between consecutive tasks)."""
    cache: dict[str, PlaneSource] = getattr(_local, "pipelines", {})
    pipe = cache.get(recipe.ident)
    if pipe is None:
        from holostream.store.preprocess import build_pipeline

        for old in cache.values():
            old.close()
        try:
            source = open_scan(recipe.src, replace(recipe.reader))
        except HolostreamError:
            raise
        except READ_ERRORS as exc:
            raise InputError(f"cannot read: {exc}", recipe.src) from exc
        try:
            pipe = build_pipeline(source, recipe.params, recipe.scratch, recipe.resolved)
        except InputError as exc:
            raise naming(exc, recipe.src) from None
        cache = {recipe.ident: pipe}
        _local.pipelines = cache
    return pipe


def release_pipelines() -> None:
    """Close the pipelines this thread holds."""
    for pipe in getattr(_local, "pipelines", {}).values():
        pipe.close()
    _local.pipelines = {}


# ---------------------------------------------------------------- tasks

def _open_data(partial: str) -> Any:
    return open_array(locate(partial) / "data", mode="r+")


def plane_task(recipe: Recipe, k0: int, k1: int, on_plane: Any = None) -> int:
    """Read, preprocess and write planes ``k0:k1`` (and the OME-Zarr level planes they
    give); leave their done marker."""
    from holostream.store.ngff import TaskLevels
    from holostream.store.volume import plane_digest

    pipe = _pipeline(recipe)
    data = _open_data(recipe.partial)
    dtype = np.dtype(recipe.dtype)
    hist = Histogram(dtype)
    digests = []
    levels = TaskLevels(recipe.partial, data.shape, k0, k1)
    for k in range(k0, k1):
        plane = np.ascontiguousarray(read_checked(pipe, k, recipe.src), dtype=dtype)
        if plane.shape != tuple(data.shape[1:]):
            raise StoreError(f"plane {k} has shape {plane.shape}, expected "
                             f"{tuple(data.shape[1:])}", recipe.partial)
        try:
            data[k] = plane
        except OSError as exc:
            raise StoreError(f"cannot write plane {k}: {exc.strerror or exc}",
                             recipe.partial) from exc
        digests.append(plane_digest(plane))
        hist.add(plane)
        levels.push(plane)
        del plane
        if on_plane is not None:
            on_plane()
    parts = hist.to_parts()
    _save_marker(recipe.partial, f"planes-{k0}", k1=np.array([k1]),
                 levels=np.array([levels.finish()]),
                 digests=np.frombuffer(b"".join(digests), np.uint8).reshape(-1, 32), **parts)
    log_task(f"ingest planes {k0}")
    return k1 - k0


def hist_task(partial: str, k0: int, k1: int, edges: np.ndarray, on_plane: Any = None) -> int:
    """The fixed-bin histogram of stored planes ``k0:k1`` (float data's second pass)."""
    data = _open_data(partial)
    counts = np.zeros(len(edges) - 1, np.int64)
    for k in range(k0, k1):
        counts += np.histogram(np.asarray(data[k]), bins=edges)[0]
        if on_plane is not None:
            on_plane()
    _save_marker(partial, f"hist-{k0}", counts=counts)
    log_task(f"ingest histogram {k0}")
    return k1 - k0


def _save_marker(partial: str, name: str, **arrays: np.ndarray) -> None:
    """Write a task's marker whole or not at all (a renamed file, or one object)."""
    d = locate(partial) / DONE_DIR
    d.mkdir(exist_ok=True)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_atomic(d / f"{name}.npz", buf.getvalue())


def load_marker(partial: str | Path | Location, name: str) -> dict[str, np.ndarray] | None:
    """A task's marker (``None`` when the task has not finished)."""
    path = locate(partial) / DONE_DIR / f"{name}.npz"
    try:
        data = path.read_bytes()  # one request on an object store
    except FileNotFoundError:
        return None
    try:
        with np.load(io.BytesIO(data)) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, zlib.error):
        return None  # torn by a kill: the task runs again


def plan_tasks(nz: int, plane_bytes: int, size: int | None = None, multiple: int = 1
               ) -> list[tuple[int, int]]:
    """Tasks of ``size`` consecutive planes (default: about :data:`TASK_BYTES` each,
    rounded down to a ``multiple`` of planes, at least one multiple)."""
    if size is None:
        size = int(np.clip(TASK_BYTES // max(plane_bytes, 1), 1, MAX_TASK_PLANES))
        size = max(multiple, size - size % multiple)
    return [(k0, min(k0 + size, nz)) for k0 in range(0, nz, size)]


# ---------------------------------------------------------------- resume state

def ingest_record(src: str, reader: ReaderOptions, params: Any, compressor: str,
                  source: PlaneSource) -> dict[str, Any]:
    """The exact inputs of an ingest: source files (SHA-256, as provenance records them),
    reader options, preprocessing parameters and compressor."""
    opts = asdict(reader)
    opts.pop("out_dir", None)
    return {"source": str(Path(src).absolute()), "files": source.provenance.files,
            "reader": opts,
            "preprocess": params.to_dict(), "compressor": compressor}


def record_key(record: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(record, sort_keys=True, default=str).encode()
                          ).hexdigest()[:32]


def first_difference(old: dict[str, Any], new: dict[str, Any]) -> str:
    """A short name of what differs between two records (for the refusal)."""
    new = json.loads(json.dumps(new, default=str))  # tuples as the stored lists
    for part in ("files", "source", "reader", "preprocess", "compressor"):
        a, b = old.get(part), new.get(part)
        if a == b:
            continue
        if part == "files":
            return "the source files"
        if isinstance(a, dict) and isinstance(b, dict):
            for key in sorted(set(a) | set(b)):
                if a.get(key) != b.get(key):
                    return f"{part} option {key}"
        return part
    return "the record"


def load_state(partial: Path | Location) -> dict[str, Any] | None:
    """The record an ingest saved in its partial store (``None``: none, or unreadable)."""
    try:
        state = json.loads((partial / STATE_FILE).read_text())
    except (OSError, ValueError):
        return None
    return state if isinstance(state, dict) and "key" in state else None


def save_state(partial: Path | Location, state: dict[str, Any]) -> None:
    """Save the ingest's record whole (a renamed file, or one object)."""
    write_atomic(partial / STATE_FILE, json.dumps(state, indent=1, default=str).encode())


# ---------------------------------------------------------------- memory

def settle_ingest_allocator() -> None:
    """glibc malloc for a capped ingest: two arenas, planes from mmap (returned on free)."""
    set_malloc(2, 1 << 20, 1 << 20)


def _voxels(s: PlaneSource) -> int:
    return int(s.shape[1]) * int(s.shape[2])


def _stage_cost(s: PlaneSource, band: int, stack: int) -> tuple[int, int, int]:
    """``(held, transient, prior)`` bytes of one stage: planes it keeps between reads,
    its largest temporaries during one read, and what its prior pass holds."""
    from holostream.store.preprocess import (
        BoxFilter,
        Cast,
        Crop,
        GaussianLowpass,
        InplaneResample,
        NanCheck,
        Passthrough,
        Reorient,
        Rescale,
        Window,
        ZResample,
    )
    from holostream.store.preprocess.base import work_dtype

    out = s.plane_nbytes
    v = _voxels(s)
    w = work_dtype(s.dtype).itemsize
    if isinstance(s, Passthrough):
        return 0, 0, 0
    if isinstance(s, NanCheck):
        return 0, v + out, 0
    if isinstance(s, ZResample):  # its window of input planes (+ B-spline coefficients)
        if s.interpolation == "cubic":  # + the output sum, a new coefficient, its temporary
            coefs = 4 * v * 8 if s.window > 4 else 0
            return (s.window + 1) * s.source.plane_nbytes + coefs, 4 * v * 8, 0
        return s.window * s.source.plane_nbytes, 2 * v * w, 0
    if isinstance(s, InplaneResample):
        if s.interpolation == "cubic":  # float64 coefficients of the whole input plane
            vin = _voxels(s.source)
            mid = int(s.shape[1]) * int(s.source.shape[2]) * 8
            return 0, 3 * vin * 8 + 2 * mid + 2 * v * 8, 0
        mid = int(s.shape[1]) * int(s.source.shape[2]) * w
        return 0, 3 * mid + 3 * v * w, 0
    if isinstance(s, Reorient):
        if s.plan.streams:
            return 0, out, 0
        return band * out, 3 * band * out + out, 2 * stack * s.source.plane_nbytes
    if isinstance(s, Crop):
        return 0, out, 0
    if isinstance(s, GaussianLowpass):
        return 0, 3 * v * w, 0
    if isinstance(s, BoxFilter):
        return s.size * v * w, v * 8 + 3 * v * w, 0
    if isinstance(s, Window):
        return 0, out, 0
    if isinstance(s, Rescale):
        return 0, 2 * v * 8, 0
    if isinstance(s, Cast):
        return 0, 2 * v * max(w, 4), 0
    # a reader: its read buffer and the converted plane (DICOM decoders: one more)
    return 0, 3 * out, 0


def working_set(pipeline: PlaneSource, band: int, stack: int) -> int:
    """Modelled bytes a process running tasks of ``pipeline`` holds beyond its base."""
    from holostream.store.ngff import stream_bytes
    from holostream.store.preprocess import Stage

    chain = []
    s = pipeline
    while True:
        chain.append(s)
        if not isinstance(s, Stage):
            break
        s = s.source
    held = transient = prior = 0
    for i, st in enumerate(chain):
        h, t, p = _stage_cost(st, band, stack)
        held += h
        transient = max(transient, t)
        if p:  # a prior pass runs the stages below this one
            below = sum(_stage_cost(x, band, stack)[0] for x in chain[i + 1:])
            prior = max(prior, p + below + max(_stage_cost(x, band, stack)[1]
                                               for x in chain[i + 1:]))
    out = pipeline.plane_nbytes
    v = _voxels(pipeline)
    dt = np.dtype(pipeline.dtype)
    exact = dt.kind in "ui" and dt.itemsize <= 2
    write = 3 * out + (8 * v + (2 << 20) if exact else 0) + stream_bytes(pipeline.shape, dt)
    second = 0 if exact else 2 * out + 4 * 8 * v
    return max(held + transient + write, prior, second)


def reorient_sizes(pipeline: PlaneSource) -> tuple[int, int] | None:
    """``(band, stack)`` of the pipeline's out-of-core reorientation, if it has one."""
    from holostream.store.preprocess import Reorient, Stage

    s = pipeline
    while isinstance(s, Stage):
        if isinstance(s, Reorient) and not s.plan.streams:
            return s.band, s.stack
        s = s.source
    return None


def plan_memory(planning: PlaneSource, limit: int | None, user_band: int | None
                ) -> dict[str, Any]:
    """Reorientation band and stack for ``limit`` bytes (largest that fit), or
    :class:`ParameterError` with the minimum. ``planning`` is the pipeline built without
    the crop (an upper bound of the real one)."""
    sizes = reorient_sizes(planning)
    base = process_base(SLACK)
    if sizes is None:
        need = base + working_set(planning, 1, 1)
        if limit is not None and need > limit:
            raise _too_small(limit, need)
        return {"planned_peak": need, "base": base}
    band0, stack0 = sizes
    if limit is None:
        return {"reorient_band": band0, "reorient_stack": stack0, "base": base,
                "planned_peak": base + working_set(planning, band0, stack0)}
    bands = [user_band] if user_band else range(min(band0, WINDOW_PLANES), 0, -1)
    for band in bands:
        for stack in range(stack0, 0, -1):
            need = base + working_set(planning, band, stack)
            if need <= limit:
                return {"reorient_band": band, "reorient_stack": stack, "planned_peak": need,
                        "base": base}
    raise _too_small(limit, base + working_set(planning, bands[-1], 1))


def _too_small(limit: int, need: int) -> ParameterError:
    return ParameterError(f"memory limit {human_size(limit)} is too small for this ingest; "
                          f"the minimum is {human_size(need)} (--memory-limit)")
