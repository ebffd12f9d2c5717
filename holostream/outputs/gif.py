"""A streaming animated-GIF writer: frames are encoded and written one at a time.

Pillow's own multi-frame GIF writer keeps every frame until the file is closed; this one
lets Pillow encode each frame as a single-image GIF, then copies that frame's palette (as
a local colour table) and LZW data into the animation, so memory holds one frame.
"""

from __future__ import annotations

import io
import struct
from types import TracebackType
from typing import BinaryIO

import numpy as np
from PIL import Image


def _sub_blocks(data: bytes, pos: int) -> int:
    """Position after a chain of GIF data sub-blocks starting at ``pos``."""
    while True:
        size = data[pos]
        pos += 1
        if size == 0:
            return pos
        pos += size


def _encode_frame(rgb: np.ndarray) -> tuple[bytes, bytes, tuple[int, int, int, int]]:
    """(colour table, LZW image data incl. min code size, (left, top, w, h)) of a frame."""
    image = Image.fromarray(np.ascontiguousarray(rgb, np.uint8), "RGB")
    paletted = image.quantize(colors=256, method=Image.Quantize.MEDIANCUT,
                              dither=Image.Dither.NONE)
    buf = io.BytesIO()
    paletted.save(buf, format="GIF", optimize=False)
    data = buf.getvalue()
    packed = data[10]
    pos = 13
    table = b""
    if packed & 0x80:
        n = 3 << ((packed & 7) + 1)
        table, pos = data[pos:pos + n], pos + n
    while pos < len(data):
        tag = data[pos]
        if tag == 0x21:  # extension: label, then sub-blocks
            pos = _sub_blocks(data, pos + 2)
        elif tag == 0x2C:
            left, top, w, h, flags = struct.unpack("<HHHHB", data[pos + 1:pos + 10])
            pos += 10
            if flags & 0x80:
                n = 3 << ((flags & 7) + 1)
                table, pos = data[pos:pos + n], pos + n
            end = _sub_blocks(data, pos + 1)
            return table, data[pos:end], (left, top, w, h)
        else:
            break
    raise ValueError("Pillow wrote a GIF without an image")


class GifWriter:
    """``with GifWriter(f, width, height, fps) as gif: gif.append(rgb)``; loops forever."""

    def __init__(self, f: BinaryIO, width: int, height: int, fps: float = 25.0,
                 loop: int = 0) -> None:
        self.f, self.size = f, (int(width), int(height))
        self.delay = max(2, int(round(100.0 / fps)))  # centiseconds; browsers floor at 2
        self.frames = 0
        f.write(b"GIF89a" + struct.pack("<HHBBB", width, height, 0x70, 0, 0))
        f.write(b"\x21\xff\x0bNETSCAPE2.0\x03\x01" + struct.pack("<H", loop) + b"\x00")

    def append(self, rgb: np.ndarray) -> None:
        """Add one (H, W, 3) ``uint8`` frame of the writer's size."""
        if rgb.shape[:2] != (self.size[1], self.size[0]):
            raise ValueError(f"frame {rgb.shape[1]}x{rgb.shape[0]} is not "
                             f"{self.size[0]}x{self.size[1]}")
        table, lzw, (left, top, w, h) = _encode_frame(rgb)
        bits = max(1, (len(table) // 3 - 1).bit_length()) - 1
        # graphic control: dispose to background (2) is not needed, frames are opaque
        self.f.write(b"\x21\xf9\x04\x04" + struct.pack("<H", self.delay) + b"\x00\x00")
        self.f.write(b"\x2c" + struct.pack("<HHHHB", left, top, w, h, 0x80 | bits))
        self.f.write(table + lzw)
        self.frames += 1

    def close(self) -> None:
        self.f.write(b"\x3b")

    def __enter__(self) -> GifWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            self.close()
