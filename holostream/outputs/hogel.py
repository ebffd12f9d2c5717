"""Hogel images for direct-write holographic printers: the pixel-to-view transpose.

A hogel is one point of the hologram; it emits, in each viewing direction, what that
direction's view shows at that point. For a horizontal-parallax-only stereogram of
``n`` views, hogel ``(y, u)`` (hologram row ``y``, column ``u``, the post-processed
frames' pixel grid) holds pixel ``(y, u)`` of every view, ordered by view: a 1 × n line.

HPO printers expose a whole hologram column of hogels at once (a vertical strip through a
cylindrical lens), so the hogels of column ``u`` are written together as one image,
``OUT/hogel_{u:05d}.png``, of shape ``(H, n, 3)``::

    hogel_u[y, i, c] = view_{views[i]}[y, u, c]        (u = 0 … W − 1, i = 0 … n − 1)

i.e. image row ``y`` is hogel ``(y, u)``, its column ``i`` the ``i``-th exported view in
ascending order (column 0 = view 0 = the leftmost eyepoint). A printer whose optics
mirror the directions flips each image left-right. ``export.json`` lists the views.

The transpose is out of core, reading every view once: views are rendered a block at a
time (as many as ``memory`` bytes hold), each block is written column-major to a scratch
file in the output's temporary folder, then each hogel image is gathered from its
column's pieces. Memory is the block plus one hogel image; the scratch file, as large
as the output, is deleted when done.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from holostream.errors import ParameterError
from holostream.outputs.images import write_image
from holostream.outputs.output import MANIFEST, OutputDir, manifest, write_manifest
from holostream.outputs.postprocess import (
    MAX_SIDE,
    PostParams,
    check_area,
    output_size,
    render_view,
)
from holostream.outputs.sequence import image_suffix
from holostream.progress import Progress
from holostream.store.frames import FrameStore

DEFAULT_MEMORY = 256 * 2**20


def hogel_name(u: int, suffix: str) -> str:
    return f"hogel_{u:05d}{suffix}"


def views_per_block(height: int, width: int, itemsize: int, memory: int) -> int:
    """How many rendered views of ``height × width × 3`` fit in ``memory`` bytes (≥ 1)."""
    return int(max(1, memory // (height * width * 3 * itemsize)))


def memory_from_mib(mib: float) -> int:
    """``--memory`` (MiB, a positive number) as bytes for :func:`write_hogels`."""
    try:
        value = float(mib)
    except (TypeError, ValueError):
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        shown = f"{value:g}" if math.isfinite(value) or math.isinf(value) else repr(mib)
        raise ParameterError(f"hogel memory (--memory) must be a positive number of MiB, "
                             f"not {shown}")
    return max(1, int(value * 2**20))


def write_hogels(frames: FrameStore, views: list[int], out: str | Path, post: PostParams,
                 image_format: str = "png", memory: int = DEFAULT_MEMORY,
                 overwrite: bool = False, progress: bool = True) -> Path:
    """Write one hogel-column image per output column into folder ``out`` (see module)."""
    suffix = image_suffix(image_format, post, colour=True)
    n = len(views)
    if n > MAX_SIDE:
        raise ParameterError(f"{n} views make hogel images wider than {MAX_SIDE} pixels")
    if isinstance(memory, bool) or not isinstance(memory, int) or memory <= 0:
        raise ParameterError(f"hogel memory must be a positive number of bytes, not {memory!r}")
    _, h, w = frames.shape
    oh, ow = output_size(post, h, w)
    check_area(n, oh, f"a hogel image ({n}x{oh})")
    dtype = post.dtype
    per_block = min(n, views_per_block(oh, ow, dtype.itemsize, memory))
    blocks = [(i0, min(n, i0 + per_block)) for i0 in range(0, n, per_block)]
    files = []
    with OutputDir(out, overwrite) as tmp, Progress("hogels", n + ow, "views+columns",
                                                    enabled=progress) as bar:
        scratch = tmp / ".transpose.scratch"
        with open(scratch, "w+b") as f:
            offsets = []
            for i0, i1 in blocks:  # stage 1: views → column-major pieces, [u][y][i][c]
                block = np.empty((ow, oh, i1 - i0, 3), dtype)
                for j, v in enumerate(views[i0:i1]):
                    block[:, :, j, :] = render_view(frames, v, post).transpose(1, 0, 2)
                    bar.update()
                offsets.append(f.tell())
                f.write(block.tobytes())
                del block
            f.flush()
            fd = f.fileno()
            for u in range(ow):  # stage 2: each column's pieces → one hogel image
                hogel = np.empty((oh, n, 3), dtype)
                for (i0, i1), offset in zip(blocks, offsets, strict=True):
                    size = oh * (i1 - i0) * 3 * dtype.itemsize
                    piece = os.pread(fd, size, offset + u * size)
                    hogel[:, i0:i1] = np.frombuffer(piece, dtype).reshape(oh, i1 - i0, 3)
                name = hogel_name(u, suffix)
                write_image(tmp / name, hogel)
                files.append(name)
                bar.update()
        scratch.unlink()
        write_manifest(tmp / MANIFEST, manifest(
            "hogel", frames, views=views, layout="hogel_u[y, i, c] = view[views[i]][y, u, c]",
            hogel_shape=[oh, n, 3], columns=ow, view_blocks=len(blocks), post=post.to_dict(),
            files=files))
    return Path(out)
