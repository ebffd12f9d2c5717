"""The frame store: a rendered view sequence, written by render tasks, read one view at
a time by exports, the viewer and exposure jobs.

A Zarr v3 group with ``color`` (V, H, W, 3) float32, premultiplied by coverage, and
``coverage`` (V, H, W) float32, chunked one view × one row band per chunk so two tasks
never write the same chunk. Attributes hold every view's camera, the render
parameters, the volume store's keys and which tasks are complete. While a render runs
the store lives under a hidden ``.NAME.partial`` folder beside its final path (fixed,
so an interrupted render can be found and resumed); it is renamed into place only
when every task is done. On an object store (where a rename copies every object) the
partial store is the final place itself, marked ``complete: false`` until the render
finishes: readers refuse it as incomplete, and the same command resumes it.

Every chunk is written, even one equal to the fill value (zarr's ``write_empty_chunks``
array config, off by default, is turned on by :func:`frame_arrays` and the writer), so a
finished view is provably present: all its chunks exist. :meth:`FrameStore.missing_chunks`
lists the views whose chunks do not, :meth:`FrameStore.verify_complete` refuses them, and
:meth:`FrameWriter.publish` records the chunks it finds (``chunks_written``).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.core.sync import sync

from holostream import __version__
from holostream.errors import StoreError
from holostream.store.location import (
    Location,
    is_remote,
    locate,
    open_group,
    partial_place,
    rmtree,
)
from holostream.store.volume import (
    _marker,
    _open_checked,
    blosc,
    check_output,
    interrupted,
    publish,
)

log = logging.getLogger("holostream")

KIND = "frames"
DONE_DIR = "_done"
ARRAYS = ("color", "coverage")
WRITE_EVERY_CHUNK = {"write_empty_chunks": True}
"""zarr array config of every frame-store writer: no chunk is left to the fill value."""


def frame_arrays(folder: str | Path | Location, mode: str = "r+") -> tuple[Any, Any]:
    """``(color, coverage)`` of the (partial) frame store at ``folder``, opened so that
    writes store every chunk (:data:`WRITE_EVERY_CHUNK`)."""
    group = open_group(locate(folder), mode=mode)
    return tuple(group[name].with_config(WRITE_EVERY_CHUNK)  # type: ignore[return-value]
                 for name in ARRAYS)


def view_ranges(views: Iterable[int], limit: int = 12) -> str:
    """``[0, 1, 2, 5, 7, 8]`` → ``"0–2, 5, 7–8"`` (shortened past ``limit`` runs)."""
    runs: list[tuple[int, int]] = []
    for v in sorted(views):
        if runs and v == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], v)
        else:
            runs.append((v, v))
    text = [f"{a}" if a == b else f"{a}–{b}" for a, b in runs[:limit]]
    if len(runs) > limit:
        text.append("…")
    return ", ".join(text)


def _stored_keys(array: Any) -> set[str]:
    """Keys (relative to the array) of the chunks of ``array`` that exist in its store."""
    prefix = array.store_path.path.rstrip("/") + "/"

    async def listing() -> list[str]:
        return [k async for k in array.store_path.store.list_prefix(prefix)]

    return {k[len(prefix):] for k in sync(listing())}


def missing_chunks(color: Any, coverage: Any, views: Iterable[int]) -> dict[int, int]:
    """``{view: chunks absent}`` over ``views`` for the frame arrays (both counted; every
    view has ``H / band`` chunks in each array)."""
    views = list(views)
    missing: dict[int, int] = {}
    for array in (color, coverage):
        for v, n in _absent(array, views).items():
            missing[v] = missing.get(v, 0) + n
    return dict(sorted(missing.items()))


def _absent(array: Any, views: list[int]) -> dict[int, int]:
    """``{view: chunks of array absent}`` over ``views`` (one listing of the store)."""
    have = _stored_keys(array)
    rest = (0,) * (array.ndim - 2)
    absent = {v: sum(array.metadata.encode_chunk_key((v, b, *rest)) not in have
                     for b in range(array.cdata_shape[1])) for v in views}
    return {v: n for v, n in absent.items() if n}


def damaged_message(missing: dict[int, int], total: int) -> str:
    """One line naming the views of ``missing`` (from :func:`missing_chunks`)."""
    return (f"damaged frame store: views {view_ranges(missing)} ({len(missing)} of {total}) "
            f"have missing chunks ({sum(missing.values())} chunks); render the store again")


def mark_task_done(folder: str | Path | Location, name: str) -> None:
    """Record task ``name`` of the (partial) frame store at ``folder`` as complete: one
    marker file (object) each, after its chunks are written."""
    d = locate(folder) / DONE_DIR
    d.mkdir(exist_ok=True)
    (d / name).write_text("done\n")


def _done_markers(folder: Path | Location) -> set[str]:
    d = folder / DONE_DIR
    return {p.name for p in d.iterdir()} if d.is_dir() else set()


def partial_frames_path(final: str | Path | Location) -> Path | Location:
    """Where a render into ``final`` keeps its partial store: a hidden sibling, or on an
    object store ``final`` itself."""
    return partial_place(final, ".{name}.partial")


def _is_partial(path: Path | Location) -> bool:
    """Whether the partial place of a render holds an interrupted render."""
    return interrupted(path, KIND) if is_remote(path) else path.exists()


class FrameWriter:
    """Create (or reopen, to resume) the partial frame store of a render.

    ``attrs`` must describe the render completely (cameras, parameters, input keys):
    a partial store whose ``attrs["render_key"]`` differs is never resumed.
    """

    def __init__(self, path: str | Path, views: int, height: int, width: int,
                 band: int, attrs: dict[str, Any], *, overwrite: bool = False,
                 resume: bool = False, compressor: str = "lz4") -> None:
        self.final = locate(path)
        self.tmp = partial_frames_path(self.final)
        self.shape = (int(views), int(height), int(width))
        if min(self.shape) <= 0:
            raise StoreError(f"frame store shape {self.shape} is empty", self.final)
        self.band = max(1, min(int(band), self.shape[1]))
        self.attrs = dict(attrs)
        self.resumed = False
        check_output(self.final, overwrite, KIND)
        if resume and _is_partial(self.tmp):
            group = open_group(self.tmp, mode="r+")
            old = group.attrs.get("render_key")
            if old != self.attrs.get("render_key"):
                raise StoreError("an interrupted render of different inputs or parameters "
                                 "is in the way (use --restart to discard it)", self.tmp)
            self.group, self.resumed = group, True
        else:
            rmtree(self.tmp)
            self.group = open_group(self.tmp, mode="w", zarr_format=3)
            self.group.attrs.update({**self.attrs, "holostream": _marker(KIND, False),
                                     "done": [], "software": __version__})
            v, h, w = self.shape
            self.group.create_array("color", shape=(v, h, w, 3), chunks=(1, self.band, w, 3),
                                    dtype="float32", compressors=blosc(compressor, 4),
                                    fill_value=0.0, dimension_names=("view", "y", "x", "c"))
            self.group.create_array("coverage", shape=(v, h, w), chunks=(1, self.band, w),
                                    dtype="float32", compressors=blosc(compressor, 4),
                                    fill_value=0.0, dimension_names=("view", "y", "x"))
        self.color = self.group["color"].with_config(WRITE_EVERY_CHUNK)
        self.coverage = self.group["coverage"].with_config(WRITE_EVERY_CHUNK)

    @property
    def done(self) -> set[str]:
        """Names of the tasks recorded as complete (one marker file each, so tasks on
        different threads, processes or machines never race on one attribute)."""
        return _done_markers(self.tmp)

    def write(self, views: slice, rows: slice, color: np.ndarray, coverage: np.ndarray) -> None:
        """Store one task's result (views × rows; rows aligned to the band chunks)."""
        try:
            self.color[views, rows] = color
            self.coverage[views, rows] = coverage
        except OSError as exc:
            raise StoreError(f"cannot write frames: {exc.strerror or exc}", self.tmp) from exc

    def mark_done(self, names: list[str]) -> None:
        """Record tasks as complete (after their chunks are written)."""
        for name in names:
            mark_task_done(self.tmp, name)

    def publish(self, extra: dict[str, Any] | None = None) -> FrameStore:
        """Record the chunks written (``chunks_written``: per array, those stored and the
        views lacking any, counted from the store itself), mark the store complete and move
        it into place. Readers refuse views with missing chunks
        (:meth:`FrameStore.verify_complete`)."""
        views = list(range(self.shape[0]))
        per_array = int(np.prod(self.coverage.cdata_shape))
        absent = {name: _absent(a, views) for name, a in
                  (("color", self.color), ("coverage", self.coverage))}
        chunks: dict[str, Any] = {name: per_array - sum(a.values())
                                  for name, a in absent.items()}
        missing = sorted(set(absent["color"]) | set(absent["coverage"]))
        chunks.update(per_array=per_array, views_missing=missing)
        if missing:
            log.warning("%s", damaged_message(
                {v: absent["color"].get(v, 0) + absent["coverage"].get(v, 0)
                 for v in missing}, self.shape[0]))
        self.group.attrs.update({**(extra or {}), "done": sorted(self.done),
                                 "chunks_written": chunks,
                                 "holostream": _marker(KIND, True)})
        rmtree(self.tmp / DONE_DIR)
        rmtree(self.tmp / "_checkpoints")
        if self.final != self.tmp and self.final.exists():
            check_output(self.final, overwrite=True, kind=KIND)
        publish(self.tmp, self.final)
        return FrameStore(self.final)

    @staticmethod
    def discard_partial(final: str | Path) -> None:
        """Delete an interrupted render's partial store (``--restart``); on an object store
        never a finished one (that is ``--overwrite``'s)."""
        partial = partial_frames_path(final)
        if not isinstance(partial, Location) or interrupted(partial, KIND):
            rmtree(partial)


