"""The hogel images of a one-step (direct-write) printer, from a hogel store.

A hogel store's frame ``v`` is already hogel ``(r, c) = (v // columns, v mod columns)``'s
image: ``n_v × n_h`` directions, pixel ``(b, a)`` the ray seen from the eye with tangents
``(t_x(a), t_y(b))`` (:class:`~holostream.params.HogelGeometry`: ``a = 0`` the leftmost
eye, ``b = 0`` the topmost). So the export is no transpose (unlike the HPO
:mod:`holostream.outputs.hogel`): each frame is post-processed and composited over the
background like any view and written as it is.

- :func:`write_hogel_images`: folder ``OUT/`` of ``hogel_r{RRRR}_c{CCCC}.png`` (8-bit; or
  TIFF, 16-bit with ``--bits 16``) plus ``export.json``: the grid, the hogel geometry,
  the order (row-major from the top-left hogel, the order a printer exposes them in
  :class:`~holostream.params.HogelGeometry`'s plate coordinates) and the file names.
- :func:`write_hogel_mosaic`: every hogel image tiled in one image for a quick look,
  hogel ``(r, c)`` at ``(y, x) = (r·h, c·w)`` (``h × w`` the post-processed hogel), with a
  JSON sidecar.

Both need every hogel: a printer exposes the whole plate.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from holostream.errors import ParameterError
from holostream.outputs.grid import hogel_geometry
from holostream.outputs.images import check_suffix, write_image
from holostream.outputs.output import MANIFEST, OutputDir, OutputFile, manifest, write_manifest
from holostream.outputs.postprocess import (
    MAX_SIDE,
    PostParams,
    check_area,
    output_size,
    render_view,
)
from holostream.outputs.sequence import image_suffix
from holostream.outputs.source import view_digits
from holostream.progress import Progress
from holostream.store.frames import FrameStore, view_ranges

if TYPE_CHECKING:
    from holostream.params import HogelGeometry

ORDER = ("row-major from the top-left hogel: file i is store view i, hogel "
         "(row i // columns, column i mod columns); row 0 at the top, column 0 at the left")
LAYOUT = ("image[b, a] = direction (a, b): tangents (t_x(a), t_y(b)) = tan(fov/2)·((2k + 1)/n "
          "− 1), a = 0 the leftmost eye, b = 0 the topmost")


def hogel_file(row: int, column: int, geometry: HogelGeometry, suffix: str) -> str:
    """``hogel_r0002_c0013.png``: zero-padded to the grid's digits (at least 4)."""
    return (f"hogel_r{row:0{view_digits(geometry.rows)}d}"
            f"_c{column:0{view_digits(geometry.columns)}d}{suffix}")


def _every_hogel(frames: FrameStore, views: list[int]) -> HogelGeometry:
    geometry = hogel_geometry(frames)
    if views != list(range(frames.views)):
        missing = sorted(set(range(frames.views)) - set(views))
        raise ParameterError(f"a one-step printer needs every hogel: {len(views)} of "
                             f"{frames.views} are selected (not {view_ranges(missing)}); drop "
                             "--views and --allow-partial")
    return geometry


def write_hogel_images(frames: FrameStore, views: list[int], out: str | Path,
                       post: PostParams, image_format: str = "png",
                       overwrite: bool = False, progress: bool = True) -> Path:
    """Write each hogel's image and ``export.json`` into folder ``out`` (see module)."""
    geometry = _every_hogel(frames, views)
    suffix = image_suffix(image_format, post, colour=True)
    _, h, w = frames.shape
    oh, ow = output_size(post, h, w)
    files = []
    with OutputDir(out, overwrite) as tmp, Progress("hogels", len(views), "hogels",
                                                    enabled=progress) as bar:
        for v in views:
            name = hogel_file(v // geometry.columns, v % geometry.columns, geometry, suffix)
            write_image(tmp / name, render_view(frames, v, post))
            files.append(name)
            bar.update()
        write_manifest(tmp / MANIFEST, manifest(
            "hogels", frames, grid=[geometry.rows, geometry.columns],
            hogels=geometry.to_dict(), order=ORDER, layout=LAYOUT, image_size=[ow, oh],
            post=post.to_dict(), files=files))
    return Path(out)


def write_hogel_mosaic(frames: FrameStore, views: list[int], out: str | Path,
                       post: PostParams, overwrite: bool = False,
                       progress: bool = True) -> Path:
    """Write every hogel image tiled in one image ``out`` (``.png``/``.tif``)."""
    geometry = _every_hogel(frames, views)
    out = check_suffix(out, (".png", ".tif", ".tiff"), "hogel mosaic")
    if out.suffix.lower() == ".png" and post.bits == 16:
        raise ParameterError("a 16-bit hogel mosaic needs a .tif output (or --bits 8)")
    _, h, w = frames.shape
    th, tw = output_size(post, h, w)
    mh, mw = geometry.rows * th, geometry.columns * tw
    if max(mh, mw) > MAX_SIDE:
        raise ParameterError(f"the hogel mosaic would be {mw}x{mh} pixels (over {MAX_SIDE}); "
                             "shrink the hogel images (--resize)")
    check_area(mw, mh, f"the hogel mosaic ({mw}x{mh})")
    target = OutputFile(out, overwrite)
    mosaic = np.empty((mh, mw, 3), post.dtype)
    with Progress("hogel mosaic", len(views), "hogels", enabled=progress) as bar:
        for v in views:
            r, c = divmod(v, geometry.columns)
            mosaic[r * th:(r + 1) * th, c * tw:(c + 1) * tw] = render_view(frames, v, post)
            bar.update()
    with target as tmp:
        write_image(tmp, mosaic)
    write_manifest(out.with_name(out.name + ".json"), manifest(
        "hogel-mosaic", frames, grid=[geometry.rows, geometry.columns],
        hogels=geometry.to_dict(), order=ORDER, layout=LAYOUT, tile=[tw, th], size=[mw, mh],
        post=post.to_dict(), files=[out.name]))
    return out
