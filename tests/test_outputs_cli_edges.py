"""Command-line edges: each mistake is one line that says what is wrong, exit 2."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_outputs_common import make_frames

from holostream import cli
from holostream.errors import ParameterError
from holostream.outputs.source import parse_views


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_frames(tmp_path_factory.mktemp("c") / "f.zarr", views=12, height=20, width=24,
                       band=5)


def run(argv: list[str], capsys: pytest.CaptureFixture) -> tuple[int, str]:
    code = cli.main(["-q", *argv])
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) <= 1, err
    return code, err


def test_a_value_that_starts_with_a_dash_is_one_line(store: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture) -> None:
    out = str(tmp_path / "o")
    code, err = run(["export", str(store), "--format", "png", "-o", out, "--resize", "-5x10"],
                    capsys)
    assert code == 2 and "usage:" not in err
    assert "argument --resize: expected one argument" in err and "--resize=-5x10" in err
    code, err = run(["export", str(store), "--format", "png", "-o", out, "--resize=-5x10"],
                    capsys)
    assert code == 2 and "-5x10 is outside 1..16384 pixels a side" in err
    code, err = run(["export", str(store), "-o", out], capsys)  # a missing required flag
    assert code == 2 and "--format" in err and "see holostream export --help" in err
    assert not (tmp_path / "o").exists()


def test_view_ranges_beyond_the_store_are_refused_like_single_views(
        store: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = str(tmp_path / "o")
    code, err = run(["export", str(store), "--format", "png", "-o", out, "--views", "150"],
                    capsys)
    assert code == 2 and "view 150 is outside 0..11" in err
    code, err = run(["export", str(store), "--format", "png", "-o", out, "--views", "0:200"],
                    capsys)
    assert code == 2 and "views 0:200: 200 is outside -12..12" in err
    assert not (tmp_path / "o").exists()
    views = list(range(12))
    assert parse_views("0:12", views, 12) == views  # a slice may end at the count
    assert parse_views("-12:-10", views, 12) == [0, 1]
    assert parse_views("::5", views, 12) == [0, 5, 10]
    for text in ("0:13", "-13:", "3:20:2"):
        with pytest.raises(ParameterError, match="is outside -12..12"):
            parse_views(text, views, 12)


def test_memory_is_in_mib(store: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from holostream.outputs.hogel import memory_from_mib

    code, err = run(["export", str(store), "--format", "hogel", "-o", str(tmp_path / "h"),
                     "--memory", "0"], capsys)
    assert code == 2 and "hogel memory (--memory) must be a positive number of MiB, not 0" in err
    assert "bytes" not in err
    assert memory_from_mib(0.5) == 2**19
    with pytest.raises(ParameterError, match="MiB, not nan"):
        memory_from_mib(float("nan"))


def test_a_file_as_the_output_folder(store: Path, tmp_path: Path,
                                     capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "afile").write_text("not a folder")
    for out in ("afile/o", "afile/deeper/o.gif"):
        code, err = run(["export", str(store), "--format", "gif" if out.endswith(".gif")
                         else "png", "-o", str(tmp_path / out)], capsys)
        assert code == 2 and f"{tmp_path / 'afile'}: is a file, not a folder" in err
    code, err = run(["export", str(store), "--format", "png", "-o",
                     str(tmp_path / "nodir" / "o")], capsys)
    assert code == 2 and f"{tmp_path / 'nodir'}: output folder does not exist" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_a_render_with_no_finished_view(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    store = make_frames(tmp_path / "p.zarr", views=8, height=5, width=7, band=2,
                        publish=False, done_views=[])
    for extra in ([], ["--allow-partial"]):
        code, err = run(["export", str(store), "--format", "png", "-o", str(tmp_path / "o"),
                         *extra], capsys)
        assert code == 2 and "none of its 8 views is rendered yet" in err, err
        assert "the 0 that exist" not in err and "--allow-partial" not in err
    assert not (tmp_path / "o").exists()
