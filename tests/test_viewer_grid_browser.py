"""The viewer walks a view grid in two dimensions, in a real headless browser.

A 3 × 4 grid of synthetic views, each identifiable by its picture (a vertical bar placed
by its column, a horizontal bar placed by its row, a tint of its own): the pointer's x
and y, the arrow keys, the sliders and a finger's drag must show the expected view, checked
on the screen's pixels against every view's exported PNG. The summary names the grid and
the (row, column) shown. Same browser set-up as ``test_viewer_browser.py`` (Debian's
chromium driven by Playwright); skips only when chromium is absent.
"""

# ruff: noqa: F811 (the tests take the browser test's `page` fixture, imported below)
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image
from test_viewer_browser import (  # noqa: F401 (fixtures: the same browser and pages)
    CHROMIUM,
    box,
    browser,
    on_screen,
    page,
    shown_view,
)

from holostream.outputs import export, write_viewer
from holostream.outputs.source import open_frame_source
from holostream.store.frames import FrameWriter

M, N = 3, 4
V, H, W = M * N, 150, 240

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed "
                                "(apt-get install chromium): the browser test needs it")


def grid_image(v: int) -> np.ndarray:
    """View ``v`` (row ``v // N``, column ``v % N``): bars where its row and column are."""
    r, c = divmod(v, N)
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    tint = np.array([0.2 + 0.6 * c / (N - 1), 0.2 + 0.6 * r / (M - 1), 0.5], np.float32)
    rgb = np.broadcast_to(tint, (H, W, 3)).copy()
    column_bar = np.abs(x - (c + 0.5) / N * W) < W / (3 * N)
    row_bar = np.abs(y - (r + 0.5) / M * H) < H / (3 * M)
    rgb[column_bar] = (1.0, 1.0, 1.0)
    rgb[row_bar] = (0.0, 0.0, 0.0)
    return rgb


def make_grid_store(path: Path) -> Path:
    tasks = [{"name": f"v{v}", "v0": v, "v1": v + 1, "y0": 0, "y1": H} for v in range(V)]
    attrs = {"render_key": "grid-browser-test", "grid": [M, N], "tasks": tasks,
             "camera": {"kind": "perspective"}, "background": [0.0, 0.0, 0.0],
             "software": "test"}
    writer = FrameWriter(path, V, H, W, H, attrs=attrs)
    for v in range(V):
        writer.write(slice(v, v + 1), slice(0, H), grid_image(v)[None],
                     np.ones((1, H, W), np.float32))
        writer.mark_done([f"v{v}"])
    writer.publish()
    return path


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("grid-viewer")
    store = make_grid_store(root / "g.zarr")
    frames, views = open_frame_source(store)
    index = write_viewer(frames, views, root / "viewer", progress=False)
    return index, export(store, "png", root / "png", progress=False)


def screen_view(page: Any, pngs: Path) -> int:
    """The view whose exported PNG is nearest the screen's pixels (checked to be near)."""
    shown, size = on_screen(page)
    errors = []
    for v in range(V):
        with Image.open(pngs / f"view_{v:04d}.png") as im:
            ref = np.asarray(im.convert("RGB").resize(size, Image.Resampling.BICUBIC),
                             np.float64)[: shown.shape[0], : shown.shape[1]]
        errors.append(float(np.abs(shown - ref).mean()))
    best = int(np.argmin(errors))
    second = sorted(errors)[1]
    assert errors[best] < 5.0 and errors[best] < 0.3 * second, errors
    return best


def assert_at(page: Any, pngs: Path, r: int, c: int) -> None:
    v = r * N + c
    assert shown_view(page) == v
    assert page.get_attribute("#view", "data-row") == str(r)
    assert page.get_attribute("#view", "data-column") == str(c)
    assert screen_view(page, pngs) == v
    assert f"Shown\nrow {r}, column {c}" in page.inner_text("#summary")


def point(page: Any, r: float, c: float) -> tuple[float, float]:
    b = box(page, "#stage")
    return b["x"] + (c + 0.5) / N * b["width"], b["y"] + (r + 0.5) / M * b["height"]


def test_opens_on_the_centre_and_names_the_grid(page: Any, site: tuple[Path, Path]) -> None:
    page.reload()
    page.wait_for_selector("body[data-ready=yes]")
    assert_at(page, site[1], (M - 1) // 2, (N - 1) // 2)
    assert "View grid\n3 rows × 4 columns\nShown\nrow 1, column 1" in page.inner_text("#summary")
    assert "row 1, column 1 of 3 × 4" in page.inner_text("#view-label")
    assert page.is_visible("#row-slider")
    assert page.inner_text("#subtitle") == "Perspective views · 3 × 4 views"


def test_pointer_x_picks_the_column_and_y_the_row(page: Any, site: tuple[Path, Path]) -> None:
    for r, c in ((0, 0), (0, 3), (2, 3), (2, 0), (1, 2), (0, 1)):
        page.mouse.move(*point(page, r, c))
        assert_at(page, site[1], r, c)
    b = box(page, "#stage")  # a move along x alone keeps the row
    page.mouse.move(b["x"] + 0.95 * b["width"], point(page, 0, 0)[1])
    assert_at(page, site[1], 0, 3)


def test_arrow_keys_walk_rows_and_columns(page: Any, site: tuple[Path, Path]) -> None:
    page.mouse.move(*point(page, 0, 0))
    assert shown_view(page) == 0
    page.keyboard.press("ArrowDown")
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    assert_at(page, site[1], 1, 2)
    page.keyboard.press("ArrowDown")
    page.keyboard.press("ArrowDown")  # stays on the last row
    assert_at(page, site[1], 2, 2)
    page.keyboard.press("ArrowUp")
    page.keyboard.press("ArrowLeft")
    assert_at(page, site[1], 1, 1)
    page.keyboard.press("End")  # the end of the row
    assert shown_view(page) == 1 * N + N - 1
    page.keyboard.press("ArrowRight")  # stays on the last column
    assert shown_view(page) == 1 * N + N - 1
    page.keyboard.press("Home")
    assert_at(page, site[1], 1, 0)


def test_sliders_pick_column_and_row(page: Any, site: tuple[Path, Path]) -> None:
    page.mouse.move(*point(page, 0, 0))
    set_value = "(s, v) => { s.value = v; s.dispatchEvent(new Event('input')); }"
    page.eval_on_selector("#view-slider", set_value, 3)
    assert shown_view(page) == 3
    page.eval_on_selector("#row-slider", set_value, 2)
    assert_at(page, site[1], 2, 3)


def test_a_finger_dragging_across_the_grid(page: Any, site: tuple[Path, Path]) -> None:
    page.touchscreen.tap(*point(page, 0, 3))
    assert shown_view(page) == 3
    cdp = page.context.new_cdp_session(page)

    def touch(kind: str, r: float, c: float) -> None:
        x, y = point(page, r, c)
        points = [] if kind == "touchEnd" else [{"x": x, "y": y}]
        cdp.send("Input.dispatchTouchEvent", {"type": kind, "touchPoints": points})

    scroll = page.evaluate("window.scrollY")
    touch("touchStart", 0, 3)
    for r, c in ((0.4, 2.6), (1.0, 2.0), (1.6, 1.4), (2.0, 1.0)):  # down and to the left
        touch("touchMove", r, c)
    touch("touchEnd", 0, 0)
    assert_at(page, site[1], 2, 1)
    assert page.evaluate("window.scrollY") == scroll  # the drag did not scroll the page
