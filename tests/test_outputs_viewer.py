"""The viewer folder: its files, the inlined data and the information panel."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
from PIL import Image
from test_outputs_common import make_frames

from holostream.outputs import PostParams, demo_outputs, render_view, write_viewer
from holostream.outputs.source import open_frame_source
from holostream.outputs.viewer import format_value


def page_data(index: Path) -> dict:
    text = index.read_text()
    m = re.search(r'<script id="viewer-data" type="application/json">(.*?)</script>', text,
                  re.S)
    assert m is not None
    return json.loads(m.group(1))


def test_viewer_folder(tmp_path: Path) -> None:
    path = make_frames(tmp_path / "f.zarr", views=5, height=6, width=8,
                       extra={"params": {"note": "</script><script>alert(1)</script>"}})
    frames, views = open_frame_source(path)
    index = write_viewer(frames, views, tmp_path / "viewer", PostParams(resize=(16, 12)),
                         title="Heart <MRI>", progress=False)
    folder = index.parent
    assert {p.name for p in folder.iterdir()} == {"index.html", "viewer.js", "viewer.css",
                                                  "views", "export.json"}
    html = index.read_text()
    assert "<title>Heart &lt;MRI&gt;</title>" in html
    assert "alert(1)</script>" not in html  # store text cannot close the data script
    data = page_data(index)
    assert [e["view"] for e in data["views"]] == list(range(5))
    assert (data["width"], data["height"]) == (16, 12)
    for entry in data["views"]:
        with Image.open(folder / entry["src"]) as im:
            assert np.array_equal(np.asarray(im),
                                  render_view(frames, entry["view"], PostParams(resize=(16, 12))))
    info = {s["title"]: dict(s["rows"]) for s in data["info"]}
    assert info["Viewing"]["view zone width"] == "390 mm"
    assert info["Viewing"]["viewing distance"] == "500 mm"
    assert info["Camera"]["kind"] == "stereogram"
    assert info["Printer"]["slit_width"] == "3 mm"
    assert info["Provenance"]["render key"] == "x"
    assert "alert(1)" in info["Provenance"]["params"]  # shown as text, by textContent


def test_viewer_reads_odd_attributes(tmp_path: Path) -> None:
    path = make_frames(tmp_path / "f.zarr", views=2, height=3, width=4,
                       extra={"camera": "sheared", "printer": {"views": "many"}})
    frames, views = open_frame_source(path)
    data = page_data(write_viewer(frames, views, tmp_path / "v", progress=False))
    info = {s["title"]: dict(s["rows"]) for s in data["info"]}
    assert info["Camera"] == {"value": "sheared"} and info["Printer"] == {"views": "many"}
    assert "Viewing" not in info
    assert format_value("angle", list(range(100))) == "0 … 99 (100 values)°"


def test_demo_outputs(tmp_path: Path) -> None:
    path = make_frames(tmp_path / "f.zarr", views=3, height=4, width=5)
    written = demo_outputs(path, tmp_path / "demo", progress=False)
    assert (written["viewer"]).name == "index.html" and written["viewer"].exists()
    assert len(list((written["separations"] / "blue").glob("*.png"))) == 3
    demo_outputs(path, tmp_path / "demo", progress=False)  # a rerun replaces them
