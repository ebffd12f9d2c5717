"""Exports of view grids and hogel stores: quilts from a grid's row, hogel images and
their mosaic, the contact sheet of a grid, and the viewer's page data for a grid."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from test_outputs_common import BACKGROUND, make_frames, view_content

from holostream import cli
from holostream.errors import ParameterError, StoreError
from holostream.outputs import PostParams, export, open_frame_source, render_view, write_viewer
from holostream.outputs.grid import contact_positions, row_views, view_grid
from holostream.outputs.sheet import CONTACT_TILE, GAP, LABEL
from holostream.params import HogelGeometry
from holostream.store.frames import FrameStore

H, W = 12, 16
PERSPECTIVE = {"kind": "perspective", "viewing_distance": 500.0}


def png(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im)


def sidecar(path: Path) -> dict:
    return json.loads(path.with_name(path.name + ".json").read_text())


def grid_store(path: Path, rows: int, columns: int, height: int = H, width: int = W,
               camera: dict | None = None, extra: dict | None = None, **kw) -> Path:
    """A frame store of ``rows × columns`` view-unique views (:func:`view_content`)."""
    return make_frames(path, views=rows * columns, height=height, width=width, band=height,
                       extra={"grid": [rows, columns], "camera": camera or PERSPECTIVE,
                              **(extra or {})}, **kw)


GEOMETRY = HogelGeometry(columns=5, rows=3, pitch=0.5, directions=(W, H),
                         field_of_view=(30.0, 20.0))


def hogel_store(path: Path, geometry: HogelGeometry = GEOMETRY, **kw) -> Path:
    n_h, n_v = geometry.directions
    return grid_store(path, geometry.rows, geometry.columns, n_v, n_h,
                      camera={"kind": "hogel"}, extra={"hogels": geometry.to_dict()}, **kw)


def quilt_tile(quilt: np.ndarray, i: int, columns: int, th: int, tw: int) -> np.ndarray:
    y = quilt.shape[0] - (i // columns + 1) * th  # view 0 bottom-left, rows upward
    x = (i % columns) * tw
    return quilt[y:y + th, x:x + tw]


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture(scope="module")
def wide(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 rows × 60 columns: a row has more views than Portrait's 8 × 6 quilt takes."""
    return grid_store(tmp_path_factory.mktemp("wide") / "f.zarr", 3, 60)


# ---------------------------------------------------------------- grids in general

def test_grid_attribute_is_read_and_checked(wide: Path, tmp_path: Path) -> None:
    frames = FrameStore(wide)
    assert view_grid(frames) == (3, 60)
    assert row_views(frames) == (1, list(range(60, 120)))
    assert row_views(frames, 2) == (2, list(range(120, 180)))
    assert view_grid(FrameStore(make_frames(tmp_path / "hpo.zarr", views=6))) is None
    assert row_views(FrameStore(tmp_path / "hpo.zarr")) == (0, list(range(6)))
    bad = make_frames(tmp_path / "bad.zarr", views=6, extra={"grid": [4, 2]})
    with pytest.raises(StoreError, match=r"grid \[4, 2\] is not \[rows, columns\] of its 6 "):
        view_grid(FrameStore(bad))
    assert contact_positions(5, 7) == [(r, c) for r in (0, 2, 4) for c in (0, 3, 6)]
    assert contact_positions(4, 4) == [(r, c) for r in (0, 1, 3) for c in (0, 1, 3)]
    assert contact_positions(2, 3) == [(r, c) for r in (0, 1) for c in (0, 1, 2)]
    assert contact_positions(1, 1) == [(0, 0)]


def test_existing_exports_work_on_a_grid(tmp_path: Path) -> None:
    store = grid_store(tmp_path / "g.zarr", 2, 3)
    out = export(store, "png", tmp_path / "png", progress=False)
    frames = FrameStore(store)
    for v in range(6):
        assert np.array_equal(png(out / f"view_{v:04d}.png"), render_view(frames, v, PostParams()))
    sheet = export(store, "sheet", tmp_path / "s.png", progress=False)
    assert sidecar(sheet)["views"] == list(range(6))


# ---------------------------------------------------------------- quilts

