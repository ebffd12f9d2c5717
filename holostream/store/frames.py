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
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import zarr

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

KIND = "frames"
DONE_DIR = "_done"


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
        self.color = self.group["color"]
        self.coverage = self.group["coverage"]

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
        """Mark the store complete and move it into place."""
        self.group.attrs.update({**(extra or {}), "done": sorted(self.done),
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

    def flatten(self, v: int, background: tuple[float, float, float] | None = None
                ) -> np.ndarray:
        """View ``v`` composited onto a background: ``C + (1 − A)·bg`` (H, W, 3)."""
        color, cov = self.read_view(v)
        bg = np.asarray(background if background is not None
                        else self.attrs.get("background", (0.0, 0.0, 0.0)), np.float32)
        return color + (1.0 - cov)[..., None] * bg


def open_frames(path: str | Path, allow_partial: bool = False) -> FrameStore:
    return FrameStore(path, allow_partial=allow_partial)
