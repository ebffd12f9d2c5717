"""Animated previews: the views swinging left to right and back, as a viewer walking past.

The frame order is ``0, 1, …, V−1, V−2, …, 1`` (then the loop restarts at 0), each view
read from the store when its frame is written, so memory holds one view. GIF is written
by :mod:`holostream.outputs.gif`; MP4 (H.264) through imageio's ffmpeg plugin when
``imageio`` and ``imageio-ffmpeg`` are installed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from holostream.errors import ParameterError
from holostream.outputs.gif import GifWriter
from holostream.outputs.images import check_suffix
from holostream.outputs.output import OutputFile, manifest, write_manifest
from holostream.outputs.postprocess import PostParams, background_pixel, output_size, render_view
from holostream.progress import Progress
from holostream.store.frames import FrameStore

MAX_FPS = 120.0


def swing_order(views: list[int], swing: bool = True) -> list[int]:
    """``views`` forward, then back without repeating either end (a seamless loop)."""
    return list(views) + (list(views[-2:0:-1]) if swing else [])


def _check_fps(fps: float) -> float:
    try:
        fps = float(fps)
    except (TypeError, ValueError):
        raise ParameterError(f"fps must be a number, not {fps!r}") from None
    if not 0.1 <= fps <= MAX_FPS:
        raise ParameterError(f"fps {fps:g} is outside 0.1..{MAX_FPS:g}")
    return fps


def _frames_8bit(frames: FrameStore, order: list[int], post: PostParams
                 ) -> Iterator[tuple[int, np.ndarray]]:
    eight = post if post.bits == 8 else dataclasses.replace(post, bits=8)
    for v in order:
        yield v, render_view(frames, v, eight)


def write_gif(frames: FrameStore, views: list[int], out: str | Path, post: PostParams,
              fps: float = 25.0, swing: bool = True, overwrite: bool = False,
              progress: bool = True) -> Path:
    """An animated GIF of the views (8-bit, a palette per frame), looping forever."""
    fps = _check_fps(fps)
    order = swing_order(views, swing)
    out = check_suffix(out, (".gif",), "GIF")
    with OutputFile(out, overwrite) as tmp, open(tmp, "wb") as f, \
            Progress("gif", len(order), "frames", enabled=progress) as bar:
        writer = None
        for _, image in _frames_8bit(frames, order, post):
            if writer is None:
                writer = GifWriter(f, image.shape[1], image.shape[0], fps)
            writer.append(image)
            bar.update()
        writer.close()  # type: ignore[union-attr]
    write_manifest(out.with_name(out.name + ".json"),
                   manifest("gif", frames, views=order, fps=fps, post=post.to_dict(),
                            files=[out.name]))
    return out


def even_padding(width: int, height: int, background: np.ndarray) -> dict[str, object]:
    """What an MP4's sidecar records about its frame size: H.264 in ``yuv420p`` needs even
    sides, so an odd ``width``/``height`` gets one column (right) or row (bottom) of
    ``background``; ``frame_size`` is the video's, ``padding`` what was added (or ``None``)."""
    frame = [width + width % 2, height + height % 2]
    pad = None
    if frame != [width, height]:
        pad = {"right": width % 2, "bottom": height % 2,
               "colour": [int(c) for c in np.asarray(background).reshape(-1)[:3]],
               "reason": "H.264 yuv420p needs even frame sides"}
    return {"frame_size": frame, "padding": pad}


def write_mp4(frames: FrameStore, views: list[int], out: str | Path, post: PostParams,
              fps: float = 25.0, swing: bool = True, overwrite: bool = False,
              progress: bool = True) -> Path:
    """An H.264 MP4 of the views; an odd side is padded by one row or column of background,
    recorded in the sidecar (:func:`even_padding`)."""
    fps = _check_fps(fps)
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise ParameterError("MP4 export needs imageio and imageio-ffmpeg "
                             "(pip install imageio imageio-ffmpeg); GIF needs neither") from None
    order = swing_order(views, swing)
    out = check_suffix(out, (".mp4",), "MP4")
    bg = background_pixel(frames, dataclasses.replace(post, bits=8))
    h, w = output_size(post, *frames.shape[1:])
    padding = even_padding(w, h, bg)
    with OutputFile(out, overwrite) as tmp, \
            Progress("mp4", len(order), "frames", enabled=progress) as bar:
        writer = imageio.get_writer(tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                    quality=8, macro_block_size=1, pixelformat="yuv420p",
                                    output_params=["-movflags", "+faststart"])
        try:
            even = np.empty((h + h % 2, w + w % 2, 3), np.uint8)
            even[...] = bg
            for _, image in _frames_8bit(frames, order, post):
                even[:h, :w] = image
                writer.append_data(even)
                bar.update()
        finally:
            writer.close()
    write_manifest(out.with_name(out.name + ".json"),
                   manifest("mp4", frames, views=order, fps=fps, post=post.to_dict(),
                            files=[out.name], image_size=[w, h], **padding))
    return out