class FrameStore:
    """An open, complete frame store; read views one at a time."""

    def __init__(self, path: str | Path | Location, allow_partial: bool = False) -> None:
        self.path = locate(path)
        if isinstance(self.path, Location):  # a partial store there is the store itself
            self.group = _open_checked(self.path, KIND, "r", allow_incomplete=allow_partial)
        else:
            if allow_partial and not self.path.exists() and \
                    partial_frames_path(self.path).exists():
                self.path = partial_frames_path(self.path)
            if allow_partial and ".partial" in self.path.name:
                self.group = zarr.open_group(self.path, mode="r")
            else:
                self.group = _open_checked(self.path, KIND, "r")
        self.attrs: dict[str, Any] = dict(self.group.attrs)
        self.color = self.group["color"]
        self.coverage = self.group["coverage"]

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(V, H, W)``."""
        return tuple(self.coverage.shape)  # type: ignore[return-value]

    @property
    def views(self) -> int:
        return self.shape[0]

    @property
    def complete(self) -> bool:
        return bool(self.attrs.get("holostream", {}).get("complete", False))

    def read_view(self, v: int) -> tuple[np.ndarray, np.ndarray]:
        """``(color (H, W, 3), coverage (H, W))`` of view ``v``, premultiplied."""
        if not 0 <= v < self.views:
            raise StoreError(f"view {v} is outside 0..{self.views - 1}", self.path)
        return np.asarray(self.color[v]), np.asarray(self.coverage[v])

    def missing_views(self) -> list[int]:
        """Views not fully rendered (from the completed tasks recorded)."""
        if self.complete:
            return []
        rows = np.zeros((self.views, self.shape[1]), bool)
        done = set(self.attrs.get("done", [])) | _done_markers(self.path)
        for task in self.attrs.get("tasks", []):
            if task["name"] in done:
                rows[task["v0"]:task["v1"], task["y0"]:task["y1"]] = True
        covered = rows.all(axis=1)
        return [int(v) for v in np.flatnonzero(~covered)]

    def missing_chunks(self, views: Iterable[int] | None = None) -> dict[int, int]:
        """``{view: chunks absent}`` among ``views`` (default: every finished view, i.e. all
        but :meth:`missing_views`); empty for an intact store."""
        if views is None:
            unfinished = set(self.missing_views())
            views = [v for v in range(self.views) if v not in unfinished]
        return missing_chunks(self.color, self.coverage, views)

    def verify_complete(self, views: Iterable[int] | None = None) -> None:
        """Refuse (:class:`StoreError`, one line naming the views) a store whose finished
        views — or ``views`` — lack chunks: deleted or lost files, never rendered fill.
        Exports, composites and the viewer call it (through ``open_frame_source``) before
        reading a view; an exposure must too."""
        missing = self.missing_chunks(views)
        if missing:
            raise StoreError(damaged_message(missing, self.views), self.path)

    def flatten(self, v: int, background: tuple[float, float, float] | None = None
                ) -> np.ndarray:
        """View ``v`` composited onto a background: ``C + (1 − A)·bg`` (H, W, 3)."""
        color, cov = self.read_view(v)
        bg = np.asarray(background if background is not None
                        else self.attrs.get("background", (0.0, 0.0, 0.0)), np.float32)
        return color + (1.0 - cov)[..., None] * bg


def open_frames(path: str | Path, allow_partial: bool = False) -> FrameStore:
    return FrameStore(path, allow_partial=allow_partial)
