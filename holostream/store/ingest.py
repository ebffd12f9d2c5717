"""Ingest: a scan, read and preprocessed plane by plane, into a new volume store.

:func:`ingest` runs as tasks of consecutive planes (see :mod:`holostream.store.ingest_tasks`)
in this process, or on a Dask cluster, writing into a partial store at a fixed place
(``.NAME.partial`` beside a local output; on an object store the output URL itself,
marked ``complete: false`` until done) with a done marker per task and a record of its
exact inputs: an interrupted ingest resumes when run again with the same inputs, and is
refused (``--restart`` discards it) when they changed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from holostream.errors import HolostreamError, InputError, Interrupted, StoreError
from holostream.execute import run_each
from holostream.params import Execution
from holostream.progress import Progress
from holostream.store import ingest_tasks as tasks
from holostream.store import ngff
from holostream.store.histogram import Histogram
from holostream.store.ingest_tasks import READ_ERRORS as _READ_ERRORS
from holostream.store.ingest_tasks import naming as _naming
from holostream.store.limits import check_volume_size, human_size
from holostream.store.location import (
    Location,
    is_remote,
    local_folder,
    locate,
    partial_place,
    place_name,
    rmtree,
)
from holostream.store.readers import ReaderOptions, exists, open_scan
from holostream.store.source import PlaneSource
from holostream.store.units import ATTR as UNITS_ATTR
from holostream.store.units import value_attrs
from holostream.store.volume import (
    DEFAULT_COMPRESSOR,
    VolumeStore,
    VolumeWriter,
    check_output,
    interrupted,
    start_in_place,
)

log = logging.getLogger("holostream")


def write_volume(source: PlaneSource, out: str | Path, *, overwrite: bool = False,
                 compressor: str = DEFAULT_COMPRESSOR, progress: bool = True,
                 where: str | Path | None = None) -> VolumeStore:
    """Drain ``source`` plane by plane into a new volume store at ``out``."""
    out = locate(out)
    check_output(out, overwrite)
    check_volume_size(source.shape, source.dtype, where or out,
                      local_folder(out))
    with VolumeWriter(out, source.shape, source.dtype, source.geometry,
                      modality=source.modality, provenance=source.provenance,
                      description=source.description, overwrite=overwrite,
                      compressor=compressor, levels=level_method(source)) as writer, \
            Progress(f"writing {out.name}", source.shape[0], enabled=progress) as bar:
        record_values(writer, source)
        for k in range(source.shape[0]):
            writer.write_plane(k, tasks.read_checked(source, k, where))
            bar.update()
    return VolumeStore(out)


def level_method(source: PlaneSource) -> str:
    """How the store's OME-Zarr levels are downsampled: ``nearest`` for a label volume (a
    mean would invent labels), else ``mean``."""
    return "nearest" if value_attrs(source).get("labels") else "mean"


def record_values(writer: VolumeWriter, source: PlaneSource) -> None:
    """Record what the values are (units, labels: :mod:`holostream.store.units`) in the
    store being written; the writer's own attributes are added over them when it
    finishes, so a store has them exactly when it is complete."""
    assert writer._group is not None  # set by VolumeWriter.__enter__
    writer._group.attrs[UNITS_ATTR] = value_attrs(source)


def partial_ingest_path(out: str | Path | Location) -> Path | Location:
    """Where an ingest into ``out`` keeps its partial store (fixed, so it can be resumed):
    ``.NAME.partial`` beside a local ``out``; on an object store ``out`` itself, marked
    ``complete: false`` until the ingest finishes (a rename there would copy every object)."""
    return partial_place(out, ".{name}.partial", absolute=True)


def ingest(src: str | Path, out: str | Path, *, reader: ReaderOptions | None = None,
           preprocess: object | None = None, overwrite: bool = False,
           compressor: str = DEFAULT_COMPRESSOR, progress: bool = True,
           memory_limit: int | None = None, workers: int | None = None,
           scheduler: str | None = None, restart: bool = False) -> VolumeStore:
    """Read ``src`` (any supported format), preprocess it and write a volume store.

    ``reader`` tells the reader what the file cannot (raw shapes, DICOM series ...);
    ``preprocess`` is a :class:`~holostream.store.preprocess.PreprocessParams`.
    ``memory_limit`` bytes bound each process that runs tasks (planned, or refused with
    the minimum); ``workers`` starts a local Dask cluster of that many processes,
    ``scheduler`` uses a running one. ``out`` may be a URL (tasks then write into it
    wherever they run). Nothing is published at ``out`` (on an object store: marked
    complete) unless the whole volume was written; an interrupted ingest resumes from its
    partial store, ``restart`` discards it.
    """
    from holostream.store.preprocess import PreprocessParams, build_pipeline

    out = locate(out)
    remote = is_remote(out)
    src = str(src)
    check_output(out, overwrite)
    if not exists(src) and not Path(src).parent.is_dir():  # else maybe a slice prefix
        raise InputError("no such file or folder", src)
    opts = reader or ReaderOptions()
    if not remote:
        opts.out_dir = str(out.absolute().parent)
    params = preprocess if preprocess is not None else PreprocessParams()
    limit = memory_limit
    execution = Execution(workers=workers, scheduler=scheduler, memory_limit=memory_limit)
    partial = partial_ingest_path(out)
    if limit is not None:
        tasks.settle_ingest_allocator()
    try:
        source = open_scan(src, opts)
    except HolostreamError:
        raise
    except _READ_ERRORS as exc:
        raise InputError(f"cannot read: {exc}", src) from exc
    pipeline: PlaneSource | None = None
    owned = False  # the partial store is this run's to delete on an error
    local_scratch: str | None = None
    try:
        # scratch (an out-of-core reorientation's transpose): in the partial store, where
        # every worker sees it; into an object store without a cluster, on the local disk
        if remote and not execution.cluster:
            local_scratch = tempfile.mkdtemp(prefix="holostream-scratch-")
            scratch: Path | Location = Path(local_scratch)
        else:
            scratch = partial / "_scratch"
        transpose = str(scratch / "transpose.zarr")
        record = tasks.ingest_record(src, opts, params, compressor, source)
        key = tasks.record_key(record)
        state = _resume_state(partial, out, record, key, restart)
        owned = True
        if state is None:  # plan before any pass over the volume
            planning = dataclasses.replace(params, auto_crop=None, crop_margin=0)
            try:
                plan = tasks.plan_memory(build_pipeline(source, planning, str(scratch),
                                                        {"transpose_path": transpose}),
                                         limit, params.reorient_band)
            except InputError as exc:
                raise _naming(exc, src) from None
            resolved = {k: plan[k] for k in ("reorient_band", "reorient_stack") if k in plan}
            state = {"key": key, "record": record, "resolved": resolved,
                     "planned_peak": plan["planned_peak"]}
            if remote:
                start_in_place(partial)
            else:
                partial.mkdir()
            tasks.save_state(partial, state)
            (log.info if limit else log.debug)(
                "ingest planned: peak %s%s (base %s%s)", human_size(plan["planned_peak"]),
                f" within {human_size(limit)}" if limit else "", human_size(plan["base"]),
                "".join(f", {k.replace('_', ' ')} {plan[k]}"
                        for k in ("reorient_band", "reorient_stack") if k in plan))
        else:
            log.warning("resuming the interrupted ingest in %s", partial)
        state["resolved"]["transpose_path"] = transpose  # this run's: not an input
        try:
            pipeline = build_pipeline(source, params, str(scratch), state["resolved"])
        except InputError as exc:
            raise _naming(exc, src) from None
        _settle(pipeline, partial, state, src)
        return _write(pipeline, out, partial, state, src, opts, params, str(scratch),
                      overwrite=overwrite, compressor=compressor, progress=progress,
                      execution=execution)
    except (KeyboardInterrupt, Interrupted) as exc:
        if _partial_exists(partial):
            where = "the store (marked incomplete)" if remote else partial.name
            raise Interrupted(f"ingest interrupted; finished planes are kept in {where}: "
                              "run the same command again to resume", out) from None
        raise exc
    except BaseException:
        if owned:
            _discard(partial)
        raise
    finally:
        tasks.release_pipelines()
        if pipeline is not None:
            pipeline.close()
        source.close()
        if local_scratch is not None:
            shutil.rmtree(local_scratch, ignore_errors=True)


def _partial_exists(partial: Path | Location) -> bool:
    """Whether an interrupted ingest is there (on an object store: a volume store there
    marked incomplete; a complete one is an output, not a partial store)."""
    return interrupted(partial) if is_remote(partial) else partial.exists()


def _discard(partial: Path | Location) -> None:
    """Delete a failed ingest's partial store (never a complete store at a URL)."""
    if isinstance(partial, Path):
        shutil.rmtree(partial, ignore_errors=True)
        return
    with contextlib.suppress(HolostreamError, OSError):  # keep the original error
        if interrupted(partial):
            partial.rmtree()


