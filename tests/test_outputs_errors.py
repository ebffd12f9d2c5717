"""Bad input through the CLI: incomplete stores, unknown formats, existing outputs, bad
sizes. Each is one clear line on stderr and a non-zero exit; nothing half-written stays."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_outputs_common import make_frames

from holostream import cli


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_frames(tmp_path_factory.mktemp("e") / "f.zarr", views=6, height=5, width=7)


@pytest.fixture(scope="module")
def partial(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("p") / "part.zarr"
    make_frames(path, views=8, height=5, width=7, band=2, publish=False,
                done_views=[0, 1, 2, 5])
    return path


def run(argv: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str]:
    code = cli.main(["-q", *argv])
    err = capsys.readouterr().err.strip()
    return code, err


def test_incomplete_store_names_missing_views(partial: Path, tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    code, err = run(["export", str(partial), "--format", "png", "-o", str(tmp_path / "o")],
                    capsys)
    assert code == 2 and len(err.splitlines()) == 1
    assert "4 of 8 views are missing (3–4, 6–7)" in err and "--allow-partial" in err
    assert not (tmp_path / "o").exists()
    code, err = run(["export", str(partial), "--format", "png", "-o", str(tmp_path / "o"),
                     "--allow-partial"], capsys)
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "o").glob("*.png")) == [
        "view_0000.png", "view_0001.png", "view_0002.png", "view_0005.png"]
    code, err = run(["view", str(partial), "-o", str(tmp_path / "v"), "--allow-partial",
                     "--views", "3"], capsys)
    assert code == 2 and "view 3 is not rendered yet" in err


def test_unknown_format_and_missing_store(store: Path, tmp_path: Path,
                                          capsys: pytest.CaptureFixture) -> None:
    code, err = run(["export", str(store), "--format", "bmp", "-o", str(tmp_path / "o")],
                    capsys)
    assert code == 2 and "unknown export format 'bmp'" in err and "quilt" in err
    code, err = run(["export", str(tmp_path / "nope.zarr"), "--format", "png", "-o",
                     str(tmp_path / "o")], capsys)
    assert code == 2 and "no such frames store" in err


def test_existing_output(store: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "o"
    assert run(["export", str(store), "--format", "png", "-o", str(out)], capsys)[0] == 0
    code, err = run(["export", str(store), "--format", "png", "-o", str(out)], capsys)
    assert code == 2 and "output exists (use --overwrite" in err
    assert run(["export", str(store), "--format", "png", "-o", str(out), "--overwrite"],
               capsys)[0] == 0
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.txt").write_text("keep me")
    code, err = run(["export", str(store), "--format", "png", "-o", str(foreign),
                     "--overwrite"], capsys)
    assert code == 2 and "not a holostream export" in err
    assert (foreign / "thesis.txt").read_text() == "keep me"
    (tmp_path / "a.gif").write_bytes(b"x")
    code, err = run(["export", str(store), "--format", "gif", "-o", str(tmp_path / "a.gif")],
                    capsys)
    assert code == 2 and "output exists" in err


@pytest.mark.parametrize("flags, message", [
    (["--resize", "0x10"], "outside 1..16384"),
    (["--resize=-4x10"], "outside 1..16384"),
    (["--resize", "100000x10"], "outside 1..16384"),
    (["--pad", "3x3"], "smaller than the frames"),
    (["--pad-aspect", "0:1"], "makes no sense"),
    (["--gamma", "-1"], "gamma"),
    (["--fps", "0"], "fps 0 is outside"),
    (["--views", "0:0"], "select no view"),
    (["--views", "9"], "outside 0..5"),
])
def test_sizes_and_values_that_make_no_sense(store: Path, tmp_path: Path, flags: list[str],
                                             message: str,
                                             capsys: pytest.CaptureFixture) -> None:
    fmt = "gif" if "--fps" in flags else "png"
    out = tmp_path / ("o.gif" if fmt == "gif" else "o")
    code, err = run(["export", str(store), "--format", fmt, "-o", str(out), *flags], capsys)
    assert code == 2 and message in err and len(err.splitlines()) == 1
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if ".partial" in p.name]


def test_quilt_and_hogel_bounds(store: Path, tmp_path: Path,
                                capsys: pytest.CaptureFixture) -> None:
    code, err = run(["export", str(store), "--format", "quilt", "-o", str(tmp_path / "q.png"),
                     "--columns", "0", "--rows", "2"], capsys)
    assert code == 2 and "columns must be a whole number in 1..64" in err
    code, err = run(["export", str(store), "--format", "quilt", "-o", str(tmp_path / "q.png"),
                     "--resize", "9000x10"], capsys)
    assert code == 2 and "over 16384" in err
    code, err = run(["export", str(store), "--format", "hogel", "-o", str(tmp_path / "h"),
                     "--memory", "-1"], capsys)
    assert code == 2 and "hogel memory" in err


def test_failure_midway_leaves_nothing(store: Path, tmp_path: Path,
                                       monkeypatch: pytest.MonkeyPatch) -> None:
    from holostream.outputs import sequence

    calls = []

    def broken(frames: object, v: int, post: object) -> object:
        calls.append(v)
        if len(calls) > 2:
            raise OSError("disk full")
        return real(frames, v, post)

    real = sequence.render_view
    monkeypatch.setattr(sequence, "render_view", broken)
    with pytest.raises(OSError):
        cli.main(["-q", "export", str(store), "--format", "png", "-o", str(tmp_path / "o")])
    assert list(tmp_path.iterdir()) == []


def test_cli_in_a_subprocess(store: Path, tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "holostream.cli", "export", str(store),
                          "--format", "tiff", "--resize", "0x0", "-o", str(tmp_path / "o")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "holostream: error: --resize 0x0 is outside 1..16384 pixels a side"]


def test_composite_cli(store: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    code, err = run(["composite", str(store), "--background", "#ff0000", "-o",
                     str(tmp_path / "c")], capsys)
    assert code == 0, err
    assert (tmp_path / "c" / "view_0005.png").exists()
    code, err = run(["composite", str(store), "--background", "purple-ish", "-o",
                     str(tmp_path / "d")], capsys)
    assert code == 2 and "neither a colour" in err
    code, err = run(["composite", str(store), "--over", str(store), "-o",
                     str(tmp_path / "s.zarr")], capsys)
    assert code == 0, err
    code, err = run(["composite", str(store), "--over", str(store), "-o",
                     str(tmp_path / "t.zarr"), "--resize", "4x4"], capsys)
    assert code == 2 and "--resize does not apply" in err


def test_hooks_into_the_main_cli(store: Path, tmp_path: Path,
                                 capsys: pytest.CaptureFixture) -> None:
    from holostream import cli as main_cli

    assert main_cli.main(["-q", "view", str(store), "-o", str(tmp_path / "v")]) == 0
    assert (tmp_path / "v" / "index.html").exists()
    assert main_cli.main(["export", str(store), "--format", "png", "-o", str(tmp_path / "v")]) \
        == 2
    assert "output exists" in capsys.readouterr().err


@pytest.mark.parametrize("fmt, out, flags, message", [
    ("png", "o", ["--resize", "16384x16384"],
     "--resize 16384x16384 is 268435456 pixels, over the limit of 67108864 (2^26)"),
    ("png", "o", ["--pad", "16384x8192"], "over the limit of 67108864 (2^26)"),
    ("gif", "o.gif", ["--pad", "8192x8192", "--resize", "8192x8191"],
     "needs about 2.4 GiB to process one view, over the limit of 2 GiB"),
    ("quilt", "q.png", ["--resize", "8000x4000", "--columns", "2", "--rows", "2"],
     "the quilt (16000x8000) is 128000000 pixels, over the limit of 67108864 (2^26)"),
    ("sheet", "s.png", ["--tile-width", "5000", "--columns", "3"],
     "the contact sheet (15024x7192) is 108052608 pixels, over the limit of 67108864"),
    ("hogel", "h", ["--resize", "16384x16384"], "over the limit of 67108864 (2^26)"),
])
def test_total_size_is_bounded(store: Path, tmp_path: Path, fmt: str, out: str,
                               flags: list[str], message: str,
                               capsys: pytest.CaptureFixture) -> None:
    start = time.monotonic()
    code, err = run(["export", str(store), "--format", fmt, "-o", str(tmp_path / out), *flags],
                    capsys)
    assert code == 2 and len(err.splitlines()) == 1, err
    assert message in err
    assert time.monotonic() - start < 5  # refused before any work
    assert list(tmp_path.iterdir()) == []


def test_padding_to_an_aspect_is_bounded() -> None:
    from holostream.errors import ParameterError
    from holostream.outputs.postprocess import PostParams, output_size, view_memory

    with pytest.raises(ParameterError, match=r"gives 16384x8192, which is 134217728 pixels, "
                       r"over the limit of 67108864 \(2\^26\)"):
        output_size(PostParams(pad_aspect=2.0), 8192, 8192)
    # the estimate counts what is kept at once: the read frame, padded, resized, output
    post = PostParams(pad_size=(200, 100), resize=(50, 40))
    assert view_memory(post, 80, 100) == 32 * 8000 + 12 * 20000 + 12 * 2000 + 15 * 2000


@pytest.mark.parametrize("flags, message", [
    (["--tile-width", "0"], "tile width must be in 1..16384, not 0"),
    (["--tile-width", "-5"], "tile width must be in 1..16384, not -5"),
    (["--tile-width", "100000"], "tile width must be in 1..16384, not 100000"),
    (["--columns", "0"], "contact sheet columns must be in 1..64, not 0"),
    (["--columns", "-2"], "contact sheet columns must be in 1..64, not -2"),
])
def test_sheet_refuses_zero_and_negative_like_too_large(store: Path, tmp_path: Path,
                                                         flags: list[str], message: str,
                                                         capsys: pytest.CaptureFixture) -> None:
    code, err = run(["export", str(store), "--format", "sheet", "-o", str(tmp_path / "s.png"),
                     *flags], capsys)
    assert code == 2 and err == f"holostream: error: {message}"
    assert list(tmp_path.iterdir()) == []
