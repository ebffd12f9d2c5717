"""The viewer in a real headless browser (Debian's chromium driven by Playwright).

Loads the page from a local file at a phone's size (390 × 844, touch) and a desktop's
(1440 × 900), checks that the image fills the space it is given, keeps its aspect and is
scaled smoothly (not pixelated), that the summary shows the geometry with units, that
the layout does not move as the view changes, and that the mouse, a finger and the keys
walk the views, each shown view matching the exported PNG of that view. Needs
``apt-get install chromium`` and ``pip install playwright`` (no browser download:
Playwright drives /usr/bin/chromium). Skips only when chromium is absent.
"""

from __future__ import annotations

import io
import json
import math
import shutil
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlparse

import numpy as np
import pytest
from PIL import Image

from holostream.outputs import export, write_viewer
from holostream.outputs.source import open_frame_source
from holostream.outputs.viewer import BOOKKEEPING
from holostream.params import PrinterGeometry
from holostream.raycast.camera import Camera, camera_attrs
from holostream.store.frames import FrameWriter

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium"
                                        if Path("/usr/bin/chromium").exists() else None)
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run",
        "--force-color-profile=srgb"]
# 12 views (labels of one and two digits) of 480 x 180: shrunk on a phone, enlarged on a
# desktop, so both directions of the smooth scaling are on screen
V, H, W = 12, 180, 480
ROW_MM = 0.5
GEOMETRY = PrinterGeometry(views=V, slit_width=10.0, magnification=2.0,
                           viewing_distance=400.0, h2_width=W * ROW_MM)
SIZES = {"phone": (390, 844), "desktop": (1440, 900)}
MINUS = "\u2212"

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed "
                                "(apt-get install chromium): the browser test needs it")


def view_image(v: int, h: int = H, w: int = W) -> np.ndarray:
    """A smooth picture with a bright bar whose place tells the view (h, w, 3)."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    rgb = np.stack([0.15 + 0.5 * x / w, 0.1 + 0.6 * y / h, 0.45 - 0.3 * x / w], axis=-1)
    centre = (v + 1) / (V + 1) * w
    bar = np.exp(-0.5 * ((x - centre) / (w / 60)) ** 2)
    disc = np.clip(1.5 - np.hypot(x - w / 4, y - h / 2) / (h / 5), 0, 1)  # a round edge
    rgb = rgb + 0.55 * bar[..., None] + 0.35 * disc[..., None] * np.array([1.0, 0.4, 0.2])
    # hard edges, which pixelated scaling would show as steps: 3-pixel checks, 1-pixel stripes
    checks = ((x // 3 + y // 3) % 2).astype(np.float32)
    stripes = (x % 2).astype(np.float32)
    patch = (y > h * 0.2) & (y < h * 0.8)
    for inside, pattern in (((x > w * 0.55) & (x < w * 0.7), checks),
                            ((x > w * 0.75) & (x < w * 0.85), stripes)):
        rgb[patch & inside] = 0.1 + 0.8 * pattern[patch & inside][:, None]
    return np.clip(rgb, 0.0, 1.0).astype(np.float32)


def make_store(path: Path, h: int = H, w: int = W) -> Path:
    """A finished frame store of :func:`view_image` views with a stereogram's attributes."""
    camera = Camera.stereogram(GEOMETRY, (16, h, w), (ROW_MM, ROW_MM, ROW_MM), width=w)
    tasks = [{"name": f"v{v}", "v0": v, "v1": v + 1, "y0": 0, "y1": h} for v in range(V)]
    attrs = {"render_key": "browser-test", "camera": camera_attrs(camera),
             "printer": GEOMETRY.to_dict(), "background": [0.0, 0.0, 0.0], "tasks": tasks,
             "preset": "thesis-skull", "software": "test",
             "volume": {"path": str(path.parent / "absent.zarr"), "shape": [16, h, w],
                        "spacing": [ROW_MM] * 3}}
    writer = FrameWriter(path, V, h, w, h, attrs=attrs)
    for v in range(V):
        writer.write(slice(v, v + 1), slice(0, h), view_image(v, h, w)[None],
                     np.ones((1, h, w), np.float32))
        writer.mark_done([f"v{v}"])
    writer.publish()
    return path


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    root = tmp_path_factory.mktemp("viewer")
    store = make_store(root / "f.zarr")
    frames, views = open_frame_source(store)
    index = write_viewer(frames, views, root / "viewer", progress=False)
    pngs = export(store, "png", root / "png", progress=False)
    return index, pngs, store


