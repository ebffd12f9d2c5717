"""Post-processing and image sequences: PNG/TIFF decode to the flattened frames,
separations recombine, padding, resizing, tone and gamma, recorded parameters."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import tifffile
from PIL import Image
from test_outputs_common import BACKGROUND, flattened, make_frames, view_content

from holostream.errors import ParameterError
from holostream.outputs import PostParams, export, render_view, separation
from holostream.outputs.postprocess import MAX_SIDE, output_size, pad, parse_image_size, resize
from holostream.store.frames import FrameStore

V, H, W = 5, 10, 14


@pytest.fixture()
def frames_path(tmp_path: Path) -> Path:
    return make_frames(tmp_path / "frames.zarr", views=V, height=H, width=W)


def png(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im)


def test_png_sequence_decodes_to_flattened_frames(frames_path: Path, tmp_path: Path) -> None:
    out = export(frames_path, "png", tmp_path / "png", progress=False)
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == [f"view_{v:04d}.png" for v in range(V)]
    for v in range(V):
        decoded = png(out / f"view_{v:04d}.png")
        assert decoded.dtype == np.uint8 and decoded.shape == (H, W, 3)
        ref = np.clip(flattened(v, H, W), 0, 1)
        assert np.abs(decoded / 255.0 - ref).max() <= 0.5 / 255 + 1e-6


def test_tiff_sequence_is_16_bit(frames_path: Path, tmp_path: Path) -> None:
    out = export(frames_path, "tiff", tmp_path / "tif", views="1,3", progress=False)
    assert sorted(p.name for p in out.glob("*.tif")) == ["view_0001.tif", "view_0003.tif"]
    decoded = tifffile.imread(out / "view_0003.tif")
    assert decoded.dtype == np.uint16 and decoded.shape == (H, W, 3)
    assert np.abs(decoded / 65535.0 - np.clip(flattened(3, H, W), 0, 1)).max() \
        <= 0.5 / 65535 + 1e-6


def test_separations_recombine_to_rgb(frames_path: Path, tmp_path: Path) -> None:
    rgb = export(frames_path, "png", tmp_path / "rgb", progress=False)
    sep = export(frames_path, "separations", tmp_path / "sep", progress=False)
    frames = FrameStore(frames_path)
    for v in range(V):
        name = f"view_{v:04d}.png"
        planes = [png(sep / colour / name) for colour in ("red", "green", "blue")]
        assert all(p.ndim == 2 and p.dtype == np.uint8 for p in planes)
        assert np.array_equal(np.stack(planes, axis=-1), png(rgb / name))
        for c, name_c in enumerate(("red", "g", 2)):
            assert np.array_equal(separation(frames, v, name_c), planes[c])


def test_separation_16_bit_for_the_printer(frames_path: Path, tmp_path: Path) -> None:
    frames = FrameStore(frames_path)
    post = PostParams(bits=16, resize=(28, 20), filter="nearest")
    green = separation(frames, 2, "green", post)
    assert green.dtype == np.uint16 and green.shape == (20, 28)
    assert np.array_equal(green, render_view(frames, 2, post)[..., 1])
    sep = export(frames_path, "separations", tmp_path / "sep16", post, views="2",
                 progress=False)
    assert np.array_equal(png(sep / "green" / "view_0002.png"), green)  # 16-bit grey PNG
    with pytest.raises(ParameterError, match="red, green or blue"):
        separation(frames, 2, "alpha")


def test_pad_to_size_and_aspect_with_background(frames_path: Path) -> None:
    frames = FrameStore(frames_path)
    bg = np.rint(np.asarray(BACKGROUND) * 255)
    image = render_view(frames, 1, PostParams(pad_size=(20, 16)))
    assert image.shape == (16, 20, 3)
    y0, x0 = (16 - H) // 2, (20 - W) // 2
    assert np.array_equal(image[y0:y0 + H, x0:x0 + W], render_view(frames, 1, PostParams()))
    border = np.ones((16, 20), bool)
    border[y0:y0 + H, x0:x0 + W] = False
    assert np.all(image[border] == bg)
    # the thesis's 180 × 113 → 320 × 240, then 640 × 480
    post = PostParams(pad_size=(320, 240), resize=(640, 480))
    assert output_size(post, 113, 180) == (480, 640)
    assert output_size(PostParams(pad_aspect="4:3"), 113, 180) == (135, 180)
    assert output_size(PostParams(pad_aspect=2.0), H, W) == (H, 2 * H)
    assert render_view(frames, 0, PostParams(pad_aspect="4:3")).shape == (H, W, 3)  # 1.4 > 4:3


def test_resize_filters() -> None:
    image = np.random.default_rng(0).uniform(0, 1, (4, 5, 3)).astype(np.float32)
    up = resize(image, (10, 8), "nearest")
    assert np.array_equal(up, np.repeat(np.repeat(image, 2, axis=0), 2, axis=1))
    for name in ("box", "bilinear", "hamming", "bicubic", "lanczos"):
        out = resize(image, (7, 3), name)
        assert out.shape == (3, 7, 3) and out.dtype == np.float32
    flat = np.full((6, 6, 3), 0.25, np.float32)
    assert np.allclose(resize(flat, (13, 11), "lanczos"), 0.25, atol=1e-5)
    assert pad(image, (4, 5), (0, 0, 0)) is image


def test_tone_gamma_exposure(frames_path: Path) -> None:
    frames = FrameStore(frames_path)
    flat = np.clip(flattened(2, H, W), 0, 1)
    got = render_view(frames, 2, PostParams(gamma=2.2, bits=16)) / 65535.0
    assert np.abs(got - flat ** (1 / 2.2)).max() <= 1e-4
    got = render_view(frames, 2, PostParams(tone="reinhard", exposure=2.0, bits=16)) / 65535.0
    x = flattened(2, H, W) * 2.0
    assert np.abs(got - x / (1 + x)).max() <= 1e-4
    got = render_view(frames, 2, PostParams(gamma="srgb", bits=16)) / 65535.0
    srgb = np.where(flat <= 0.0031308, 12.92 * flat, 1.055 * flat ** (1 / 2.4) - 0.055)
    assert np.abs(got - srgb).max() <= 1e-4


def test_background_override(frames_path: Path) -> None:
    frames = FrameStore(frames_path)
    got = render_view(frames, 0, PostParams(background="#ffffff", bits=16)) / 65535.0
    assert np.abs(got - np.clip(flattened(0, H, W, (1, 1, 1)), 0, 1)).max() <= 1e-4
    color, _ = view_content(0, H, W)
    assert got.shape == color.shape


@pytest.mark.parametrize("kw", [
    {"resize": (0, 10)}, {"resize": (-4, 10)}, {"resize": (MAX_SIDE + 1, 10)},
    {"pad_size": (10, 0)}, {"pad_aspect": 0}, {"pad_aspect": "-4:3"}, {"pad_aspect": "4:0"},
    {"pad_size": (20, 20), "pad_aspect": 1.0}, {"bits": 12}, {"gamma": 0},
    {"exposure": -1}, {"filter": "sinc"}, {"tone": "aces"}, {"background": "2,0,0"},
    {"resize": (10.5, 4)},
])
def test_bad_parameters_are_refused(kw: dict) -> None:
    with pytest.raises(ParameterError):
        PostParams(**kw)


def test_bad_sizes(frames_path: Path) -> None:
    for text in ("0x10", "10x-3", "99999x10", "ax4", "10"):
        with pytest.raises(ParameterError):
            parse_image_size(text, "--resize")
    with pytest.raises(ParameterError, match="smaller than the frames"):
        render_view(FrameStore(frames_path), 0, PostParams(pad_size=(W - 1, H)))
    with pytest.raises(ParameterError, match="over"):
        output_size(PostParams(pad_aspect=1000.0), 20, 20)


def test_parameters_are_recorded(frames_path: Path, tmp_path: Path) -> None:
    post = PostParams(pad_aspect="4:3", resize=(32, 24), filter="lanczos", gamma=2.2)
    out = export(frames_path, "png", tmp_path / "png", post, progress=False)
    record = json.loads((out / "export.json").read_text())
    assert record["post"] == post.to_dict()
    assert PostParams.from_dict(record["post"]) == post
    assert record["source"]["render_key"] == "x" and record["views"] == list(range(V))
    assert png(out / "view_0000.png").shape == (24, 32, 3)
    with pytest.raises(ParameterError, match="unknown post-processing"):
        PostParams.from_dict({"sharpen": 1})
