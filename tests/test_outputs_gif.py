"""Animated GIFs of real size, decoded by two independent readers (Pillow and ffmpeg).

Frames are 256 × 256: Pillow's encoder interlaces frames of 16 rows or more, so a writer
that gets the image descriptor's interlace flag wrong shows four squashed copies of each
frame here (the old hand-written writer did; 6-row test frames never showed it).

Expected pixels: a view with at most 256 colours has them all in its palette, so the GIF
must decode to it exactly; a view with more colours must decode to exactly the paletted
image Pillow's median cut makes of it (the writer's only loss).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageSequence

from holostream.outputs import PostParams, export, render_view
from holostream.outputs.gif import quantize
from holostream.store.frames import FrameStore, FrameWriter

V, H, W = 5, 256, 256


def few_colours(v: int) -> np.ndarray:
    """View ``v``: 16 × 16 levels of red (rows) and green (columns), blue by view: 256
    colours, every row band different, so a scrambled row order cannot match."""
    y, x = np.mgrid[0:H, 0:W]
    r = (y * 16 // H) / 15.0
    g = ((x + 37 * v) % W * 16 // W) / 15.0
    return np.stack([r, g, np.full_like(r, v / (V - 1))], -1).astype(np.float32)


def many_colours(v: int) -> np.ndarray:
    """View ``v``: smooth gradients, 65536 colours (more than a palette holds)."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    return np.stack([y / (H - 1), ((x + 37 * v) % W) / (W - 1),
                     np.full_like(x, v / (V - 1))], -1)


def store(path: Path, content) -> Path:
    writer = FrameWriter(path, V, H, W, band=64, attrs={"render_key": path.name,
                                                        "background": [0.0, 0.0, 0.0]})
    cov = np.ones((1, H, W), np.float32)
    for v in range(V):
        writer.write(slice(v, v + 1), slice(0, H), content(v)[None], cov)
    writer.publish()
    return path


def pillow_frames(path: Path) -> list[np.ndarray]:
    with Image.open(path) as im:
        assert im.size == (W, H) and im.info.get("loop") == 0
        return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]


def ffmpeg_frames(path: Path) -> list[np.ndarray]:
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path), pix_fmt="rgb24")
    meta = next(reader)
    assert tuple(meta["size"]) == (W, H)
    return [np.frombuffer(b, np.uint8).reshape(H, W, 3) for b in reader]


READERS = [pytest.param(pillow_frames, id="pillow"),
           pytest.param(ffmpeg_frames, id="ffmpeg", marks=pytest.mark.skipif(
               importlib.util.find_spec("imageio_ffmpeg") is None,
               reason="imageio-ffmpeg is not installed (the ffmpeg reader)"))]


@pytest.mark.parametrize("read", READERS)
def test_gif_frames_decode_exactly(tmp_path: Path, read) -> None:
    frames = FrameStore(store(tmp_path / "few.zarr", few_colours))
    out = export(frames.path, "gif", tmp_path / "few.gif", fps=10, progress=False)
    decoded = read(out)
    order = [0, 1, 2, 3, 4, 3, 2, 1]
    assert len(decoded) == len(order)
    for got, v in zip(decoded, order, strict=True):
        expect = render_view(frames, v, PostParams())
        assert len(np.unique(expect.reshape(-1, 3), axis=0)) == 256
        assert np.array_equal(got, expect), f"frame of view {v} differs"


@pytest.mark.parametrize("read", READERS)
def test_gif_frames_are_the_quantised_views(tmp_path: Path, read) -> None:
    frames = FrameStore(store(tmp_path / "many.zarr", many_colours))
    out = export(frames.path, "gif", tmp_path / "many.gif", swing=False, progress=False)
    decoded = read(out)
    assert len(decoded) == V
    for v, got in enumerate(decoded):
        expect = render_view(frames, v, PostParams())
        paletted = np.asarray(quantize(expect).convert("RGB"))
        assert np.array_equal(got, paletted), f"frame of view {v} differs"
        # and the palette is a fair one: every other view is further away
        err = np.abs(got.astype(int) - expect).mean()
        others = [np.abs(got.astype(int) - render_view(frames, o, PostParams())).mean()
                  for o in range(V) if o != v]
        assert err < min(others)