@pytest.fixture(scope="module")
def browser() -> Any:
    from playwright.sync_api import sync_playwright  # a missing package fails, never skips

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module", params=sorted(SIZES))
def page(request: pytest.FixtureRequest, browser: Any, site: tuple[Path, Path, Path]) -> Any:
    width, height = SIZES[request.param]
    phone = request.param == "phone"
    context = browser.new_context(viewport={"width": width, "height": height},
                                  device_scale_factor=1, has_touch=True, is_mobile=phone)
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.on("console", lambda msg: errors.append(msg.text) if msg.type in ("error", "warning")
          else None)
    pg.goto(site[0].as_uri())
    pg.wait_for_selector("body[data-ready=yes]")
    pg.size_name = request.param
    yield pg
    context.close()
    assert errors == [], f"errors in the page ({request.param}): {errors}"


def shown_view(page: Any) -> int:
    page.wait_for_function("() => { const i = document.getElementById('view');"
                           " return i.complete && i.naturalWidth > 0; }")
    return int(page.get_attribute("#view", "data-view"))


def box(page: Any, selector: str) -> dict[str, float]:
    return page.locator(selector).bounding_box()


def exported(pngs: Path, v: int) -> Image.Image:
    with Image.open(pngs / f"view_{v:04d}.png") as im:
        return im.convert("RGB")


def on_screen(page: Any) -> tuple[np.ndarray, tuple[int, int]]:
    """The image as shown (whole device pixels inside its box) and that size."""
    b = box(page, "#view")
    shot = Image.open(io.BytesIO(page.screenshot())).convert("RGB")
    x0, y0 = math.ceil(b["x"]), math.ceil(b["y"])
    x1, y1 = math.floor(b["x"] + b["width"]), math.floor(b["y"] + b["height"])
    return np.asarray(shot.crop((x0, y0, x1, y1)), np.float64), (round(b["width"]),
                                                                 round(b["height"]))


def error_against(page: Any, pngs: Path, v: int,
                  method: Image.Resampling = Image.Resampling.BICUBIC) -> float:
    """Mean absolute difference (0–255) between the screen and view ``v`` resized with
    ``method`` to the displayed size."""
    shown, size = on_screen(page)
    ref = np.asarray(exported(pngs, v).resize(size, method), np.float64)
    ref = ref[: shown.shape[0], : shown.shape[1]]
    return float(np.abs(shown - ref[: shown.shape[0], : shown.shape[1]]).mean())


def assert_shows(page: Any, pngs: Path, v: int) -> None:
    """The page says view ``v``, shows a file equal to its exported PNG, and the screen
    shows that image (closer to it than to the neighbouring views)."""
    assert shown_view(page) == v
    src = page.eval_on_selector("#view", "i => i.currentSrc")
    assert src.startswith("file://")
    with Image.open(Path(unquote(urlparse(src).path))) as im:  # the file the page shows
        assert np.array_equal(np.asarray(im.convert("RGB")), np.asarray(exported(pngs, v)))
    mine = error_against(page, pngs, v)
    others = [error_against(page, pngs, u) for u in (v - 1, v + 1) if 0 <= u < V]
    assert mine < 5.0 and all(mine < 0.5 * e for e in others), (mine, others)


def move_to(page: Any, fraction: float) -> None:
    b = box(page, "#stage")
    page.mouse.move(b["x"] + fraction * b["width"], b["y"] + b["height"] / 2)


