"""Quilt tiling and naming, the hogel transpose, animated previews and the contact sheet."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image, ImageSequence
from test_outputs_common import make_frames

from holostream.errors import ParameterError
from holostream.outputs import PostParams, export, render_view
from holostream.outputs.animate import swing_order
from holostream.outputs.hogel import views_per_block
from holostream.outputs.quilt import default_layout, format_aspect, parse_quilt_name, quilt_name
from holostream.store.frames import FrameStore

H, W = 6, 8


def png(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im)


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_frames(tmp_path_factory.mktemp("q") / "f.zarr", views=12, height=H, width=W,
                       band=3)


def test_quilt_layout_and_name(store: Path, tmp_path: Path) -> None:
    frames = FrameStore(store)
    path = export(store, "quilt", tmp_path / "heart.png", columns=4, rows=3, progress=False)
    assert path.name == "heart_qs4x3a1.3333.png"  # tile aspect = width / height = 8 / 6
    assert parse_quilt_name(path) == (4, 3, pytest.approx(W / H, abs=1e-4))
    quilt = png(path)
    assert quilt.shape == (3 * H, 4 * W, 3)

    def tile(col: int, row_from_top: int) -> np.ndarray:
        return quilt[row_from_top * H:(row_from_top + 1) * H, col * W:(col + 1) * W]

    # view 0 bottom-left, view 3 bottom-right, view 4 on the next row up, view 11 top-right
    for view, col, row_top in ((0, 0, 2), (3, 3, 2), (4, 0, 1), (6, 2, 1), (11, 3, 0)):
        assert np.array_equal(tile(col, row_top), render_view(frames, view, PostParams()))
    record = json.loads(path.with_name(path.name + ".json").read_text())
    assert record["views"] == list(range(12)) and record["columns"] == 4


def test_quilt_samples_views_evenly_and_refuses_too_few(store: Path, tmp_path: Path) -> None:
    frames = FrameStore(store)
    path = export(store, "quilt", tmp_path / "q.png", columns=2, rows=2, progress=False)
    quilt = png(path)
    # 4 tiles from 12 views: 0, 4, 7, 11 (first and last kept)
    assert np.array_equal(quilt[H:, :W], render_view(frames, 0, PostParams()))
    assert np.array_equal(quilt[:H, W:], render_view(frames, 11, PostParams()))
    assert np.array_equal(quilt[H:, W:], render_view(frames, 4, PostParams()))
    with pytest.raises(ParameterError, match="needs 48 views"):
        export(store, "quilt", tmp_path / "p.png", columns=8, rows=6, progress=False)
    assert quilt_name("a_qs8x6a0.75.png", 4, 3, 0.5).name == "a_qs4x3a0.5.png"
    assert [format_aspect(a) for a in (0.75, 16 / 9, 1.0)] == ["0.75", "1.7778", "1"]
    assert default_layout(100) == (8, 6) and default_layout(12) == (4, 3)


def test_hogels_are_the_exact_transpose(store: Path, tmp_path: Path) -> None:
    frames = FrameStore(store)
    views = [1, 2, 5, 9, 10]
    # a budget of 2 rendered views splits the transpose into 3 blocks of views
    memory = 2 * H * W * 3
    assert views_per_block(H, W, 1, memory) == 2
    out = export(store, "hogel", tmp_path / "hogels", views="1,2,5,9,10", memory=memory,
                 progress=False)
    stack = np.stack([render_view(frames, v, PostParams()) for v in views])  # (n, H, W, 3)
    names = sorted(p.name for p in out.glob("hogel_*.png"))
    assert names == [f"hogel_{u:05d}.png" for u in range(W)]
    for u in range(W):
        hogel = png(out / f"hogel_{u:05d}.png")
        assert hogel.shape == (H, len(views), 3)
        for y in range(H):
            for i in range(len(views)):
                assert np.array_equal(hogel[y, i], stack[i, y, u])
        assert np.array_equal(hogel, stack[:, :, u].transpose(1, 0, 2))
    record = json.loads((out / "export.json").read_text())
    assert record["views"] == views and record["view_blocks"] == 3
    assert not list(out.glob(".*"))  # the scratch file is gone


def test_gif_swings_left_right_and_back(store: Path, tmp_path: Path) -> None:
    frames = FrameStore(store)
    assert swing_order([0, 1, 2, 3]) == [0, 1, 2, 3, 2, 1]
    assert swing_order([5]) == [5] and swing_order([0, 1, 2], swing=False) == [0, 1, 2]
    out = export(store, "gif", tmp_path / "a.gif", views="0:6", fps=10, progress=False)
    with Image.open(out) as im:
        assert im.n_frames == 10 and im.info.get("loop") == 0
        decoded = [np.asarray(f.convert("RGB")).astype(int) for f in ImageSequence.Iterator(im)]
        assert im.info.get("duration") == 100
    for got, v in zip(decoded, [0, 1, 2, 3, 4, 5, 4, 3, 2, 1], strict=True):
        expect = render_view(frames, v, PostParams()).astype(int)
        others = [np.abs(got - render_view(frames, o, PostParams())).mean()
                  for o in range(6) if o != v]
        assert np.abs(got - expect).mean() < min(others)  # palette error, but this view
        assert np.abs(got - expect).max() <= 16  # 48 colours, a 256-entry palette


@pytest.mark.skipif(importlib.util.find_spec("imageio_ffmpeg") is None,
                    reason="imageio-ffmpeg is not installed (MP4 export is optional)")
def test_mp4_has_the_swing_frames(store: Path, tmp_path: Path) -> None:
    import imageio.v3 as iio

    out = export(store, "mp4", tmp_path / "a.mp4", views="0:5", progress=False)
    frames = iio.imread(out, plugin="FFMPEG")
    assert frames.shape == (8, H, W, 3)


def test_mp4_needs_mp4_suffix(store: Path, tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match=r"\.mp4"):
        export(store, "mp4", tmp_path / "a.avi", progress=False)


def test_contact_sheet(store: Path, tmp_path: Path) -> None:
    out = export(store, "sheet", tmp_path / "sheet.png", views="0,5,11", columns=3,
                 progress=False)
    sheet = png(out)
    # 3 tiles of 8 × 6 with 6-pixel gaps and 16-pixel labels
    assert sheet.shape == (6 + 6 + 16 + 6, 6 + 3 * (8 + 6), 3)
    frames = FrameStore(store)
    assert np.array_equal(sheet[6:12, 6 + 14:6 + 14 + 8], render_view(frames, 5, PostParams()))
    default = export(store, "sheet", tmp_path / "all.png", progress=False)
    record = json.loads(default.with_name("all.png.json").read_text())
    assert record["views"] == list(range(12))  # 12 views: all of them