def _resume_state(partial: Path | Location, out: Path | Location, record: dict[str, Any],
                  key: str, restart: bool) -> dict[str, Any] | None:
    """The state of an interrupted ingest to resume; refuses one of other inputs."""
    if not _partial_exists(partial):
        return None
    state = tasks.load_state(partial)
    if restart or state is None:  # nothing recorded yet: nothing finished either
        rmtree(partial)
        return None
    if state["key"] != key:
        what = tasks.first_difference(state.get("record", {}), record)
        where = place_name(partial)
        raise StoreError(f"an interrupted ingest with other inputs is {where} "
                         f"({what} changed); use --restart to discard it", out)
    return state


def _settle(pipeline: PlaneSource, partial: Path | Location, state: dict[str, Any],
            src: str) -> None:
    """Run the prior passes (auto-crop box, scratch transpose) and record their results."""
    from holostream.store.preprocess import Crop, Reorient, Stage

    s = pipeline
    while isinstance(s, Stage):
        if isinstance(s, Crop) and s.provenance.params["preprocess_stages"][-1].get(
                "mode") == "auto" and state["resolved"].get("crop_box") is None:
            state["resolved"]["crop_box"] = [list(b) for b in s.box]
            tasks.save_state(partial, state)
        if isinstance(s, Reorient) and not s.plan.streams:
            try:
                s._ensure_temp()
            except InputError as exc:
                raise _naming(exc, src) from None
        s = s.source


