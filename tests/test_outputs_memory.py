"""Memory stays bounded by a few views whatever the number of views.

A generated 400-view store (420 MB of float32 colour and coverage when decompressed) is
exported in a child process, which reports its peak resident set size (VmHWM, from the
kernel; see tests/memtools.py for why not ru_maxrss) before and after the export; the
export may add only a few views' worth, far below the store's size. No timing is asserted.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from holostream.store.frames import FrameWriter

V, H, W = 400, 256, 256
VIEW_BYTES = H * W * 16  # colour (3 × float32) + coverage (float32)
STORE_BYTES = V * VIEW_BYTES

CHILD = r"""
import json, sys
from holostream.outputs import export
from holostream.outputs.postprocess import PostParams, render_view
from holostream.store.frames import FrameStore

def peak():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024

store, fmt, out, extra = sys.argv[1], sys.argv[2], sys.argv[3], json.loads(sys.argv[4])
if "post" in extra:
    extra["post"] = PostParams.from_dict(extra["post"])
render_view(FrameStore(store), 0, PostParams())  # warm up: imports, codecs, one view
before = peak()
export(store, fmt, out, progress=False, **extra)
print(json.dumps({"before": before, "after": peak()}))
"""


@pytest.fixture(scope="module")
def big_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("big") / "big.zarr"
    writer = FrameWriter(path, V, H, W, band=H, attrs={"render_key": "big",
                                                       "background": [0.0, 0.0, 0.0]})
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    for v in range(V):  # compressible (steps of 1/16) but different in every view
        cov = np.round(((x + 2 * v) % W) / W * 16) / 16
        rgb = np.stack([np.round(y / H * 16) / 16, cov, np.full_like(cov, (v % 16) / 16)], -1)
        writer.write(slice(v, v + 1), slice(0, H), (rgb * cov[..., None])[None], cov[None])
    writer.publish()
    return path


@pytest.mark.parametrize("fmt, out, extra, written", [
    ("png", "png", {}, "png"),
    ("gif", "a.gif", {"views": "0:400:2"}, "a.gif"),
    ("hogel", "hogels", {"memory": 8 * VIEW_BYTES // 4}, "hogels"),  # 8 views' worth of uint8
    ("separations", "seps", {}, "seps/blue/view_0399.png"),
    # every view a 64 × 64 tile: the canvas (1280 × 1280 × 3 bytes) is the only whole image
    ("quilt", "q.png", {"columns": 20, "rows": 20, "post": {"resize": [64, 64]}},
     "q_qs20x20a1.png"),
])
def test_export_memory_is_a_few_views(big_store: Path, tmp_path: Path, fmt: str, out: str,
                                      extra: dict, written: str) -> None:
    res = subprocess.run([sys.executable, "-c", CHILD, str(big_store), fmt,
                          str(tmp_path / out), json.dumps(extra)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    rss = json.loads(res.stdout.strip().splitlines()[-1])
    grown = rss["after"] - rss["before"]
    print(f"{fmt}: peak RSS {rss['after'] / 2**20:.0f} MiB, export added "
          f"{grown / 2**20:.1f} MiB; store {STORE_BYTES / 2**20:.0f} MiB")
    # measured: ~15 MiB (zarr's decode buffers and thread pools, the encoders), i.e. a
    # constant of about a dozen views however many views the store holds (400 here)
    assert grown < 24 * VIEW_BYTES, f"{fmt}: grew {grown / 2**20:.0f} MiB"
    assert grown < STORE_BYTES / 16
    assert rss["after"] < STORE_BYTES / 4
    assert (tmp_path / written).exists()
