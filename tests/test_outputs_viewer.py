"""The viewer folder: its files, the inlined data, the summary and the provenance."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from test_outputs_common import make_frames

from holostream.config import PRESET_NAMES, preset, section
from holostream.outputs import PostParams, demo_outputs, render_view, write_viewer
from holostream.outputs.source import open_frame_source
from holostream.outputs.viewer import BOOKKEEPING, pretty_json
from holostream.params import ClassifyParams, PrinterGeometry, RenderParams, matching_preset
from holostream.phantom import PhantomSource
from holostream.raycast.camera import Camera, camera_attrs
from holostream.raycast.derive import classify
from holostream.raycast.render import render
from holostream.raycast.shading import Shading
from holostream.store.frames import open_frames
from holostream.store.ingest import write_volume

MINUS = "\u2212"
# a printer unlike the default one, so that every number below is read, not assumed
PRINTER = {"views": 9, "slit_width": 10.0, "magnification": 2.0, "viewing_distance": 400.0,
           "h2_width": 120.0}
SHAPE = (32, 40, 48)  # the phantom's default spacing is 200 mm / n: 6.25, 5, 4.17 mm


def page_data(index: Path) -> dict:
    text = index.read_text()
    m = re.search(r'<script id="viewer-data" type="application/json">(.*?)</script>', text,
                  re.S)
    assert m is not None
    return json.loads(m.group(1))


def deg(x: float, signed: bool = False) -> str:
    text = f"{x:.1f}"
    return (("+" if signed and x > 0 else "") + text).replace("-", MINUS) + "°"


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real render of the phantom: the attributes exactly as ``render`` writes them."""
    root = tmp_path_factory.mktemp("render")
    write_volume(PhantomSource(SHAPE), root / "head.zarr", progress=False)
    classify(root / "head.zarr", ClassifyParams(), progress=False)  # the CT bone mapping
    render(root / "head.zarr", root / "frames.zarr",
           RenderParams.from_dict({"printer": PRINTER}), progress=False)
    return root / "frames.zarr"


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
    shown = json.loads(data["provenance"][0]["text"])
    assert shown == {k: v for k, v in frames.attrs.items() if k not in BOOKKEEPING}
    assert shown["params"]["note"] == "</script><script>alert(1)</script>"  # as text
    assert dict(data["summary"])["Views"] == "5 · 8 × 6 px each, shown at 16 × 12 px"
    post = json.loads(data["provenance"][-1]["text"])
    assert post["resize"] == [16, 12] and post["bits"] == 8


def test_summary_of_a_real_render(rendered: Path, tmp_path: Path) -> None:
    frames, views = open_frame_source(rendered)
    data = page_data(write_viewer(frames, views, tmp_path / "v", progress=False))
    summary = dict(data["summary"])
    n, h, w = frames.shape
    assert (n, w) == (9, 24)  # H2 120 mm over 5 mm rows
    d, p = PRINTER["viewing_distance"], PRINTER["slit_width"] * PRINTER["magnification"]
    assert data["title"] == "procedural CT head phantom (32, 40, 48)"
    assert data["subtitle"] == "Holographic stereogram · 9 views"
    assert summary["Scan"] == "procedural CT head phantom (32, 40, 48)"
    assert summary["Volume"] == "48 × 40 × 32 voxels of 4.17 × 5 × 6.25 mm"
    assert summary["Preset"] == "thesis-skull"  # the defaults are the CT bone preset's look
    assert summary["Views"] == f"9 · 24 × {h} px each"
    # the zone N·p wide at D, seen from the plate centre; the eyepoints ±(N−1)/2·p
    zone = math.degrees(2 * math.atan(9 * p / (2 * d)))
    outer = math.degrees(math.atan(4 * p / d))
    assert summary["View zone"] == f"{deg(zone)} · 180 mm wide" == "25.4° · 180 mm wide"
    assert summary["View angles"] == (f"{deg(-outer, True)} … {deg(outer, True)} · "
                                      "eyepoints 20 mm apart")
    assert summary["View angles"].startswith(f"{MINUS}11.3° … +11.3°")
    assert summary["Viewing distance"] == "400 mm"
    plate = math.degrees(2 * math.atan(120 / (2 * d)))
    assert summary["Plate (H2)"] == f"120 × 200 mm · subtends {deg(plate)}"  # 40 rows of 5
    assert summary["Master (H1)"] == "9 slits × 10 mm · magnification 2"
    assert summary["Rendered by"].startswith("holostream ")
    assert "field of view" not in json.dumps(data["summary"])
    assert [e["angle"] for e in data["views"]][::4] == [deg(-outer, True), "0°",
                                                       deg(outer, True)]


def test_provenance_is_complete_and_pretty(rendered: Path, tmp_path: Path) -> None:
    frames, views = open_frame_source(rendered)
    data = page_data(write_viewer(frames, views, tmp_path / "v", progress=False))
    titles = [s["title"] for s in data["provenance"]]
    assert titles[0].startswith("Frame store frames.zarr") and titles[1].startswith("Scan")
    text = data["provenance"][0]["text"]
    # every value in full (nothing cut mid-value), the bookkeeping lists left out
    assert json.loads(text) == {k: v for k, v in frames.attrs.items() if k not in BOOKKEEPING}
    lines = text.splitlines()
    assert sum(len(line) > 54 for line in lines) <= len(lines) // 10  # only long values
    x0 = next(i for i, line in enumerate(lines) if '"x0": [' in line)
    assert all(len(line) <= 54 for line in lines[x0:x0 + 3])  # numbers filled into lines
    assert '    "kind": "stereogram",' in text.splitlines()  # indented by level
    scan = json.loads(data["provenance"][1]["text"])
    assert scan["description"] == "procedural CT head phantom (32, 40, 48)"
    assert "histogram" not in scan and scan["provenance"]["format"] == "phantom"


