"""``holostream demo``: the whole pipeline on the built-in head phantom.

analytic CT head in HU (:mod:`holostream.head_phantom`) → gradient + opacity (``ct-skin-bone``:
semi-transparent skin over opaque bone) → 100 sheared views in one streaming sweep → a PNG
of the leftmost, centre and rightmost views.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from holostream.head_phantom import HeadPhantom
from holostream.info import format_info
from holostream.params import classify_params, render_params
from holostream.raycast.derive import classify
from holostream.raycast.render import render
from holostream.store.frames import FrameStore
from holostream.store.ingest import write_volume

log = logging.getLogger("holostream")

#: the demo's mapping and shading (a shipped preset)
DEMO_PRESET = "ct-skin-bone"


def views_png(frames: FrameStore, path: Path, views: list[int] | None = None,
              scale: int = 2) -> Path:
    """Flattened views side by side (default: leftmost, centre, rightmost) as a PNG."""
    from PIL import Image

    n = frames.views
    views = views if views is not None else sorted({0, n // 2, n - 1})
    gap = np.ones((frames.shape[1], 4, 3), np.float32)
    parts = []
    for v in views:
        parts += [frames.flatten(v), gap]
    img = np.concatenate(parts[:-1], axis=1)
    pil = Image.fromarray((np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8))
    if scale != 1:
        pil = pil.resize((pil.width * scale, pil.height * scale), Image.Resampling.NEAREST)
    pil.save(path)
    return path


def run_demo(out: Path, size: int = 128, views: int = 100, progress: bool = True) -> Path:
    """Run the pipeline into ``out``; returns the frame store path."""
    t0 = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    store_path = out / "phantom.zarr"
    store = write_volume(HeadPhantom((size, size, size)), store_path, overwrite=True,
                         progress=progress)
    print(format_info(store))
    result = classify(store_path, classify_params(preset=DEMO_PRESET), progress=progress)
    print(f"classified with {DEMO_PRESET} (skin over bone; g_ref {result.g_ref:.4g} HU per mm)")
    params, _ = render_params(preset=DEMO_PRESET, views=views)
    frames = render(store_path, out / "frames.zarr", params, overwrite=True,
                    progress=progress)
    v, h, w = frames.shape
    png = views_png(frames, out / "views.png")
    print(f"rendered {v} views of {w} x {h} into {frames.path}")
    print(f"left, centre and right views: {png}")
    from holostream.outputs import demo_outputs

    demo_outputs(frames.path, out)
    print(f"hologram viewer: open {out / 'viewer' / 'index.html'} in a browser")
    print(f"colour separations for the printer: {out / 'separations'}")
    print(f"demo finished in {time.monotonic() - t0:.1f} s")
    return frames.path
