"""Regenerate the README's pictures in docs/ from the real CT head and the demo.

    python scripts/make_figures.py [--work DIR]

- docs/ct-head-opacity-mip.png: maximum-intensity projections along z, y and x of the
  opacity volume of the CT head (raw slices, 0.8 mm isotropic, ``--preset ct-bone``);
- docs/ct-head-views.png: leftmost, centre and rightmost of 100 views of the same head
  turned to face the viewer (``--axes y,z,x``), ``ct-bone``, 260 columns;
- docs/demo-views.png: the views ``holostream demo`` writes.
"""

from __future__ import annotations

import argparse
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
    cli("classify", str(head), "--preset", "ct-bone")
    mip_png(head, docs / "ct-head-opacity-mip.png")
    facing = work / "head-facing.zarr"
    cli("ingest", str(HEAD), *INGEST, "--axes", "y,z,x", "-o", str(facing))
    cli("render", str(facing), "-o", str(work / "head-frames.zarr"), "--preset", "ct-bone",
        "--width", "260")
    views_png(open_frames(work / "head-frames.zarr"), docs / "ct-head-views.png", scale=1)
    cli("demo", "--out", str(work / "demo"))
    (docs / "demo-views.png").write_bytes((work / "demo" / "views.png").read_bytes())
    print(f"figures written to {docs} (work files in {work})")


if __name__ == "__main__":
    main()
