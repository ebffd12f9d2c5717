"""The viewer in a real headless browser (Debian's chromium driven by Playwright).

Loads the page from a local file, moves the mouse, a finger and the arrow keys, and checks
that the displayed view changes and matches the exported PNG of that view pixel by pixel.
Needs ``apt-get install chromium`` and ``pip install playwright`` (no browser download:
Playwright drives /usr/bin/chromium). Skips only when chromium is absent.
"""

from __future__ import annotations

import io
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image
from test_outputs_common import make_frames

from holostream.outputs import export, write_viewer
from holostream.outputs.source import open_frame_source

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium"
                                        if Path("/usr/bin/chromium").exists() else None)
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run",
        "--force-color-profile=srgb"]
V, H, W = 7, 12, 16

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed "
                                "(apt-get install chromium): the browser test needs it")


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("viewer")
    store = make_frames(root / "f.zarr", views=V, height=H, width=W)
    frames, views = open_frame_source(store)
    index = write_viewer(frames, views, root / "viewer", progress=False)
    pngs = export(store, "png", root / "png", progress=False)
    return index, pngs


@pytest.fixture(scope="module")
def page(site: tuple[Path, Path]) -> Any:
    from playwright.sync_api import sync_playwright  # a missing package fails, never skips

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        context = browser.new_context(viewport={"width": 1000, "height": 700},
                                      device_scale_factor=1, has_touch=True)
        pg = context.new_page()
        errors: list[str] = []
        pg.on("pageerror", lambda exc: errors.append(str(exc)))
        pg.goto(site[0].as_uri())
        pg.wait_for_selector("body[data-ready=yes]")
        yield pg
        browser.close()
        assert errors == [], f"errors in the page: {errors}"


def shown_view(page: Any) -> int:
    page.wait_for_function("() => { const i = document.getElementById('view');"
                           " return i.complete && i.naturalWidth > 0; }")
    return int(page.get_attribute("#view", "data-view"))


def displayed_pixels(page: Any) -> np.ndarray:
    """The image as shown on screen, sampled at the centre of each (zoomed) source pixel."""
    zoom = float(page.get_attribute("#view", "data-zoom"))
    box = page.locator("#view").bounding_box()
    assert (box["width"], box["height"]) == (W * zoom, H * zoom)
    shot = np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB"))
    ys = (box["y"] + (np.arange(H) + 0.5) * zoom).astype(int)
    xs = (box["x"] + (np.arange(W) + 0.5) * zoom).astype(int)
    return shot[np.ix_(ys, xs)]


def exported(pngs: Path, v: int) -> np.ndarray:
    with Image.open(pngs / f"view_{v:04d}.png") as im:
        return np.asarray(im.convert("RGB"))


def move_to(page: Any, fraction: float) -> None:
    box = page.locator("#stage").bounding_box()
    page.mouse.move(box["x"] + fraction * box["width"], box["y"] + box["height"] / 2)


def test_pointer_chooses_the_view_under_it(page: Any, site: tuple[Path, Path]) -> None:
    _, pngs = site
    assert shown_view(page) == (V - 1) // 2  # opens on the centre view
    seen = {}
    for v in (0, 2, 6, 3):
        move_to(page, (v + 0.5) / V)
        assert shown_view(page) == v
        pixels = displayed_pixels(page)
        assert np.abs(pixels.astype(int) - exported(pngs, v)).max() <= 1
        seen[v] = pixels
    assert not np.array_equal(seen[0], seen[6])  # the displayed view really changed
    assert "view 3 (4 of 7)" in page.inner_text("#view-label")


def test_arrow_keys_step_through_views(page: Any, site: tuple[Path, Path]) -> None:
    _, pngs = site
    move_to(page, 0.5 / V)
    assert shown_view(page) == 0
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    assert shown_view(page) == 2
    assert np.abs(displayed_pixels(page).astype(int) - exported(pngs, 2)).max() <= 1
    page.keyboard.press("ArrowLeft")
    assert shown_view(page) == 1
    page.keyboard.press("End")
    assert shown_view(page) == V - 1
    page.keyboard.press("ArrowRight")  # stays at the last view
    assert shown_view(page) == V - 1
    page.keyboard.press("Home")
    assert shown_view(page) == 0


def test_a_finger_moving_across(page: Any, site: tuple[Path, Path]) -> None:
    _, pngs = site
    box = page.locator("#stage").bounding_box()
    y = box["y"] + box["height"] / 2
    page.touchscreen.tap(box["x"] + box["width"] * (5.5 / V), y)
    assert shown_view(page) == 5
    cdp = page.context.new_cdp_session(page)

    def touch(kind: str, x: float) -> None:
        points = [] if kind == "touchEnd" else [{"x": x, "y": y}]
        cdp.send("Input.dispatchTouchEvent", {"type": kind, "touchPoints": points})

    touch("touchStart", box["x"] + box["width"] * (5.5 / V))
    for f in (4.5, 3.5, 1.5):
        touch("touchMove", box["x"] + box["width"] * (f / V))
    touch("touchEnd", 0)
    assert shown_view(page) == 1
    assert np.abs(displayed_pixels(page).astype(int) - exported(pngs, 1)).max() <= 1


def test_info_panel_shows_camera_and_provenance(page: Any) -> None:
    text = page.inner_text("#info")
    for expected in ("VIEWING", "view zone width", "390 mm", "viewing distance", "500 mm",
                     "PROVENANCE", "render key", "stereogram"):
        assert expected in text
