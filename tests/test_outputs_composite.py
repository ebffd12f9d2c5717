"""Compositing onto a background (C + (1 − A)·bg) and front over back (SPEC §7)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import tifffile
from PIL import Image
from test_outputs_common import make_frames, view_content

from holostream.errors import ParameterError, StoreError
from holostream.outputs import PostParams, composite_background, composite_over, open_frame_source
from holostream.outputs.composite import load_background
from holostream.store.frames import FrameStore, FrameWriter

V, H, W = 4, 6, 9


@pytest.fixture()
def frames(tmp_path: Path) -> FrameStore:
    return FrameStore(make_frames(tmp_path / "f.zarr", views=V, height=H, width=W, band=2))


def test_over_a_colour(frames: FrameStore, tmp_path: Path) -> None:
    out = composite_background(frames, [0, 2], "0.9,0.5,0", tmp_path / "c", PostParams(bits=16),
                               image_format="tiff", progress=False)
    bg = np.array([0.9, 0.5, 0.0], np.float32)
    for v in (0, 2):
        c, a = view_content(v, H, W)
        expect = np.clip(c + (1 - a)[..., None] * bg, 0, 1)
        got = tifffile.imread(out / f"view_{v:04d}.tif") / 65535.0
        assert np.abs(got - expect).max() <= 0.5 / 65535 + 1e-6


def test_over_an_image(frames: FrameStore, tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    bg8 = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    Image.fromarray(bg8).save(tmp_path / "bg.png")
    out = composite_background(frames, [1], str(tmp_path / "bg.png"), tmp_path / "c",
                               PostParams(), progress=False)
    c, a = view_content(1, H, W)
    expect = np.clip(c + (1 - a)[..., None] * (bg8 / 255.0), 0, 1)
    with Image.open(out / "view_0001.png") as im:
        got = np.asarray(im) / 255.0
    assert np.abs(got - expect).max() <= 0.5 / 255 + 1e-6
    # a grey 16-bit image of another size is resampled to the frames
    tifffile.imwrite(tmp_path / "g.tif", np.full((3, 4), 65535, np.uint16))
    assert np.allclose(load_background(tmp_path / "g.tif", H, W), 1.0)
    with pytest.raises(ParameterError, match="neither a colour"):
        load_background(tmp_path / "missing.png", H, W)


def _store(path: Path, color: np.ndarray, cov: np.ndarray, key: str) -> FrameStore:
    v, h, w = cov.shape
    writer = FrameWriter(path, v, h, w, h, attrs={"render_key": key, "background": [0, 0, 0]})
    writer.write(slice(0, v), slice(0, h), color, cov)
    return writer.publish()


def test_front_over_back_is_a_new_frame_store(tmp_path: Path) -> None:
    rng = np.random.default_rng(9)
    af = rng.uniform(0, 1, (3, 5, 7)).astype(np.float32)
    ab = rng.uniform(0, 1, (3, 5, 7)).astype(np.float32)
    cf = (rng.uniform(0, 1, (3, 5, 7, 3)) * af[..., None]).astype(np.float32)
    cb = (rng.uniform(0, 1, (3, 5, 7, 3)) * ab[..., None]).astype(np.float32)
    front = _store(tmp_path / "front.zarr", cf, af, "f")
    back = _store(tmp_path / "back.zarr", cb, ab, "b")
    out = composite_over(front, back, tmp_path / "both.zarr", progress=False)
    assert out.complete and out.shape == (3, 5, 7)
    both, _ = open_frame_source(tmp_path / "both.zarr")
    for v in range(3):
        color, cov = both.read_view(v)
        t = 1 - af[v]
        assert np.array_equal(color, cf[v] + t[..., None] * cb[v])
        assert np.array_equal(cov, af[v] + t * ab[v])
    assert both.attrs["composite"]["front"]["render_key"] == "f"
    with pytest.raises(StoreError, match="exists"):
        composite_over(front, back, tmp_path / "both.zarr", progress=False)
    other = _store(tmp_path / "other.zarr", cf[:2], af[:2], "o")
    with pytest.raises(ParameterError, match="differ"):
        composite_over(front, other, tmp_path / "bad.zarr", progress=False)


def test_over_needs_the_same_camera_and_printer(tmp_path: Path) -> None:
    from test_outputs_common import CAMERA, PRINTER

    front = FrameStore(make_frames(tmp_path / "f.zarr", views=V, height=H, width=W))
    moved = FrameStore(make_frames(tmp_path / "m.zarr", views=V, height=H, width=W, extra={
        "camera": {**CAMERA, "viewing_distance": 600.0}}))
    other = FrameStore(make_frames(tmp_path / "p.zarr", views=V, height=H, width=W, extra={
        "printer": {**PRINTER, "slit_width": 2.0}}))
    with pytest.raises(ParameterError, match=r"front and back renders differ in camera "
                       r"\(viewing_distance: 500.0 vs 600.0\)"):
        composite_over(front, moved, tmp_path / "a.zarr", progress=False)
    with pytest.raises(ParameterError, match=r"differ in printer \(slit_width: 3.0 vs 2.0\)"):
        composite_over(front, other, tmp_path / "b.zarr", progress=False)
    assert not (tmp_path / "a.zarr").exists() and not (tmp_path / "b.zarr").exists()
    assert composite_over(front, front, tmp_path / "c.zarr", progress=False).complete


def test_over_a_partial_render_says_it_needs_complete_ones(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture
                                                           ) -> None:
    from holostream import cli

    front = make_frames(tmp_path / "f.zarr", views=V, height=H, width=W)
    back = make_frames(tmp_path / "b.zarr", views=V, height=H, width=W, band=H,
                       publish=False, done_views=[0, 2])
    for flags in ([], ["--allow-partial"]):
        code = cli.main(["-q", "composite", str(front), "--over", str(back), "-o",
                         str(tmp_path / "o.zarr"), *flags])
        err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1, err
        assert "--allow-partial" not in err.replace("--allow-partial does not apply", "")
        assert "composite --over needs complete renders" in err or \
            "--allow-partial does not apply to --over" in err
        assert not (tmp_path / "o.zarr").exists()
    code = cli.main(["-q", "composite", str(back), "--over", str(front), "-o",
                     str(tmp_path / "o.zarr")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "the front render is incomplete: 2 of 4 views are missing (1, 3)" in err
    assert "composite --over needs complete renders" in err
