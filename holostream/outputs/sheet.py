"""A contact sheet: selected views as labelled thumbnails on one 8-bit PNG.

Tiles run left to right, top to bottom, in view order, each labelled with its store view
number; by default 12 views spread evenly over the sequence.

The contact sheet of a view grid (:func:`write_contact_sheet`) shows its corner, edge and
centre views: rows ``0, (M − 1) // 2, M − 1`` by columns ``0, (N − 1) // 2, N − 1`` as a
3 × 3 sheet in the grid's own arrangement (top-left eye position top left), each tile
labelled with its row, column and view, at least :data:`CONTACT_TILE` pixels wide
(smaller frames are enlarged) and at most 256 unless ``tile_width`` is given. A grid
with fewer than 3 rows or columns shows each of them once (2 × 3, 1 × 3, …, a single
view for 1 × 1); a store without a grid is one row (first, middle and last view).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from holostream.errors import ParameterError
from holostream.outputs.grid import contact_positions, grid_shape
from holostream.outputs.images import check_suffix, write_image
from holostream.outputs.output import OutputFile, manifest, write_manifest
from holostream.outputs.postprocess import (
    MAX_SIDE,
    PostParams,
    check_area,
    output_size,
    render_view,
)
from holostream.progress import Progress
from holostream.store.frames import FrameStore

GAP = 6
LABEL = 16
SHEET_BG = (32, 32, 32)
CONTACT_TILE = 128
"""Narrowest default tile of a grid's contact sheet (pixels): room for its label."""


def write_sheet(frames: FrameStore, views: list[int], out: str | Path, post: PostParams,
                columns: int | None = None, tile_width: int | None = None,
                overwrite: bool = False, progress: bool = True,
                labels: list[str] | None = None, kind: str = "sheet",
                facts: dict[str, Any] | None = None) -> Path:
    """Write the contact sheet of ``views`` (thumbnails ``tile_width`` pixels wide),
    labelled ``labels`` (default ``view v``); ``kind`` and ``facts`` go to its sidecar."""
    out = check_suffix(out, (".png",), "contact sheet")
    n = len(views)
    columns = math.ceil(math.sqrt(n)) if columns is None else columns
    if isinstance(columns, bool) or not isinstance(columns, int) or not 1 <= columns <= 64:
        raise ParameterError(f"contact sheet columns must be in 1..64, not {columns!r}")
    rows = math.ceil(n / columns)
    _, h, w = frames.shape
    oh, ow = output_size(post, h, w)
    tw = min(ow, 256) if tile_width is None else tile_width
    if isinstance(tw, bool) or not isinstance(tw, int) or not 1 <= tw <= MAX_SIDE:
        raise ParameterError(f"tile width must be in 1..{MAX_SIDE}, not {tile_width!r}")
    th = max(1, round(oh * tw / ow))
    sw, sh = GAP + columns * (tw + GAP), GAP + rows * (th + LABEL + GAP)
    if max(sw, sh) > MAX_SIDE:
        raise ParameterError(f"the contact sheet would be {sw}x{sh} pixels (over {MAX_SIDE}); "
                             "choose fewer views or a smaller --tile-width")
    check_area(sw, sh, f"the contact sheet ({sw}x{sh})")
    target = OutputFile(out, overwrite)
    sheet = Image.new("RGB", (sw, sh), SHEET_BG)
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default()
    eight = dataclasses.replace(post, bits=8)
    with Progress("contact sheet", n, "views", enabled=progress) as bar:
        for k, v in enumerate(views):
            x = GAP + (k % columns) * (tw + GAP)
            y = GAP + (k // columns) * (th + LABEL + GAP)
            tile = Image.fromarray(render_view(frames, v, eight))
            sheet.paste(tile.resize((tw, th), Image.Resampling.LANCZOS), (x, y))
            text = f"view {v}" if labels is None else labels[k]
            draw.text((x, y + th + 2), text, fill=(220, 220, 220), font=font)
            bar.update()
    with target as tmp:
        write_image(tmp, np.asarray(sheet))
    write_manifest(out.with_name(out.name + ".json"),
                   manifest(kind, frames, views=views, columns=columns, tile=[tw, th],
                            post=post.to_dict(), files=[out.name], **(facts or {})))
    return out


def write_contact_sheet(frames: FrameStore, available: list[int], out: str | Path,
                        post: PostParams, tile_width: int | None = None,
                        overwrite: bool = False, progress: bool = True) -> Path:
    """Write the corner, edge and centre views of the store's grid (see the module)."""
    m, n = grid_shape(frames)
    positions = contact_positions(m, n)
    views = [r * n + c for r, c in positions]
    have = set(available)
    absent = [(v, r, c) for v, (r, c) in zip(views, positions, strict=True) if v not in have]
    if absent:
        v, r, c = absent[0]
        raise ParameterError(f"the contact sheet needs view {v} (row {r}, column {c}), which "
                             "is not rendered yet")
    columns = len({c for _, c in positions})
    if tile_width is None:  # wide enough for its label, at most 256
        tile_width = max(min(output_size(post, *frames.shape[1:])[1], 256), CONTACT_TILE)
    labels = [f"r{r} c{c} · view {v}" for v, (r, c) in zip(views, positions, strict=True)]
    return write_sheet(frames, views, out, post, columns, tile_width, overwrite, progress,
                       labels=labels, kind="contact-sheet",
                       facts={"grid": [m, n], "positions": [list(p) for p in positions]})
