"""Small frame stores for the outputs tests (helpers, plus a check of the helpers)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from holostream.store.frames import FrameStore, FrameWriter

BACKGROUND = (0.1, 0.2, 0.3)
CAMERA = {"kind": "stereogram", "viewing_distance": 500.0, "angle": [-10.0, 0.0, 10.0],
          "width": 8, "height": 6}
PRINTER = {"views": 100, "slit_width": 3.0, "magnification": 1.3, "viewing_distance": 500.0,
           "h2_width": 254.0}


def view_content(v: int, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Deterministic, view-unique premultiplied colour (H, W, 3) and coverage (H, W)."""
    rng = np.random.default_rng(1000 + v)
    cov = rng.uniform(0.0, 1.0, (h, w)).astype(np.float32)
    cov[0, 0] = 1.0
    rgb = rng.uniform(0.0, 1.0, (h, w, 3)).astype(np.float32)
    rgb[0, 0] = (v % 7) / 6.0, (v // 7 % 7) / 6.0, (v // 49 % 7) / 6.0  # a view's tag
    return rgb * cov[..., None], cov


def make_frames(path: Path, views: int = 6, height: int = 10, width: int = 14,
                band: int = 4, publish: bool = True, done_views: list[int] | None = None,
                extra: dict | None = None) -> Path:
    """A frame store of :func:`view_content` views, written band by band like a render.

    With ``publish=False`` the render is left interrupted: only the tasks of
    ``done_views`` (whole views) are written and recorded as done.
    """
    tasks = [{"name": f"v{v}-y{y0}", "v0": v, "v1": v + 1, "y0": y0,
              "y1": min(height, y0 + band)} for v in range(views)
             for y0 in range(0, height, band)]
    attrs = {"render_key": "x", "background": list(BACKGROUND), "camera": CAMERA,
             "printer": PRINTER, "tasks": tasks, **(extra or {})}
    writer = FrameWriter(path, views, height, width, band, attrs=attrs)
    todo = range(views) if publish else (done_views or [])
    for v in todo:
        color, cov = view_content(v, height, width)
        for y0 in range(0, height, band):
            rows = slice(y0, min(height, y0 + band))
            writer.write(slice(v, v + 1), rows, color[None, rows], cov[None, rows])
        writer.mark_done([t["name"] for t in tasks if t["v0"] == v])
    if publish:
        writer.publish()
    return path


def flattened(v: int, h: int, w: int, bg=BACKGROUND) -> np.ndarray:
    color, cov = view_content(v, h, w)
    return color + (1.0 - cov)[..., None] * np.asarray(bg, np.float32)


def test_helper_store_reads_back(tmp_path: Path) -> None:
    store = FrameStore(make_frames(tmp_path / "f.zarr"))
    color, cov = store.read_view(3)
    ref_c, ref_a = view_content(3, 10, 14)
    assert np.array_equal(color, ref_c) and np.array_equal(cov, ref_a)
    assert np.allclose(store.flatten(3), flattened(3, 10, 14))
