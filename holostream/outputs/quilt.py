"""Looking Glass quilts: the views tiled in one image for light-field displays.

Convention (Looking Glass Factory, "Quilts"): ``columns × rows`` tiles; tile ``i`` (view
``i`` of the quilt) sits in column ``i mod columns`` and row ``i div columns`` counted
**from the bottom**, so view 0 (the leftmost eyepoint) is the bottom-left tile and the
last view the top-right one. The file name ends ``_qs{columns}x{rows}a{aspect}`` before
the suffix (e.g. ``heart_qs8x6a0.75.png``), ``aspect`` being one tile's width / height;
Looking Glass tools read the layout from it.

A store with more views than tiles contributes ``columns × rows`` views spread evenly
over the view zone (first and last included); fewer views than tiles is refused. The
quilt is built one view at a time into the output image.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from holostream.errors import ParameterError
from holostream.outputs.images import check_suffix, write_image
from holostream.outputs.output import OutputFile, manifest, write_manifest
from holostream.outputs.postprocess import (
    MAX_SIDE,
    PostParams,
    check_area,
    output_size,
    render_view,
)
from holostream.outputs.source import evenly
from holostream.progress import Progress
from holostream.store.frames import FrameStore

PORTRAIT = (8, 6)
"""Looking Glass Portrait's quilt layout (columns, rows)."""
_SUFFIX = re.compile(r"_qs(\d+)x(\d+)(?:a([0-9]*\.?[0-9]+))?$", re.IGNORECASE)


def format_aspect(aspect: float) -> str:
    """``0.75`` → ``"0.75"``, ``16/9`` → ``"1.7778"``, ``1.0`` → ``"1"``."""
    return f"{aspect:.4f}".rstrip("0").rstrip(".")


def quilt_name(out: str | Path, columns: int, rows: int, aspect: float) -> Path:
    """``out`` with the ``_qs{c}x{r}a{aspect}`` suffix (replacing one already there)."""
    out = Path(out)
    stem = _SUFFIX.sub("", out.stem)
    return out.with_name(f"{stem}_qs{columns}x{rows}a{format_aspect(aspect)}"
                         f"{out.suffix or '.png'}")


def parse_quilt_name(path: str | Path) -> tuple[int, int, float | None] | None:
    """``(columns, rows, aspect)`` from a quilt file name, or ``None``."""
    m = _SUFFIX.search(Path(path).stem)
    if not m:
        return None
    return int(m.group(1)), int(m.group(2)), float(m.group(3)) if m.group(3) else None


def default_layout(n: int) -> tuple[int, int]:
    """8 × 6 (Looking Glass Portrait) with 48 views or more; else a near-square grid,
    ``rows = ⌊√n⌋`` and ``columns = ⌊n / rows⌋``."""
    if n >= PORTRAIT[0] * PORTRAIT[1]:
        return PORTRAIT
    rows = max(1, math.isqrt(n))
    return max(1, n // rows), rows


def tile_origin(i: int, columns: int, rows: int, tile_h: int, tile_w: int) -> tuple[int, int]:
    """``(y, x)`` of tile ``i``'s top-left pixel: view 0 bottom-left, rows upward."""
    return (rows - 1 - i // columns) * tile_h, (i % columns) * tile_w


def write_quilt(frames: FrameStore, views: list[int], out: str | Path, post: PostParams,
                columns: int | None = None, rows: int | None = None,
                overwrite: bool = False, progress: bool = True) -> Path:
    """Write the quilt image; returns its path (``out`` with the ``_qs…`` suffix)."""
    if (columns is None) != (rows is None):
        raise ParameterError("give both --columns and --rows, or neither")
    if columns is None or rows is None:
        columns, rows = default_layout(len(views))
    for name, n in (("columns", columns), ("rows", rows)):
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 64:
            raise ParameterError(f"quilt {name} must be a whole number in 1..64, not {n!r}")
    tiles = columns * rows
    if tiles > len(views):
        raise ParameterError(f"a {columns}x{rows} quilt needs {tiles} views; "
                             f"only {len(views)} are available")
    chosen = evenly(views, tiles)
    _, h, w = frames.shape
    th, tw = output_size(post, h, w)
    if th * rows > MAX_SIDE or tw * columns > MAX_SIDE:
        raise ParameterError(f"the quilt would be {tw * columns}x{th * rows} pixels "
                             f"(over {MAX_SIDE}); resize the tiles (--resize)")
    check_area(tw * columns, th * rows, f"the quilt ({tw * columns}x{th * rows})")
    out = check_suffix(out, (".png", ".tif", ".tiff"), "quilt")
    if out.suffix.lower() == ".png" and post.bits == 16:
        raise ParameterError("a 16-bit quilt needs a .tif output (or --bits 8)")
    path = quilt_name(out, columns, rows, tw / th)
    target = OutputFile(path, overwrite)
    canvas = np.zeros((th * rows, tw * columns, 3), post.dtype)
    with Progress("quilt", tiles, "views", enabled=progress) as bar:
        for i, v in enumerate(chosen):
            y, x = tile_origin(i, columns, rows, th, tw)
            canvas[y:y + th, x:x + tw] = render_view(frames, v, post)
            bar.update()
    with target as tmp:
        write_image(tmp, canvas)
    write_manifest(path.with_name(path.name + ".json"),
                   manifest("quilt", frames, views=chosen, columns=columns, rows=rows,
                            tile=[tw, th], aspect=tw / th, post=post.to_dict(),
                            files=[path.name]))
    return path
