"""The hogel render of a one-step printer: render the direction views with the general
sweep, then transpose them into hogel images in one streamed pass.

The rays of one direction ``(a, b)`` across all hogels form a sheared orthographic view
whose pixels are the hogels (:func:`holostream.raycast.rays.hogel_directions`), so the
whole plate is rendered by the ordinary render graph as ``n_h·n_v`` direction views of
``rows × columns`` pixels (a frame store of its own, beside the output, resumable like any
render). The final frame store holds ``V = rows·columns`` hogel images of
``n_v × n_h`` pixels, hogels row-major from the top-left, pixel ``(b, a)`` of hogel
``(r_h, c_h)`` = direction view ``b·n_h + a`` at pixel ``(r_h, c_h)``
(:func:`holostream.raycast.rays.hogel_images`), with ``attrs["grid"] = [rows, columns]``,
``attrs["camera"]`` the direction views' camera (kind ``"hogel"``) and
``attrs["hogels"]`` the :class:`~holostream.params.HogelGeometry`.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from holostream.errors import StoreError
from holostream.params import RenderParams
from holostream.raycast.rays import RayCamera, hogel_images
from holostream.raycast.render_graph import render_key
from holostream.store.frames import KIND, FrameStore, FrameWriter, open_frames
from holostream.store.location import Location, locate, partial_place, rmtree
from holostream.store.volume import check_output, open_volume

log = logging.getLogger("holostream")

#: bytes of direction-view rows held at once by the transposing pass (and their copy as
#: hogel images)
TRANSPOSE_BYTES = 32 << 20
#: bytes of whole chunks one zarr read or write of the transposing pass decodes or encodes
CALL_BYTES = 8 << 20


def directions_path(out: str | Path | Location) -> Path | Location:
    """Where a hogel render keeps its direction views: a hidden sibling of the output."""
    where = locate(out)
    if isinstance(where, Location):
        return locate(str(where).rstrip("/") + ".directions")
    return partial_place(where, ".{name}.directions")


def render_hogels(store_path: str | Path, out: str | Path | Location, params: RenderParams,
                  camera: RayCamera, render: Callable[..., FrameStore], *,
                  overwrite: bool = False, restart: bool = False, **render_args: Any
                  ) -> FrameStore:
    """Render ``params.hogels``'s direction views (``camera``) into a frame store beside
    ``out`` with ``render`` (:func:`holostream.raycast.render.render`; ``render_args`` are
    its execution arguments: memory limit, threads, workers, …), then write the hogel
    images to ``out`` and remove the direction views. A finished direction store of the
    same render is reused (a run interrupted while transposing resumes there)."""
    hogels = params.hogels
    assert hogels is not None
    out = locate(out)
    check_output(out, overwrite, KIND)  # before the sweep, not after it
    dirs_path = directions_path(out)
    dirs = None if restart else _finished(dirs_path, render_key(
        open_volume(store_path), camera, params, None))
    if dirs is None:
        dirs = render(store_path, dirs_path, params, overwrite=True, restart=restart,
                      hogel_directions=True, **render_args)
    n_h, n_v = hogels.directions
    rows, cols = hogels.rows, hogels.columns
    attrs = {k: v for k, v in dirs.attrs.items()
             if k not in ("holostream", "done", "tasks", "chunks_written", "render_key")}
    attrs.update(render_key=hashlib.sha256(
        f"hogel-images {dirs.attrs['render_key']}".encode()).hexdigest()[:32],
        grid=[rows, cols], hogels=hogels.to_dict(), directions_grid=[n_v, n_h])
    writer = FrameWriter(out, rows * cols, n_v, n_h, n_v, attrs, overwrite=overwrite)
    # hogel rows a block; each block read and written a few views (hogels) a zarr call:
    # zarr decodes a call's chunks at once, and a call across every view would hold them
    per_row = n_v * n_h * cols * 16
    step = max(1, min(rows, TRANSPOSE_BYTES // max(per_row, 1)))
    views = n_v * n_h
    call = max(1, CALL_BYTES // max(rows * cols * 16, 1))
    for r0 in range(0, rows, step):
        r1 = min(rows, r0 + step)
        color = np.empty((views, r1 - r0, cols, 3), np.float32)
        coverage = np.empty((views, r1 - r0, cols), np.float32)
        for v0 in range(0, views, call):
            v1 = min(views, v0 + call)
            color[v0:v1] = dirs.color[v0:v1, r0:r1]
            coverage[v0:v1] = dirs.coverage[v0:v1, r0:r1]
        h_color, h_coverage = hogel_images(color, hogels), hogel_images(coverage, hogels)
        del color, coverage
        h0 = r0 * cols
        hcall = max(1, CALL_BYTES // max(views * 16, 1))
        for i in range(0, h_color.shape[0], hcall):
            e = min(h_color.shape[0], i + hcall)
            writer.color[h0 + i:h0 + e] = h_color[i:e]
            writer.coverage[h0 + i:h0 + e] = h_coverage[i:e]
    frames = writer.publish()
    rmtree(dirs_path)
    log.info("hogel images: %d hogels of %d x %d directions into %s", rows * cols, n_h, n_v,
             frames.path)
    return frames


def _finished(path: Path | Location, key: str) -> FrameStore | None:
    """The direction views' store if a finished one of this render (``key``) is there."""
    try:
        frames = open_frames(path)
    except (StoreError, OSError, KeyError):  # absent or partial: render (or resume) it
        return None
    return frames if frames.complete and frames.attrs.get("render_key") == key else None

