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

The transpose reads views one at a time: for a block of columns, every view is read and
the block's columns kept, so memory is the block (``memory`` bytes at most) plus one view.
Blocks whose output would not fit are made narrower, down to one column per pass.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from holostream.errors import ParameterError
from holostream.outputs.images import write_image
from holostream.outputs.output import MANIFEST, OutputDir, manifest, write_manifest
from holostream.outputs.postprocess import MAX_SIDE, PostParams, output_size, render_view
from holostream.outputs.sequence import image_suffix
from holostream.progress import Progress
from holostream.store.frames import FrameStore

DEFAULT_MEMORY = 256 * 2**20


def hogel_name(u: int, suffix: str) -> str:
    return f"hogel_{u:05d}{suffix}"


def columns_per_pass(height: int, width: int, n: int, itemsize: int, memory: int) -> int:
    """How many hogel columns one pass over the views can gather within ``memory`` bytes."""
    per_column = height * n * 3 * itemsize
    return int(max(1, min(width, memory // per_column)))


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
    block = columns_per_pass(oh, ow, n, post.dtype.itemsize, memory)
    passes = -(-ow // block)
    files = []
    with OutputDir(out, overwrite) as tmp, Progress("hogels", passes * n, "view reads",
                                                    enabled=progress) as bar:
        for u0 in range(0, ow, block):
            u1 = min(ow, u0 + block)
            gathered = np.empty((oh, u1 - u0, n, 3), post.dtype)
            for i, v in enumerate(views):
                gathered[:, :, i, :] = render_view(frames, v, post)[:, u0:u1]
                bar.update()
            for u in range(u0, u1):
                name = hogel_name(u, suffix)
                write_image(tmp / name, np.ascontiguousarray(gathered[:, u - u0]))
                files.append(name)
            del gathered
        write_manifest(tmp / MANIFEST, manifest(
            "hogel", frames, views=views, layout="hogel_u[y, i, c] = view[views[i]][y, u, c]",
            hogel_shape=[oh, n, 3], columns=ow, passes=passes, post=post.to_dict(),
            files=files))
    return Path(out)