def test_pretty_json_round_trips_odd_values() -> None:
    value = {"a": [], "b": {}, "c": [[1.5, -2e-300, 3], [4, 5, 6]] * 30, "d": "x" * 200,
             "e": [{"f": None, "g": [True, "t"]}], "h": 0.1 + 0.2, "ü": "日本"}
    assert json.loads(pretty_json(value)) == value


def test_turntable_summary(tmp_path: Path) -> None:
    camera = Camera.turntable([-20.0, -10.0, 0.0, 10.0, 20.0], (8, 6, 10), (1.0, 1.0, 1.0))
    path = make_frames(tmp_path / "t.zarr", views=5, height=6, width=camera.width,
                       extra={"camera": camera_attrs(camera)})
    frames, views = open_frame_source(path)
    data = page_data(write_viewer(frames, views[1:4], tmp_path / "v", progress=False))
    summary = dict(data["summary"])
    assert data["subtitle"] == "Turntable views · 5 views"
    assert [e["angle"] for e in data["views"]] == [f"{MINUS}10°", "0°", "+10°"]
    assert summary["View zone"] == "40° of rotation (turntable)"
    assert summary["View angles"] == f"{MINUS}20° … +20° · 10° apart"
    assert summary["Viewing distance"] == "500 mm"
    assert summary["Views"] == f"5 · {camera.width} × 6 px each · 3 shown"
    assert "Plate (H2)" not in summary and summary["Preset"] == "not recorded"


def test_a_single_view_stereogram(tmp_path: Path) -> None:
    geometry = PrinterGeometry(views=1, slit_width=4.0, magnification=1.5,
                               viewing_distance=300.0, h2_width=10.0)
    camera = Camera.stereogram(geometry, (4, 3, 10), (1.0, 1.0, 1.0))
    path = make_frames(tmp_path / "s.zarr", views=1, height=3, width=camera.width,
                       extra={"camera": camera_attrs(camera), "printer": geometry.to_dict()})
    frames, views = open_frame_source(path)
    summary = dict(page_data(write_viewer(frames, views, tmp_path / "v",
                                          progress=False))["summary"])
    zone = math.degrees(2 * math.atan(6.0 / 600.0))  # one eyepoint, p = 6 mm wide
    assert summary["View zone"] == f"{deg(zone)} · 6 mm wide"
    assert summary["View angles"] == "0° (one view)"


def test_viewer_reads_odd_attributes(tmp_path: Path) -> None:
    path = make_frames(tmp_path / "f.zarr", views=2, height=3, width=4,
                       extra={"camera": "sheared", "printer": {"views": "many"},
                              "volume": {"path": str(tmp_path / "gone.zarr"),
                                         "shape": [3, "y", 4]}})
    frames, views = open_frame_source(path)
    data = page_data(write_viewer(frames, views, tmp_path / "v", progress=False))
    summary = dict(data["summary"])
    assert summary["Scan"] == "gone.zarr" and "Volume" not in summary
    assert "View zone" not in summary and "Plate (H2)" not in summary
    assert summary["Views"] == "2 · 4 × 3 px each"
    shown = json.loads(data["provenance"][0]["text"])
    assert shown["camera"] == "sheared" and shown["printer"] == {"views": "many"}
    assert data["title"] == "f.zarr" and "angle" not in data["views"][0]


def test_matching_preset_names_each_shipped_preset() -> None:
    for name in PRESET_NAMES:
        doc = preset(name)
        opacity = {"params": {"tf": ClassifyParams.from_dict(section(doc, "classify"))
                              .tf.to_attrs()}}
        shading = RenderParams.from_dict(section(doc, "render")).shading
        assert matching_preset(shading, opacity) == name
        assert matching_preset(Shading(), opacity) is None  # another shading
    other = {"params": {"tf": ClassifyParams.from_dict({"tf": "0:0,1:1"}).tf.to_attrs()}}
    assert matching_preset(Shading.preset("thesis-skull"), other) is None  # another mapping
    assert matching_preset(Shading.preset("thesis-skull"), {}) is None  # nothing recorded


def test_a_custom_look_is_not_called_a_preset(rendered: Path, tmp_path: Path) -> None:
    frames = open_frames(rendered)
    assert frames.attrs["preset"] == "thesis-skull"
    path = make_frames(tmp_path / "c.zarr", views=3, height=4, width=5,
                       extra={"preset": None})
    frames, views = open_frame_source(path)
    summary = dict(page_data(write_viewer(frames, views, tmp_path / "v",
                                          progress=False))["summary"])
    assert summary["Preset"] == "none (custom mapping and shading)"


def test_demo_outputs(tmp_path: Path) -> None:
    path = make_frames(tmp_path / "f.zarr", views=3, height=4, width=5)
    written = demo_outputs(path, tmp_path / "demo", progress=False)
    assert (written["viewer"]).name == "index.html" and written["viewer"].exists()
    assert len(list((written["separations"] / "blue").glob("*.png"))) == 3
    demo_outputs(path, tmp_path / "demo", progress=False)  # a rerun replaces them