def test_quilt_takes_the_middle_row_and_drops_views_evenly(wide: Path, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture
                                                           ) -> None:
    frames = FrameStore(wide)
    assert cli.main(["export", str(wide), "--format", "quilt", "-o", str(tmp_path / "q.png")]) == 0
    said = capsys.readouterr().out
    assert "quilt 8x6 of row 1 of the 3 x 60 view grid, 48 of the 60 views (left out:" in said
    path = tmp_path / "q_qs8x6a1.3333.png"
    record = sidecar(path)
    chosen = record["views"]
    assert len(chosen) == 48 and chosen[0] == 60 and chosen[-1] == 119
    assert chosen == sorted(chosen) and set(chosen) <= set(range(60, 120))
    assert sorted(chosen + record["views_left_out"]) == list(range(60, 120))
    assert record["grid"] == [3, 60] and record["row"] == 1
    quilt = png(path)
    for i, v in enumerate(chosen):  # left to right along the row, bottom-left first
        assert np.array_equal(quilt_tile(quilt, i, 8, H, W), render_view(frames, v, PostParams()))


@pytest.mark.parametrize("row", [0, 2])
def test_quilt_of_a_chosen_row(wide: Path, tmp_path: Path, row: int) -> None:
    frames = FrameStore(wide)
    path = export(wide, "quilt", tmp_path / "q.png", row=row, views=f"{row * 60}:"
                  f"{row * 60 + 10}", progress=False)
    assert path.name == "q_qs5x2a1.3333.png"
    record = sidecar(path)
    assert record["views"] == list(range(row * 60, row * 60 + 10)) and record["row"] == row
    quilt = png(path)
    for i in range(10):
        assert np.array_equal(quilt_tile(quilt, i, 5, H, W),
                              render_view(frames, row * 60 + i, PostParams()))


def test_a_one_row_grid_quilts_as_a_sequence(tmp_path: Path) -> None:
    """A perspective store of M = 1 row makes the same quilt as the same views without a
    grid (today's HPO path)."""
    one_row = grid_store(tmp_path / "row.zarr", 1, 60)
    hpo = make_frames(tmp_path / "hpo.zarr", views=60, height=H, width=W, band=H)
    a = export(one_row, "quilt", tmp_path / "a.png", progress=False)
    b = export(hpo, "quilt", tmp_path / "b.png", progress=False)
    assert np.array_equal(png(a), png(b))
    assert sidecar(a)["views"] == sidecar(b)["views"] and len(sidecar(a)["views"]) == 48
    assert "grid" not in sidecar(b)
    assert export(hpo, "quilt", tmp_path / "c.png", row=0, progress=False).exists()
    with pytest.raises(ParameterError, match=r"--row 1: the store is one row of 60 views"):
        export(hpo, "quilt", tmp_path / "d.png", row=1, progress=False)
    assert not list(tmp_path.glob("d*"))