def _write(pipeline: PlaneSource, out: Path | Location, partial: Path | Location,
           state: dict[str, Any], src: str, opts: ReaderOptions, params: Any, scratch: str,
           *, overwrite: bool, compressor: str, progress: bool,
           execution: Execution) -> VolumeStore:
    nz = pipeline.shape[0]
    check_volume_size(pipeline.shape, pipeline.dtype, src,
                      local_folder(out))
    size = state.get("task_planes")
    todo_tasks = tasks.plan_tasks(nz, pipeline.plane_nbytes, size,
                                  multiple=ngff.task_multiple(pipeline.shape))
    if size is None:
        state["task_planes"] = todo_tasks[0][1] - todo_tasks[0][0]
        tasks.save_state(partial, state)
    recipe = tasks.Recipe(src=src, reader=opts, params=params, resolved=state["resolved"],
                          partial=str(partial), dtype=np.dtype(pipeline.dtype).name,
                          scratch=scratch)
    with VolumeWriter(out, pipeline.shape, pipeline.dtype, pipeline.geometry,
                      modality=pipeline.modality, provenance=pipeline.provenance,
                      description=pipeline.description, overwrite=overwrite,
                      compressor=compressor, partial=partial,
                      levels=level_method(pipeline)) as writer:
        record_values(writer, pipeline)
        todo = [t for t in todo_tasks if tasks.load_marker(partial, f"planes-{t[0]}") is None]
        if len(todo) < len(todo_tasks):
            log.info("resuming: %d of %d tasks already done", len(todo_tasks) - len(todo),
                     len(todo_tasks))
        _run(f"writing {out.name}", todo, nz, progress, execution,
             lambda k0, k1, on_plane: tasks.plane_task(recipe, k0, k1, on_plane),
             lambda: tasks.adopt_pipeline(recipe, pipeline))
        for k0, _ in todo_tasks:
            m = tasks.load_marker(partial, f"planes-{k0}")
            if m is None:
                raise StoreError(f"the task of planes {k0}.. left no marker", partial)
            hist = Histogram.from_parts(pipeline.dtype, m)
            writer.record(k0, [bytes(d) for d in m["digests"]], hist,
                          levels=bool(m["levels"][0]) if "levels" in m else False)
        h = writer.histogram
        if h.needs_second_pass:
            h.start_fixed()
            assert h.edges is not None and h.binned is not None
            edges = h.edges
            todo = [t for t in todo_tasks if tasks.load_marker(partial, f"hist-{t[0]}") is None]
            _run(f"histogram of {out.name}", todo, nz, progress, execution,
                 lambda k0, k1, on_plane: tasks.hist_task(str(partial), k0, k1, edges,
                                                            on_plane), None)
            for k0, _ in todo_tasks:
                m = tasks.load_marker(partial, f"hist-{k0}")
                if m is None:
                    raise StoreError(f"the histogram task of planes {k0}.. left no marker",
                                     partial)
                h.binned += m["counts"]
    return VolumeStore(out)


def _run(label: str, todo: list[tuple[int, int]], nz: int, progress: bool,
         execution: Execution, task: Callable[[int, int, Any], int],
         adopt: Callable[[], None] | None) -> None:
    """Run ``task(k0, k1, on_plane)`` for each of ``todo`` through the executor (here, in
    order, or on a Dask cluster); progress in planes."""
    done = nz - sum(k1 - k0 for k0, k1 in todo)
    with Progress(label, nz, enabled=progress) as bar:
        bar.update(done)
        run_each(task, todo, execution, bar, name=f"ingest-{label}", before_local=adopt)
