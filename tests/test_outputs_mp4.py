"""MP4 frame sizes: H.264 (yuv420p) needs even sides, and the sidecar says what was padded."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
from test_outputs_common import make_frames

from holostream.outputs import PostParams, export
from holostream.outputs.postprocess import background_pixel
from holostream.store.frames import FrameStore

pytestmark = pytest.mark.skipif(importlib.util.find_spec("imageio_ffmpeg") is None,
                                reason="imageio-ffmpeg is not installed (MP4 is optional)")


@pytest.mark.parametrize("height, width, pad", [
    (65, 96, {"right": 0, "bottom": 1}),
    (64, 97, {"right": 1, "bottom": 0}),
    (65, 97, {"right": 1, "bottom": 1}),
    (64, 96, None),
])
def test_mp4_sidecar_records_the_padding(tmp_path: Path, height: int, width: int,
                                         pad: dict | None) -> None:
    import imageio.v3 as iio

    store = make_frames(tmp_path / "f.zarr", views=3, height=height, width=width, band=16)
    out = export(store, "mp4", tmp_path / "a.mp4", progress=False)
    video = iio.imread(out, plugin="FFMPEG")
    record = json.loads(out.with_name(out.name + ".json").read_text())
    assert record["image_size"] == [width, height]
    assert record["frame_size"] == [video.shape[2], video.shape[1]]
    assert record["frame_size"] == [width + width % 2, height + height % 2]
    if pad is None:
        assert record["padding"] is None
    else:
        assert {k: record["padding"][k] for k in pad} == pad
        frames = FrameStore(store)  # the padding is the background as the images show it
        assert record["padding"]["colour"] == background_pixel(frames, PostParams()).tolist()
