"""A streaming animated-GIF writer over Pillow's GIF encoder: one frame in memory at a time.

Pillow's own multi-frame save (``save_all=True``) keeps every frame until the file is
closed (its ``_write_multiple_frames`` collects them to compute frame deltas), which for a
400-view swing is hundreds of frames. Pillow also publishes the two pieces of that writer
as its documented "legacy GIF utilities": :func:`PIL.GifImagePlugin.getheader` (the
logical screen, global colour table and NETSCAPE loop extension) and
:func:`PIL.GifImagePlugin.getdata` (one frame: graphic control extension, image
descriptor, local colour table and LZW data). This writer calls them frame by frame, so
every byte of the file but the one-byte trailer is Pillow's; each frame gets its own
256-colour median-cut palette (Pillow's :meth:`~PIL.Image.Image.quantize`, no dithering).
"""

from __future__ import annotations

from types import TracebackType
from typing import BinaryIO

import numpy as np
from PIL import GifImagePlugin, Image

TRAILER = b"\x3b"
"""The GIF trailer (GIF89a §27): the one byte Pillow's per-frame functions do not write."""


def quantize(rgb: np.ndarray) -> Image.Image:
    """A (H, W, 3) ``uint8`` frame as a paletted image: 256-colour median cut, no dither
    (exact when the frame has at most 256 colours)."""
    image = Image.fromarray(np.ascontiguousarray(rgb, np.uint8), "RGB")
    return image.quantize(colors=256, method=Image.Quantize.MEDIANCUT,
                          dither=Image.Dither.NONE)


class GifWriter:
    """``with GifWriter(f, width, height, fps) as gif: gif.append(rgb)``; loops forever."""

    def __init__(self, f: BinaryIO, width: int, height: int, fps: float = 25.0,
                 loop: int = 0) -> None:
        self.f, self.size = f, (int(width), int(height))
        self.delay_ms = 10 * max(2, int(round(100.0 / fps)))  # GIF counts centiseconds;
        self.loop = int(loop)                                 # browsers floor below 2
        self.frames = 0

    def append(self, rgb: np.ndarray) -> None:
        """Add one (H, W, 3) ``uint8`` frame of the writer's size."""
        if rgb.shape[:2] != (self.size[1], self.size[0]):
            raise ValueError(f"frame {rgb.shape[1]}x{rgb.shape[0]} is not "
                             f"{self.size[0]}x{self.size[1]}")
        frame = quantize(rgb)
        if self.frames == 0:
            header, _ = GifImagePlugin.getheader(frame, info={"loop": self.loop})
            for block in header:
                self.f.write(block)
        for block in GifImagePlugin.getdata(frame, duration=self.delay_ms,
                                            include_color_table=True):
            self.f.write(block)
        self.frames += 1

    def close(self) -> None:
        if self.frames == 0:
            raise ValueError("an animated GIF needs at least one frame")
        self.f.write(TRAILER)

    def __enter__(self) -> GifWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            self.close()
