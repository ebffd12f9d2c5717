"""Regenerate the README's pictures in docs/ from the real CT head and the demo.

    python scripts/make_figures.py [--work DIR]

- docs/ct-head-opacity-mip.png: maximum-intensity projections along z, y and x of the
  opacity volume of the CT head (raw slices, 0.8 mm isotropic, ``--preset thesis-skull``);
- docs/ct-head-views.png: leftmost, centre and rightmost of 100 views of the same head
  turned to face the viewer (``--axes y,z,x``), ``thesis-skull``, 260 columns;
- docs/demo-views.png: the views ``holostream demo`` writes;
- docs/viewer-desktop.png, docs/viewer-phone.png: the demo's viewer page in Debian's
  chromium (Playwright) at 1440 x 900 and at 390 x 844 (twice the pixels, as a phone).
"""

from __future__ import annotations

import argparse
import io
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
HEAD = ROOT.parent / "shared" / "data" / "ct-head-quarter"
INGEST = ["--format", "raw-slices", "--shape", "64,64", "--dtype", "uint16",
          "--input-spacing", "1.5,3.2,3.2", "--isotropic", "0.8"]


def cli(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "holostream.cli", "-q", *args], check=True)


def mip_png(store: Path, out: Path) -> None:
    from holostream.store.volume import open_volume

    s = open_volume(store)
    nz, ny, nx = s.shape
    mz = np.zeros((ny, nx), np.float32)
    my = np.zeros((nz, nx), np.float32)
    mx = np.zeros((nz, ny), np.float32)
    for k in range(nz):
        o = s.read_plane(k, "opacity")
        mz = np.maximum(mz, o)
        my[k], mx[k] = o.max(axis=0), o.max(axis=1)
    h = max(ny, nz)

    def pad(a: np.ndarray) -> np.ndarray:
        out = np.zeros((h, a.shape[1]), np.float32)
        out[:a.shape[0]] = a
        return out

    gap = np.ones((h, 6), np.float32)
    img = np.concatenate([pad(mz), gap, pad(my), gap, pad(mx)], axis=1)
    Image.fromarray((np.clip(img, 0, 1) * 255).astype(np.uint8)).save(out)


def viewer_screenshots(index: Path, docs: Path) -> None:
    """The viewer page at a desktop's and a phone's size, on its opening (centre) view."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path="/usr/bin/chromium",
                                     args=["--headless", "--no-sandbox",
                                           "--force-color-profile=srgb"])
        for name, size, scale, phone in (("desktop", (1440, 900), 1, False),
                                         ("phone", (390, 844), 2, True)):
            context = browser.new_context(viewport={"width": size[0], "height": size[1]},
                                          device_scale_factor=scale, is_mobile=phone,
                                          has_touch=phone)
            page = context.new_page()
            page.goto(index.resolve().as_uri())
            page.wait_for_selector("body[data-ready=yes]")
            page.wait_for_function("document.getElementById('view').complete")
            shot = Image.open(io.BytesIO(page.screenshot())).convert("RGB")
            shot.save(docs / f"viewer-{name}.png", optimize=True)
            context.close()
        browser.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--work", type=Path, default=None)
    args = ap.parse_args()
    from holostream.pipeline_demo import views_png
    from holostream.store.frames import open_frames

    work = Path(tempfile.mkdtemp(dir=args.work))
    docs = ROOT / "docs"
    head = work / "head.zarr"
    cli("ingest", str(HEAD), *INGEST, "-o", str(head))
    cli("classify", str(head), "--preset", "thesis-skull")
    mip_png(head, docs / "ct-head-opacity-mip.png")
    facing = work / "head-facing.zarr"
    cli("ingest", str(HEAD), *INGEST, "--axes", "y,z,x", "-o", str(facing))
    cli("render", str(facing), "-o", str(work / "head-frames.zarr"), "--preset", "thesis-skull",
        "--width", "260")
    views_png(open_frames(work / "head-frames.zarr"), docs / "ct-head-views.png", scale=1)
    cli("demo", "--out", str(work / "demo"))
    (docs / "demo-views.png").write_bytes((work / "demo" / "views.png").read_bytes())
    viewer_screenshots(work / "demo" / "viewer" / "index.html", docs)
    print(f"figures written to {docs} (work files in {work})")


if __name__ == "__main__":
    main()
