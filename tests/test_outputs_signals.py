"""SIGTERM during an export leaves nothing behind, and stale partials of an output are
cleaned up by the next export to it (while a partial still being written is kept)."""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_outputs_common import make_frames

from holostream import cli

CHILD = r"""
import os, signal, sys
import holostream.outputs.{module} as mod
from holostream import cli

real, calls = mod.render_view, []

def render_view(frames, v, post):
    calls.append(v)
    if len(calls) == 3:  # mid-export: as if `kill` or a scheduler stopped the job
        os.kill(os.getpid(), signal.SIGTERM)
    return real(frames, v, post)

mod.render_view = render_view
sys.exit(cli.main(["-q", "export", sys.argv[1], "--format", "{fmt}", "-o", sys.argv[2]]))
"""


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_frames(tmp_path_factory.mktemp("s") / "f.zarr", views=6, height=6, width=8)


@pytest.mark.parametrize("fmt, module, out", [
    ("png", "sequence", "o1"),
    ("hogel", "hogel", "o2"),
    ("mp4", "animate", "o4.mp4"),
])
def test_sigterm_mid_export_leaves_nothing(store: Path, tmp_path: Path, fmt: str, module: str,
                                           out: str) -> None:
    if fmt == "mp4":
        pytest.importorskip("imageio_ffmpeg")
    res = subprocess.run([sys.executable, "-c", CHILD.format(module=module, fmt=fmt),
                          str(store), str(tmp_path / out)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 130, (res.returncode, res.stderr)
    assert res.stderr.strip().splitlines() == [
        "holostream: interrupted; nothing incomplete was left behind"]
    assert list(tmp_path.iterdir()) == []


def test_stale_partials_are_removed_by_the_next_export(store: Path, tmp_path: Path) -> None:
    for name in (".o.partial-0123abcd", ".o.partial-deadbeef"):  # a killed export's folders
        (tmp_path / name).mkdir()
        (tmp_path / name / ".transpose.scratch").write_bytes(b"x" * 100)
    (tmp_path / ".a.partial-0123abcd.mp4").write_bytes(b"half a video")
    busy = tmp_path / ".o.partial-feedf00d"  # another export still writing: kept
    busy.mkdir()
    others = [tmp_path / ".other.partial-0123abcd", tmp_path / ".o.partial-0123abcd.gif"]
    others[0].mkdir()
    others[1].write_bytes(b"")
    fd = os.open(busy, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert cli.main(["-q", "export", str(store), "--format", "png", "-o",
                         str(tmp_path / "o")]) == 0
        assert cli.main(["-q", "export", str(store), "--format", "gif", "-o",
                         str(tmp_path / "a.mp4")]) == 2  # wrong suffix: nothing touched
        assert (tmp_path / ".a.partial-0123abcd.mp4").exists()
        assert cli.main(["-q", "export", str(store), "--format", "gif", "-o",
                         str(tmp_path / "a.gif")]) == 0
    finally:
        os.close(fd)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [".a.partial-0123abcd.mp4", busy.name, *(p.name for p in others), "a.gif",
         "a.gif.json", "o"])
    pytest.importorskip("imageio_ffmpeg")
    assert cli.main(["-q", "export", str(store), "--format", "mp4", "-o",
                     str(tmp_path / "a.mp4")]) == 0
    assert not (tmp_path / ".a.partial-0123abcd.mp4").exists()