def test_image_fills_its_space_and_keeps_its_aspect(page: Any) -> None:
    width, height = SIZES[page.size_name]
    img, stage, figure = box(page, "#view"), box(page, "#stage"), box(page, "#stage-wrap")
    assert abs(img["width"] - stage["width"]) <= 1 and abs(img["width"] - figure["width"]) <= 1
    assert abs(img["width"] / img["height"] - W / H) < 0.01
    assert page.eval_on_selector("#view", "i => getComputedStyle(i).imageRendering") \
        in ("auto", "smooth")
    info = box(page, "#info")
    if page.size_name == "phone":  # the whole width but the margins, the panel below
        assert abs(img["width"] - (width - 32)) <= 2
        assert info["y"] >= img["y"] + img["height"]
    else:  # beside the panel, as wide as the window leaves, and wholly in sight
        layout = box(page, "#layout")
        assert img["width"] >= 0.6 * width and img["width"] > W  # enlarged
        assert info["x"] >= img["x"] + img["width"]
        assert abs(info["x"] + info["width"] - (layout["x"] + layout["width"])) <= 2
        assert box(page, ".hint")["y"] + box(page, ".hint")["height"] <= height
    assert page.evaluate("document.documentElement.scrollWidth") <= width  # no sideways


def test_scaled_smoothly_not_pixelated(page: Any, site: tuple[Path, Path, Path]) -> None:
    _, pngs, _ = site
    move_to(page, 5.5 / V)
    assert shown_view(page) == 5
    smooth = error_against(page, pngs, 5, Image.Resampling.BICUBIC)
    blocky = error_against(page, pngs, 5, Image.Resampling.NEAREST)
    assert smooth < 4.0 and smooth < 0.7 * blocky, (smooth, blocky)


def test_summary_shows_the_geometry_with_units(page: Any) -> None:
    text = page.inner_text("#summary")
    p, d = GEOMETRY.eyepoint_spacing, GEOMETRY.viewing_distance
    zone = math.degrees(2 * math.atan(V * p / (2 * d)))
    outer = math.degrees(math.atan((V - 1) / 2 * p / d))
    plate = math.degrees(2 * math.atan(GEOMETRY.h2_width / (2 * d)))
    for label, value in (("Preset", "thesis-skull"), ("Views", f"{V} · {W} × {H} px each"),
                         ("View zone", f"{zone:.1f}° · 240 mm wide"),
                         ("View angles", f"{MINUS}{outer:.1f}° … +{outer:.1f}° · "
                                         "eyepoints 20 mm apart"),
                         ("Viewing distance", "400 mm"),
                         ("Plate (H2)", f"240 × 90 mm · subtends {plate:.1f}°"),
                         ("Scan", "absent.zarr"),
                         ("Volume", f"{W} × {H} × 16 voxels of 0.5 mm")):
        assert f"{label}\n{value}" in text, (label, value, text)
    assert "field of view" not in page.inner_text("body")


def test_provenance_is_folded_away_and_complete(page: Any,
                                                site: tuple[Path, Path, Path]) -> None:
    from holostream.store.frames import open_frames

    pre = page.locator("#provenance pre").first
    assert not pre.is_visible()
    page.click("#provenance summary")
    assert pre.is_visible()
    attrs = open_frames(site[2]).attrs
    assert json.loads(pre.inner_text()) == {k: v for k, v in attrs.items()
                                            if k not in BOOKKEEPING}
    assert box(page, "#info")["x"] + box(page, "#info")["width"] <= SIZES[page.size_name][0]
    page.click("#provenance summary")
    assert not pre.is_visible()


def test_layout_does_not_move_as_the_view_changes(page: Any) -> None:
    places = []
    for v in (0, 11, 5, 9, 1):  # labels from "view 0 (1 of 12) · −12.4°" to two digits
        page.eval_on_selector("#view-slider", "(s, v) => { s.value = v; s.dispatchEvent("
                              "new Event('input')); }", v)
        assert shown_view(page) == v
        places.append([box(page, s) for s in ("#view-slider", "#view-label", "#stage",
                                              "#info")])
    assert all(p == places[0] for p in places), places
    labels = set()
    for v in (0, 11):
        page.eval_on_selector("#view-slider", "(s, v) => { s.value = v; s.dispatchEvent("
                              "new Event('input')); }", v)
        labels.add(page.inner_text("#view-label"))
    assert len({len(t) for t in labels}) == 2  # the texts really differ in length