def test_quilt_row_out_of_range_is_refused(wide: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    out.mkdir()
    for argv, message in (
            (["--row", "3"], "--row 3: the view grid has rows 0..2 (3 × 60 views)"),
            (["--row", "-1"], "--row -1: the view grid has rows 0..2"),
            (["--row", "0", "--views", "60:70"], "select none of the rendered views of row 0 "
                                                 "(views 0..59)")):
        code = cli.main(["export", str(wide), "--format", "quilt", "-o", str(out / "q.png"),
                         *argv])
        err = capsys.readouterr().err.strip()
        assert code == 2 and message in err and len(err.splitlines()) == 1, err
    code = cli.main(["export", str(wide), "--format", "png", "--row", "1", "-o",
                     str(out / "png")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "--row applies to --format quilt only" in err
    assert leftovers(out) == []


# ---------------------------------------------------------------- hogel images

def test_hogel_images_named_by_row_and_column(tmp_path: Path) -> None:
    store = hogel_store(tmp_path / "h.zarr")
    out = tmp_path / "hogels"
    assert cli.main(["export", str(store), "--format", "hogels", "-o", str(out), "-q"]) == 0
    frames = FrameStore(store)
    record = json.loads((out / "export.json").read_text())
    names = [f"hogel_r{r:04d}_c{c:04d}.png" for r in range(3) for c in range(5)]
    assert record["files"] == names
    assert sorted(p.name for p in out.iterdir()) == sorted([*names, "export.json"])
    assert record["grid"] == [3, 5] and record["hogels"] == GEOMETRY.to_dict()
    assert record["holostream"]["kind"] == "hogels" and "row-major" in record["order"]
    assert record["image_size"] == [W, H]
    bg = np.asarray(BACKGROUND, np.float32)
    for v, name in enumerate(names):
        image = png(out / name)
        assert image.dtype == np.uint8 and image.shape == (H, W, 3)
        color, cov = view_content(v, H, W)  # composited over the store's background
        expected = np.rint(np.clip(color + (1 - cov)[..., None] * bg, 0, 1) * 255)
        assert np.abs(image.astype(int) - expected).max() <= 1
        assert np.array_equal(image, render_view(frames, v, PostParams()))


def test_hogels_refuse_a_store_that_is_not_a_hogel_store(wide: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    out.mkdir()
    hpo = make_frames(tmp_path / "hpo.zarr", views=6)
    for store, what in ((hpo, "its camera is 'stereogram'"),
                        (wide, "its camera is 'perspective'")):
        for fmt in ("hogels", "hogel-mosaic"):
            target = out / ("h.png" if fmt == "hogel-mosaic" else "h")
            code = cli.main(["export", str(store), "--format", fmt, "-o", str(target)])
            err = capsys.readouterr().err.strip()
            assert code == 2 and len(err.splitlines()) == 1, err
            assert f"{store}: not a hogel store ({what}); --format hogels needs" in err
    # frames that disagree with the recorded hogel geometry
    wrong = HogelGeometry(columns=5, rows=3, pitch=0.5, directions=(H, W))
    odd = grid_store(tmp_path / "odd.zarr", 3, 5, camera={"kind": "hogel"},
                     extra={"hogels": wrong.to_dict()})
    code = cli.main(["export", str(odd), "--format", "hogels", "-o", str(out / "h")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "disagree with its hogel geometry" in err
    # a printer needs every hogel
    store = hogel_store(tmp_path / "h.zarr")
    with pytest.raises(ParameterError, match=r"needs every hogel: 2 of 15 are selected"):
        export(store, "hogels", out / "h", views="0,1", progress=False)
    partial = hogel_store(tmp_path / "p.zarr", publish=False, done_views=[0, 1, 2])
    with pytest.raises(ParameterError, match=r"needs every hogel: 3 of 15"):
        export(partial, "hogels", out / "h", allow_partial=True, progress=False)
    assert leftovers(out) == []


def test_a_failed_hogel_export_leaves_nothing(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    """Stopped half-way (at hogel 7, 7 images written): no folder, no partial left."""
    import holostream.outputs.hogel_grid as hogel_grid

    store = hogel_store(tmp_path / "h.zarr")
    real = hogel_grid.render_view
    done = []

    def fail_at_seven(frames: FrameStore, v: int, post: PostParams) -> np.ndarray:
        if v == 7:
            raise StoreError("cannot read hogel 7", frames.path)
        done.append(v)
        return real(frames, v, post)

    monkeypatch.setattr(hogel_grid, "render_view", fail_at_seven)
    out = tmp_path / "out"
    out.mkdir()
    for fmt, target in (("hogels", out / "h"), ("hogel-mosaic", out / "m.png")):
        done.clear()
        with pytest.raises(StoreError, match="cannot read hogel 7"):
            export(store, fmt, target, progress=False)
        assert done == list(range(7)) and leftovers(out) == []


def test_hogel_mosaic_tiles_the_plate(tmp_path: Path) -> None:
    store = hogel_store(tmp_path / "h.zarr")
    frames = FrameStore(store)
    path = export(store, "hogel-mosaic", tmp_path / "m.png", progress=False)
    mosaic = png(path)
    assert mosaic.shape == (3 * H, 5 * W, 3)
    for v in range(15):
        r, c = divmod(v, 5)
        assert np.array_equal(mosaic[r * H:(r + 1) * H, c * W:(c + 1) * W],
                              render_view(frames, v, PostParams()))
    record = sidecar(path)
    assert record["grid"] == [3, 5] and record["size"] == [5 * W, 3 * H]


# ---------------------------------------------------------------- contact sheet

def sheet_tile(sheet: np.ndarray, k: int, columns: int, th: int, tw: int) -> np.ndarray:
    x = GAP + (k % columns) * (tw + GAP)
    y = GAP + (k // columns) * (th + LABEL + GAP)
    return sheet[y:y + th, x:x + tw]


@pytest.mark.parametrize(("rows", "columns", "picked"), [
    (5, 7, [0, 3, 6, 14, 17, 20, 28, 31, 34]),
    (2, 3, [0, 1, 2, 3, 4, 5]),
    (4, 1, [0, 1, 3]),
    (1, 1, [0])])
def test_contact_sheet_of_corners_edges_and_centre(tmp_path: Path, rows: int, columns: int,
                                                   picked: list[int]) -> None:
    store = grid_store(tmp_path / "g.zarr", rows, columns)
    frames = FrameStore(store)
    shown_columns = len({0, (columns - 1) // 2, columns - 1})
    shown_rows = len(picked) // shown_columns
    for extra, tw in (([], CONTACT_TILE), (["--tile-width", str(W)], W)):
        out = tmp_path / f"c{tw}.png"
        assert cli.main(["export", str(store), "--format", "contact-sheet", "-o", str(out),
                         "-q", *extra]) == 0
        sheet = png(out)
        record = sidecar(out)
        assert record["views"] == picked and record["columns"] == shown_columns
        assert record["grid"] == [rows, columns]
        assert [r * columns + c for r, c in record["positions"]] == picked
        th = round(H * tw / W)  # small frames enlarged to a labelled tile by default
        assert record["tile"] == [tw, th]
        assert sheet.shape == (GAP + shown_rows * (th + LABEL + GAP),
                               GAP + shown_columns * (tw + GAP), 3)
        for k, v in enumerate(picked):
            tile = Image.fromarray(render_view(frames, v, PostParams()))
            expected = np.asarray(tile.resize((tw, th), Image.Resampling.LANCZOS))
            assert np.array_equal(sheet_tile(sheet, k, shown_columns, th, tw), expected)


def test_contact_sheet_of_a_sequence_and_bad_input(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture) -> None:
    hpo = make_frames(tmp_path / "hpo.zarr", views=7, height=H, width=W, band=H)
    path = export(hpo, "contact-sheet", tmp_path / "c.png", progress=False)
    assert sidecar(path)["views"] == [0, 3, 6]  # one row: first, middle, last
    out = tmp_path / "out"
    out.mkdir()
    code = cli.main(["export", str(hpo), "--format", "contact-sheet", "--views", "1,2", "-o",
                     str(out / "c.png")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "--views does not apply to --format contact-sheet" in err
    partial = grid_store(tmp_path / "p.zarr", 3, 3, publish=False,
                         done_views=[0, 1, 2, 3, 5, 6, 7, 8])
    code = cli.main(["export", str(partial), "--format", "contact-sheet", "--allow-partial",
                     "-o", str(out / "c.png")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "needs view 4 (row 1, column 1), which is not rendered yet" in err
    assert leftovers(out) == []


# ---------------------------------------------------------------- viewer (page data)

def page_data(index: Path) -> dict:
    text = index.read_text()
    start = text.index('type="application/json">') + len('type="application/json">')
    return json.loads(text[start:text.index("</script>", start)])


def test_viewer_page_of_a_grid(tmp_path: Path) -> None:
    store = grid_store(tmp_path / "g.zarr", 3, 4)
    frames, views = open_frame_source(store)
    data = page_data(write_viewer(frames, views, tmp_path / "v", progress=False))
    assert data["grid"] == [3, 4] and data["noun"] == "view"
    assert [(e["view"], e["row"], e["column"]) for e in data["views"]] == [
        (v, v // 4, v % 4) for v in range(12)]
    assert ["View grid", "3 rows × 4 columns"] in data["summary"]
    assert data["subtitle"] == "Perspective views · 3 × 4 views"
    with pytest.raises(ParameterError, match=r"walks the whole 3 × 4 view grid: 2 of its 12"):
        write_viewer(frames, [0, 1], tmp_path / "w", progress=False)
    assert not (tmp_path / "w").exists()
    hogels = hogel_store(tmp_path / "h.zarr")
    frames, views = open_frame_source(hogels)
    data = page_data(write_viewer(frames, views, tmp_path / "hv", progress=False))
    assert data["noun"] == "hogel" and ["Hogel grid", "3 rows × 5 columns"] in data["summary"]
    assert data["subtitle"] == "Hogels · 3 × 5 hogels"


def test_viewer_page_of_a_sequence_has_no_grid(tmp_path: Path) -> None:
    for store in (make_frames(tmp_path / "hpo.zarr", views=6),
                  grid_store(tmp_path / "row.zarr", 1, 6)):
        frames, views = open_frame_source(store)
        data = page_data(write_viewer(frames, views, tmp_path / store.stem, progress=False))
        assert "grid" not in data and "noun" not in data
        grid_rows = [row for row in data["summary"] if row[0] == "View grid"]
        assert grid_rows == ([] if store.stem == "hpo" else [["View grid", "1 row × 6 columns"]])
