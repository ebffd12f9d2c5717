"""Every finished view is provably present: all its chunks are written (even those equal
to the fill value), publishing checks and records them, and exports, the viewer and the
Python check refuse a store that lost chunks, in one line naming the views."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_outputs_common import make_frames

from holostream import cli
from holostream.errors import StoreError
from holostream.params import ClassifyParams, RenderParams
from holostream.raycast.derive import classify
from holostream.raycast.render import render
from holostream.raycast.transfer import TransferFunction
from holostream.store.frames import FrameStore, FrameWriter
from holostream.store.ingest import write_volume
from holostream.store.source import ArraySource, Geometry

V, H, W, BAND = 12, 48, 64, 16


def chunk_files(store: Path, array: str) -> list[Path]:
    return sorted(p for p in (store / array / "c").rglob("*") if p.is_file())


def test_render_writes_every_chunk_of_an_empty_scene(tmp_path: Path) -> None:
    """A transparent volume renders to views equal to the fill value everywhere: each of
    their chunks must still be stored (zarr skips such chunks unless told not to)."""
    vol = tmp_path / "v.zarr"
    write_volume(ArraySource(np.zeros((14, 12, 16), np.uint16), Geometry(spacing=(1, 1, 1))),
                 vol, progress=False)
    classify(vol, ClassifyParams(tf=TransferFunction.parse("0:0,4095:0")), progress=False)
    params = RenderParams.from_dict({"printer": {"views": 9, "viewing_distance": 60.0},
                                     "width": 18})
    frames = render(vol, tmp_path / "f.zarr", params, band=4, progress=False)
    v, h, _ = frames.shape
    assert not frames.coverage[:].any()  # nothing but fill values
    bands = -(-h // 4)
    for name in ("color", "coverage"):
        assert len(chunk_files(frames.path, name)) == v * bands
        assert frames.attrs["chunks_written"][name] == v * bands
    assert frames.attrs["chunks_written"]["views_missing"] == []
    assert frames.missing_chunks() == {}
    frames.verify_complete()


def test_publish_records_views_whose_chunks_were_never_written(tmp_path: Path) -> None:
    writer = FrameWriter(tmp_path / "f.zarr", 4, H, W, BAND, attrs={"render_key": "k"})
    for v in (0, 1, 3):  # view 2 is written nowhere: its chunks do not exist
        writer.write(slice(v, v + 1), slice(0, H), np.zeros((1, H, W, 3), np.float32),
                     np.zeros((1, H, W), np.float32))
    frames = writer.publish()
    assert frames.attrs["chunks_written"] == {"color": 9, "coverage": 9, "per_array": 12,
                                              "views_missing": [2]}
    with pytest.raises(StoreError, match=r"views 2 \(1 of 4\) have missing chunks"):
        frames.verify_complete()


@pytest.fixture
def damaged(tmp_path: Path) -> Path:
    """A finished store of 12 views with the ``color`` chunks of a third of them deleted."""
    store = make_frames(tmp_path / "f.zarr", views=V, height=H, width=W, band=BAND)
    for v in (1, 4, 5, 9):
        for f in (store / "color" / "c" / str(v)).rglob("*"):
            if f.is_file():
                f.unlink()
    return store


def test_the_check_names_the_damaged_views(damaged: Path) -> None:
    frames = FrameStore(damaged)
    assert frames.missing_chunks() == {1: 3, 4: 3, 5: 3, 9: 3}
    with pytest.raises(StoreError, match=r"views 1, 4–5, 9 \(4 of 12\) have missing chunks"):
        frames.verify_complete()
    frames.verify_complete([0, 2, 3])  # the intact views pass


@pytest.mark.parametrize("argv, out", [
    (["export", "--format", "png"], "o"),
    (["export", "--format", "gif"], "o.gif"),
    (["export", "--format", "quilt", "--columns", "3", "--rows", "2"], "q.png"),
    (["view"], "v"),
    (["export", "--format", "png", "--allow-partial"], "p"),
])
def test_exports_and_viewer_refuse_a_damaged_store(damaged: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture,
                                                   argv: list[str], out: str) -> None:
    code = cli.main(["-q", argv[0], str(damaged), *argv[1:], "-o", str(tmp_path / out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "damaged frame store: views 1, 4–5, 9 (4 of 12) have missing chunks" in err
    assert str(damaged) in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.zarr"]  # nothing written


def test_a_partial_store_with_a_damaged_finished_view_is_refused(tmp_path: Path,
                                                                 capsys) -> None:
    store = make_frames(tmp_path / "p.zarr", views=6, height=H, width=W, band=BAND,
                        publish=False, done_views=[0, 2, 3])
    partial = tmp_path / ".p.zarr.partial"
    (partial / "coverage" / "c" / "2" / "1" / "0").unlink()
    code = cli.main(["-q", "export", str(store), "--format", "png", "--allow-partial",
                     "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "damaged frame store: views 2 (1 of 6)" in err
    assert not (tmp_path / "o").exists()


def test_expose_refuses_a_damaged_store(damaged: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    """A plate is never exposed from holes: expose (even --dry-run) refuses in one line,
    before any journal or device is touched."""
    journal = tmp_path / "j.jsonl"
    code = cli.main(["-q", "expose", str(damaged), "--dry-run", "--journal", str(journal)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and "views 1, 4–5, 9 (4 of 12) have missing chunks" in err[0]
    assert not journal.exists()