def test_pointer_chooses_the_view_under_it(page: Any, site: tuple[Path, Path, Path]) -> None:
    _, pngs, _ = site
    page.reload()
    page.wait_for_selector("body[data-ready=yes]")
    assert shown_view(page) == (V - 1) // 2  # opens on the centre view
    for v in (0, 2, 11, 3):
        move_to(page, (v + 0.5) / V)
        assert_shows(page, pngs, v)
    assert "view 3 (4 of 12)" in page.inner_text("#view-label")


def test_arrow_keys_step_through_views(page: Any, site: tuple[Path, Path, Path]) -> None:
    _, pngs, _ = site
    move_to(page, 0.5 / V)
    assert shown_view(page) == 0
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    assert_shows(page, pngs, 2)
    page.keyboard.press("ArrowLeft")
    assert shown_view(page) == 1
    page.keyboard.press("End")
    assert shown_view(page) == V - 1
    page.keyboard.press("ArrowRight")  # stays at the last view
    assert shown_view(page) == V - 1
    page.keyboard.press("Home")
    assert shown_view(page) == 0


def test_a_finger_moving_across(page: Any, site: tuple[Path, Path, Path]) -> None:
    _, pngs, _ = site
    b = box(page, "#stage")
    y = b["y"] + b["height"] / 2
    page.touchscreen.tap(b["x"] + b["width"] * (5.5 / V), y)
    assert shown_view(page) == 5
    cdp = page.context.new_cdp_session(page)

    def touch(kind: str, x: float) -> None:
        points = [] if kind == "touchEnd" else [{"x": x, "y": y}]
        cdp.send("Input.dispatchTouchEvent", {"type": kind, "touchPoints": points})

    touch("touchStart", b["x"] + b["width"] * (5.5 / V))
    for f in (4.5, 3.5, 1.5):
        touch("touchMove", b["x"] + b["width"] * (f / V))
    touch("touchEnd", 0)
    assert_shows(page, pngs, 1)


def test_a_large_render_is_shrunk_with_filtering(browser: Any, tmp_path: Path) -> None:
    """A render three times the phone's width: filtered (as a resampling with
    antialiasing), not point-sampled with aliasing."""
    from scipy import ndimage

    h, w = 3 * H, 3 * W
    store = make_store(tmp_path / "big.zarr", h, w)
    frames, views = open_frame_source(store)
    index = write_viewer(frames, views, tmp_path / "viewer", progress=False)
    context = browser.new_context(viewport={"width": 390, "height": 844},
                                  device_scale_factor=1, is_mobile=True, has_touch=True)
    page = context.new_page()
    page.goto(index.as_uri())
    page.wait_for_selector("body[data-ready=yes]")
    shown, size = on_screen(page)
    v = shown_view(page)
    assert size[0] == 358 and abs(size[1] - 358 * h / w) <= 1
    with Image.open(index.parent / "views" / f"view_{v:04d}.png") as im:
        source = im.convert("RGB")
    filtered = np.asarray(source.resize(size, Image.Resampling.BICUBIC), np.float64)
    yy, xx = np.mgrid[0:size[1], 0:size[0]]
    coords = [(yy + 0.5) * h / size[1] - 0.5, (xx + 0.5) * w / size[0] - 0.5]
    pixels = np.asarray(source, np.float64)
    naive = np.stack([ndimage.map_coordinates(pixels[..., c], coords, order=1)
                      for c in range(3)], axis=-1)  # bilinear at the pixel centres only
    rows, cols = shown.shape[:2]
    good = np.abs(shown - filtered[:rows, :cols]).mean()
    aliased = np.abs(shown - naive[:rows, :cols]).mean()
    context.close()
    print(f"large render on a phone: {good:.2f} from a filtered resize, {aliased:.2f} from "
          "point sampling (mean absolute difference, 0-255)")
    assert good < 0.6 * aliased, (good, aliased)
