"""Quilts keep their views (or say which they leave out) and fit Looking Glass presets."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from test_outputs_common import make_frames

from holostream import cli
from holostream.errors import ParameterError
from holostream.outputs import PostParams, export, render_view
from holostream.outputs.quilt import default_layout, parse_quilt_name
from holostream.store.frames import FrameStore

H, W = 30, 40


def png(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im)


def sidecar(path: Path) -> dict:
    return json.loads(path.with_name(path.name + ".json").read_text())


@pytest.fixture(scope="module")
def ten(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_frames(tmp_path_factory.mktemp("q10") / "f.zarr", views=10, height=H, width=W,
                       band=10)


@pytest.fixture(scope="module")
def hundred(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_frames(tmp_path_factory.mktemp("q100") / "f.zarr", views=100, height=H,
                       width=W, band=H)


def tile(quilt: np.ndarray, i: int, columns: int, rows: int, th: int, tw: int) -> np.ndarray:
    y = quilt.shape[0] - (i // columns + 1) * th  # view 0 bottom-left, rows upward
    x = (i % columns) * tw
    return quilt[y:y + th, x:x + tw]


def test_ten_views_make_a_quilt_of_all_ten(ten: Path, tmp_path: Path) -> None:
    frames = FrameStore(ten)
    path = export(ten, "quilt", tmp_path / "q.png", progress=False)
    assert path.name == "q_qs5x2a1.3333.png"
    quilt = png(path)
    assert quilt.shape == (2 * H, 5 * W, 3)
    for v in range(10):  # view 5 (the one a 3 x 3 grid dropped) included
        assert np.array_equal(tile(quilt, v, 5, 2, H, W), render_view(frames, v, PostParams()))
    record = sidecar(path)
    assert record["views"] == list(range(10)) and record["views_left_out"] == []
    assert [default_layout(n) for n in (9, 10, 12, 7, 48, 100)] == [
        (3, 3), (5, 2), (4, 3), (7, 1), (8, 6), (8, 6)]


def test_the_cli_says_which_views_a_quilt_takes(hundred: Path, ten: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture) -> None:
    assert cli.main(["export", str(hundred), "--format", "quilt", "-o",
                     str(tmp_path / "a.png")]) == 0
    out = capsys.readouterr().out.strip()
    assert "quilt 8x6 of 48 of the 100 views (left out: 1, 3, 5," in out
    assert "not a display's preset size (--display portrait|16in|32in makes one)" in out
    record = sidecar(tmp_path / "a_qs8x6a1.3333.png")
    assert len(record["views"]) == 48 and len(record["views_left_out"]) == 52
    assert sorted(record["views"] + record["views_left_out"]) == list(range(100))
    # an explicit subset, every one of it kept
    assert cli.main(["export", str(hundred), "--format", "quilt", "--views", "20:30", "-o",
                     str(tmp_path / "b.png")]) == 0
    assert "quilt 5x2 of all 10 views" in capsys.readouterr().out
    assert sidecar(tmp_path / "b_qs5x2a1.3333.png")["views"] == list(range(20, 30))
    # a grid bigger than the views says which grid holds them
    code = cli.main(["export", str(ten), "--format", "quilt", "--columns", "4", "--rows", "3",
                     "-o", str(tmp_path / "c.png")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "a 4x3 quilt needs 12 views; only 10 are available; " \
        "--columns 5 --rows 2 holds them all" in err


@pytest.mark.parametrize("display", ["portrait", "16in"])
def test_display_presets(hundred: Path, tmp_path: Path, display: str) -> None:
    from holostream.outputs.postprocess import background_pixel
    from holostream.outputs.quilt import DISPLAYS

    preset = DISPLAYS[display]
    frames = FrameStore(hundred)
    path = export(hundred, "quilt", tmp_path / "p.png", display=display, progress=False)
    c, r = preset.columns, preset.rows
    assert parse_quilt_name(path) == (c, r, pytest.approx(preset.aspect, abs=1e-4))
    quilt = png(path)
    assert quilt.shape == (preset.height, preset.width, 3)
    tw, th = preset.tile
    record = sidecar(path)
    assert record["size"] == [preset.width, preset.height] and record["tile"] == [tw, th]
    assert record["display"] == preset.name and len(record["views"]) == c * r
    fitted = dataclasses.replace(PostParams(), pad_aspect=preset.aspect, resize=(tw, th))
    for i in (0, c - 1, c, c * r - 1):
        expect = render_view(frames, record["views"][i], fitted)
        assert np.array_equal(tile(quilt, i, c, r, th, tw), expect)
    # pixels the tiles do not cover (16": 4096 = 5 x 819 + 1 = 9 x 455 + 1) are background
    spare = np.concatenate([quilt[:preset.height - r * th].reshape(-1, 3),
                            quilt[:, c * tw:].reshape(-1, 3)])
    assert len(spare) == (0 if display == "portrait" else 2 * 4096)  # top row + right column
    assert (spare == background_pixel(frames, PostParams())).all()


def test_display_presets_refuse_what_they_cannot_do(ten: Path, hundred: Path,
                                                    tmp_path: Path) -> None:
    with pytest.raises(ParameterError, match="Portrait's 8x6 quilt needs 48 views; only 10"):
        export(ten, "quilt", tmp_path / "a.png", display="portrait", progress=False)
    with pytest.raises(ParameterError, match="sets the tile size"):
        export(hundred, "quilt", tmp_path / "a.png", display="portrait",
               post=PostParams(resize=(100, 100)), progress=False)
    with pytest.raises(ParameterError, match="sets the layout"):
        export(hundred, "quilt", tmp_path / "a.png", display="portrait", columns=4, rows=3,
               progress=False)
    with pytest.raises(ParameterError, match="applies to --format quilt only"):
        export(hundred, "png", tmp_path / "a", display="portrait", progress=False)
    with pytest.raises(ParameterError, match="unknown display"):
        export(hundred, "quilt", tmp_path / "a.png", display="go", progress=False)
    assert not list(tmp_path.iterdir())
