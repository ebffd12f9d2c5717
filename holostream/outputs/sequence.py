"""Image sequences: one file per view, and the three colour separations as sequences.

File names carry zero-padded store view numbers (at least 4 digits):
``OUT/view_0000.png`` …; separations go to ``OUT/red/``, ``OUT/green/``, ``OUT/blue/``
as grey images (``red/view_0000.png`` …). ``OUT/export.json`` records the source, the
post-processing parameters and the files.
"""

from __future__ import annotations

from pathlib import Path

from holostream.errors import ParameterError
from holostream.outputs.images import SUFFIXES, write_image
from holostream.outputs.output import MANIFEST, OutputDir, manifest, write_manifest
from holostream.outputs.postprocess import PostParams, render_view
from holostream.outputs.source import view_digits
from holostream.progress import Progress
from holostream.store.frames import FrameStore

SEPARATIONS = ("red", "green", "blue")


def view_name(view: int, total: int, suffix: str, prefix: str = "view") -> str:
    """``view_0042.png``: the file name of store view ``view`` of ``total``."""
    return f"{prefix}_{view:0{view_digits(total)}d}{suffix}"


def image_suffix(image_format: str, post: PostParams, colour: bool) -> str:
    """The file suffix for ``png``/``tiff`` images, refusing 16-bit colour PNG."""
    if image_format not in SUFFIXES:
        raise ParameterError(f"unknown image format {image_format!r}; choose png or tiff")
    if image_format == "png" and post.bits == 16 and colour:
        raise ParameterError("16-bit colour images need TIFF (use --format tiff or --bits 8)")
    return SUFFIXES[image_format]


def write_sequence(frames: FrameStore, views: list[int], out: str | Path, post: PostParams,
                   image_format: str = "png", overwrite: bool = False,
                   progress: bool = True) -> Path:
    """One RGB image per view (``image_format`` ``png`` or ``tiff``) in folder ``out``."""
    suffix = image_suffix(image_format, post, colour=True)
    files = []
    with OutputDir(out, overwrite) as tmp, Progress("export", len(views), "views",
                                                    enabled=progress) as bar:
        for v in views:
            name = view_name(v, frames.views, suffix)
            write_image(tmp / name, render_view(frames, v, post))
            files.append(name)
            bar.update()
        write_manifest(tmp / MANIFEST, manifest(image_format, frames, views=views,
                                                post=post.to_dict(), files=files))
    return Path(out)


def write_separations(frames: FrameStore, views: list[int], out: str | Path,
                      post: PostParams, image_format: str = "png", overwrite: bool = False,
                      progress: bool = True) -> Path:
    """The red, green and blue separations of each view, as grey sequences in ``out/<colour>/``.

    Each is the channel of the post-processed image (:func:`~.postprocess.separation`).
    """
    suffix = image_suffix(image_format, post, colour=False)
    files: dict[str, list[str]] = {c: [] for c in SEPARATIONS}
    with OutputDir(out, overwrite) as tmp, Progress("separations", len(views), "views",
                                                    enabled=progress) as bar:
        for colour in SEPARATIONS:
            (tmp / colour).mkdir()
        for v in views:
            image = render_view(frames, v, post)
            name = view_name(v, frames.views, suffix)
            for c, colour in enumerate(SEPARATIONS):
                write_image(tmp / colour / name, image[..., c].copy())
                files[colour].append(f"{colour}/{name}")
            bar.update()
        write_manifest(tmp / MANIFEST, manifest("separations", frames, views=views,
                                                post=post.to_dict(), files=files))
    return Path(out)
