"""Volume stores are OME-Zarr images (OME-NGFF 0.5), validated by an independent NGFF
implementation (ome-zarr-models); OME-Zarr images written by it ingest at any level."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest
import zarr
from ome_zarr_models.v04.axes import Axis as AxisV04
from ome_zarr_models.v04.image import Image as ImageV04
from ome_zarr_models.v05.axes import Axis
from ome_zarr_models.v05.image import Image
from pydantic_zarr.v2 import ArraySpec as ArraySpecV2
from pydantic_zarr.v3 import ArraySpec
from scipy import ndimage
from zarr.storage import LocalStore

from holostream.params import ClassifyParams
from holostream.raycast.derive import classify
from holostream.raycast.transfer import TransferFunction
from holostream.store import ingest_tasks, ngff
from holostream.store.ingest import ingest, write_volume
from holostream.store.location import locate, open_group
from holostream.store.readers import ReaderOptions
from holostream.store.source import ArraySource, Geometry
from holostream.store.volume import VolumeWriter, open_volume

#: odd sizes at every level; the smallest side (137) gives levels 1 (69) and 2 (35)
SHAPE = (137, 150, 142)


def volume(shape: tuple[int, ...] = SHAPE, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = ndimage.gaussian_filter(rng.normal(size=shape), 2.0)
    return np.clip(1000 + 8000 * v, -1024, 3071).astype(np.int16)


def reference_level(a: np.ndarray) -> np.ndarray:
    """Numpy's 2x2x2 block mean with the last plane/row/column repeated at odd sizes,
    rounded half to even (what the NGFF levels must hold), from the whole 3-D array."""
    p = np.pad(a.astype(np.float64), [(0, n % 2) for n in a.shape], mode="edge")
    nz, ny, nx = (n // 2 for n in p.shape)
    return np.rint(p.reshape(nz, 2, ny, 2, nx, 2).mean(axis=(1, 3, 5))).astype(a.dtype)


def cli(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "holostream.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def levels_of(path: Path) -> list[np.ndarray]:
    g = zarr.open_group(path, mode="r")
    return [np.asarray(g[p][:]) for p in ngff.level_paths(g["data"].shape)]


def rotated_nifti(path: Path, data_zyx: np.ndarray) -> Path:
    """A NIfTI file of ``data_zyx`` with an in-plane rotated affine and a translation."""
    c, s = np.cos(0.3), np.sin(0.3)
    affine = np.eye(4)
    affine[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.diag([0.8, 0.9, 2.5])
    affine[:3, 3] = [-40.0, 12.0, 7.5]
    img = nib.Nifti1Image(data_zyx.transpose(2, 1, 0), affine)
    img.set_sform(affine, code=1)
    nib.save(img, path)
    return path


def test_an_ingested_store_is_a_valid_ngff_image(tmp_path: Path) -> None:
    """``holostream ingest`` of a NIfTI file: ome-zarr-models validates the store as an
    NGFF 0.5 image; axes z, y, x in mm; level scales are the spacing times 2**L, the
    translations put each level's voxel centres where holostream's geometry puts them;
    level shapes are halved rounding up; levels equal numpy's block means."""
    src = rotated_nifti(tmp_path / "scan.nii", volume())
    out = tmp_path / "scan.zarr"
    run = cli("-q", "ingest", src, "-o", out)
    assert run.returncode == 0, run.stderr
    group = zarr.open_group(out, mode="r")
    image = Image.from_zarr(group)  # raises on any NGFF 0.5 violation
    (ms,) = image.ome_attributes.multiscales
    assert group.attrs["ome"]["version"] == "0.5"
    assert [(a.name, a.type, a.unit) for a in ms.axes] == [
        (n, "space", "millimeter") for n in "zyx"]
    assert [d.path for d in ms.datasets] == ["data", "ngff/1", "ngff/2"]
    store = open_volume(out)  # holostream's own attributes are all still there
    g = store.geometry
    np.testing.assert_allclose(g.spacing, (2.5, 0.9, 0.8))
    axes = np.asarray(g.axes)
    for level, ds in enumerate(ms.datasets):
        scale, translation = (t.scale if t.type == "scale" else t.translation
                              for t in ds.coordinateTransformations)
        np.testing.assert_allclose(scale, np.multiply(g.spacing, 2 ** level))
        # the centre of level voxel (k, j, i) is that of the block of level-0 voxels
        # 2**L (k, j, i) .. 2**L (k, j, i) + 2**L - 1, in the frame of the store's axes
        idx = np.array([3, 5, 7])
        ngff_pos = np.asarray(scale) * idx + np.asarray(translation)
        centre0 = 2 ** level * idx + (2 ** level - 1) / 2
        lps = np.asarray(g.origin) + (centre0 * np.asarray(g.spacing)) @ axes
        np.testing.assert_allclose(ngff_pos, axes @ lps, atol=1e-9)
    levels = levels_of(out)
    assert [lv.shape for lv in levels] == [SHAPE, (69, 75, 71), (35, 38, 36)]
    assert all(lv.dtype == np.int16 for lv in levels)
    for level in (1, 2):
        np.testing.assert_array_equal(levels[level], reference_level(levels[level - 1]))
        arr = group[f"ngff/{level}"]
        assert arr.metadata.dimension_names == ("z", "y", "x")
        assert arr.chunks == (1, *arr.shape[1:])  # one plane per chunk, as data
    assert [a.name for a in store.status()] == ["data"]  # levels are not derived arrays
    classify(out, ClassifyParams(tf=TransferFunction.parse("0:0,1500:0.5,3000:1")),
             progress=False)  # derived arrays beside the levels: still the same image
    assert Image.from_zarr(zarr.open_group(out, mode="r")).ome_attributes == \
        image.ome_attributes
    assert {"gradient", "opacity"} <= {a.name for a in open_volume(out).status()}
    shown = json.loads(cli("info", "--json", out).stdout)["ome_zarr"]
    assert shown == {"version": "0.5", "levels": [
        {"path": p, "shape": list(lv.shape)} for p, lv in zip(
            ["data", "ngff/1", "ngff/2"], levels, strict=True)]}


def test_levels_in_a_store_at_a_url(tmp_path: Path) -> None:
    """An ingest into a store at a URL (written in place, tasks opening the level arrays
    through fsspec) gives the local store's levels and a valid NGFF image."""
    np.save(tmp_path / "v.npy", volume())
    reader = ReaderOptions(spacing=(1.0, 0.5, 0.5))
    ingest(tmp_path / "v.npy", tmp_path / "local.zarr", reader=reader, progress=False)
    url = "memory://holostream-test/url.zarr"
    ingest(tmp_path / "v.npy", url, reader=reader, progress=False)
    group = open_group(locate(url), mode="r")
    Image.from_zarr(group)
    local = levels_of(tmp_path / "local.zarr")
    for path, want in zip(ngff.level_paths(SHAPE), local, strict=True):
        np.testing.assert_array_equal(np.asarray(group[path][:]), want)
    there, here = group.attrs["ome"], zarr.open_group(tmp_path / "local.zarr").attrs["ome"]
    assert there["multiscales"][0].pop("name") == "url.zarr"
    assert here["multiscales"][0].pop("name") == "local.zarr"
    assert there == here


def test_levels_are_the_same_serial_parallel_resumed_and_out_of_order(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The levels come out of the ingest tasks (no pass over the stored planes), are
    identical for a serial ingest, two worker processes, an ingest interrupted inside a
    task and resumed, write_volume, and planes written in reverse order."""
    vol = volume()
    np.save(tmp_path / "v.npy", vol)
    src = str(tmp_path / "v.npy")
    reader = ReaderOptions(spacing=(1.25, 0.5, 0.75))
    calls: list[str] = []
    real_build = ngff.build_levels
    monkeypatch.setattr(ngff, "build_levels", lambda *a: calls.append("pass"))
    assert ingest_tasks.plan_tasks(137, vol[0].nbytes, multiple=4) == [
        (0, 64), (64, 128), (128, 137)]

    ingest(src, tmp_path / "serial.zarr", reader=reader, progress=False)
    serial = levels_of(tmp_path / "serial.zarr")
    np.testing.assert_array_equal(serial[0], vol)
    np.testing.assert_array_equal(serial[1], reference_level(vol))
    np.testing.assert_array_equal(serial[2], reference_level(serial[1]))

    ingest(src, tmp_path / "par.zarr", reader=reader, progress=False, workers=2)
    for a, b in zip(serial, levels_of(tmp_path / "par.zarr"), strict=True):
        np.testing.assert_array_equal(a, b)

    # interrupted at plane 70: task 0 is done, task 64 has written planes 64..69 (its
    # level planes are held until the task ends); the resumed run recomputes tasks 64
    # and 128 only, rewriting a level plane torn by the interruption
    real_read = ingest_tasks.read_checked

    def interrupting(source, k, where):
        if k == 70:
            raise KeyboardInterrupt
        return real_read(source, k, where)

    monkeypatch.setattr(ingest_tasks, "read_checked", interrupting)
    out = tmp_path / "resumed.zarr"
    with pytest.raises(Exception, match="run the same command again to resume"):
        ingest(src, out, reader=reader, progress=False)
    partial = tmp_path / ".resumed.zarr.partial"
    assert np.array_equal(zarr.open_array(partial / "data")[69], vol[69])
    assert not np.array_equal(zarr.open_array(partial / "data")[70], vol[70])
    zarr.open_array(partial / "ngff" / "1", mode="r+")[33] = 7  # a torn level plane
    monkeypatch.setattr(ingest_tasks, "read_checked", real_read)
    log = tmp_path / "tasks.log"
    monkeypatch.setenv("HOLOSTREAM_TASK_LOG", str(log))
    ingest(src, out, reader=reader, progress=False)
    assert log.read_text().split("\n")[:-1] == ["ingest planes 64", "ingest planes 128"]
    for a, b in zip(serial, levels_of(out), strict=True):
        np.testing.assert_array_equal(a, b)
    assert calls == []  # every level plane was written by the tasks

    write_volume(ArraySource(vol, Geometry(spacing=(1.25, 0.5, 0.75))),
                 tmp_path / "stream.zarr", progress=False)
    assert calls == []  # planes in order: levels streamed by the writer
    monkeypatch.setattr(ngff, "build_levels", real_build)
    with VolumeWriter(tmp_path / "reverse.zarr", vol.shape, vol.dtype,
                      Geometry(spacing=(1.25, 0.5, 0.75))) as w:
        for k in reversed(range(vol.shape[0])):
            w.write_plane(k, vol[k])
    for name in ("stream.zarr", "reverse.zarr"):
        for a, b in zip(serial, levels_of(tmp_path / name), strict=True):
            np.testing.assert_array_equal(a, b)


def test_resuming_a_partial_store_without_levels_builds_them(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A partial store left by an ingest without OME-Zarr levels (an older holostream)
    resumes: the levels are made in one pass over the finished planes, the same values."""
    vol = volume()
    np.save(tmp_path / "v.npy", vol)
    real_read = ingest_tasks.read_checked

    def interrupting(source, k, where):
        if k == 100:
            raise KeyboardInterrupt
        return real_read(source, k, where)

    monkeypatch.setattr(ingest_tasks, "read_checked", interrupting)
    out = tmp_path / "old.zarr"
    with pytest.raises(Exception, match="run the same command again to resume"):
        ingest(tmp_path / "v.npy", out, progress=False)
    partial = tmp_path / ".old.zarr.partial"
    shutil.rmtree(partial / "ngff")  # what an older holostream left
    monkeypatch.setattr(ingest_tasks, "read_checked", real_read)
    passes: list[int] = []
    real_build = ngff.build_levels
    monkeypatch.setattr(ngff, "build_levels", lambda *a: (passes.append(1), real_build(*a)))
    ingest(tmp_path / "v.npy", out, progress=False)
    assert passes == [1]
    levels = levels_of(out)
    np.testing.assert_array_equal(levels[1], reference_level(vol))
    np.testing.assert_array_equal(levels[2], reference_level(levels[1]))
    Image.from_zarr(zarr.open_group(out, mode="r"))


def test_small_volumes_have_level_0_only_and_labels_keep_their_values(
        tmp_path: Path) -> None:
    """A volume whose smallest side is at most 64 is an NGFF image of one level; the
    ``nearest`` method (label volumes) takes every second voxel, inventing no value."""
    small = volume((30, 80, 90))
    write_volume(ArraySource(small, Geometry(spacing=(1.0, 1.0, 1.0))), tmp_path / "s.zarr",
                 progress=False)
    image = Image.from_zarr(zarr.open_group(tmp_path / "s.zarr", mode="r"))
    assert [d.path for d in image.ome_attributes.multiscales[0].datasets] == ["data"]
    assert not (tmp_path / "s.zarr" / "ngff").exists()

    labels = (np.arange(np.prod(SHAPE)).reshape(SHAPE) % 5 * 10 + 7).astype(np.uint8)
    with VolumeWriter(tmp_path / "l.zarr", SHAPE, np.uint8, Geometry(spacing=(2, 1, 1)),
                      levels="nearest") as w:
        for k in range(SHAPE[0]):
            w.write_plane(k, labels[k])
    group = zarr.open_group(tmp_path / "l.zarr", mode="r")
    (ms,) = Image.from_zarr(group).ome_attributes.multiscales
    np.testing.assert_array_equal(group["ngff/1"][:], labels[::2, ::2, ::2])
    np.testing.assert_array_equal(group["ngff/2"][:], labels[::4, ::4, ::4])
    assert set(np.unique(group["ngff/2"][:])) <= set(np.unique(labels))
    assert ms.datasets[2].coordinateTransformations[1].translation == [0.0, 0.0, 0.0]


def _write_ngff05(path: Path, levels: list[np.ndarray], scales: list[list[float]],
                  translations: list[list[float]]) -> None:
    """An OME-Zarr 0.5 image written by ome-zarr-models (metadata) and zarr (data), with
    a leading channel axis of length 1 and axes in micrometres."""
    axes = [Axis(name="c", type="channel"),
            *(Axis(name=n, type="space", unit="micrometer") for n in "zyx")]
    specs = [ArraySpec.from_array(a, dimension_names=["c", "z", "y", "x"], chunk_grid={
        "name": "regular", "configuration": {"chunk_shape": [1, 4, *a.shape[2:]]}})
        for a in levels]
    image = Image.new(array_specs=specs, paths=["s0", "s1"], axes=axes, scales=scales,
                      translations=translations, name="written by ome-zarr-models")
    group = image.to_zarr(LocalStore(path), path="")
    for name, a in zip(("s0", "s1"), levels, strict=True):
        group[name][:] = a


def test_ome_zarr_images_ingest_at_a_chosen_level(tmp_path: Path) -> None:
    """An NGFF 0.5 image (Zarr v3) and an NGFF 0.4 image (Zarr v2) written by
    ome-zarr-models ingest with --level 0 and 1: the level's data, spacing from its scale
    (micrometres to mm), origin from its translation; a missing level is refused in one
    line; a holostream store reads at its own levels too."""
    l0 = volume((1, 40, 50, 60), seed=8)
    l1 = l0[:, ::2, ::2, ::2].copy()
    scales = [[1.0, 2000.0, 500.0, 250.0], [1.0, 4000.0, 1000.0, 500.0]]
    translations = [[0.0, 100.0, 200.0, 300.0], [0.0, 1100.0, 450.0, 425.0]]
    v05 = tmp_path / "v05.ome.zarr"
    _write_ngff05(v05, [l0, l1], scales, translations)

    v04 = tmp_path / "v04.ome.zarr"
    axes04 = [AxisV04(name=n, type="space", unit="micrometer") for n in "zyx"]
    specs04 = [ArraySpecV2.from_array(a[0], chunks=(4, *a.shape[2:]), dimension_separator="/")
               for a in (l0, l1)]
    image04 = ImageV04.new(array_specs=specs04, paths=["0", "1"], axes=axes04,
                           scales=[s[1:] for s in scales],
                           translations=[t[1:] for t in translations])
    g04 = image04.to_zarr(zarr.storage.LocalStore(v04), path="")
    for name, a in zip(("0", "1"), (l0, l1), strict=True):
        g04[name][:] = a[0]
    assert zarr.open_group(v04, mode="r").metadata.zarr_format == 2

    for src in (v05, v04):
        for level, want in ((0, l0[0]), (1, l1[0])):
            out = tmp_path / f"{src.stem}-{level}.zarr"
            run = cli("-q", "ingest", src, "--level", level, "-o", out)
            assert run.returncode == 0, run.stderr
            store = open_volume(out)
            np.testing.assert_array_equal(np.asarray(store.data[:]), want)
            np.testing.assert_allclose(store.spacing, np.asarray(scales[level][1:]) / 1000)
            tz, ty, tx = np.asarray(translations[level][1:]) / 1000
            np.testing.assert_allclose(store.geometry.origin, (tx, ty, tz))
            assert store.attrs["provenance"]["params"]["level"] == level
        run = cli("-q", "ingest", src, "--level", 2, "-o", tmp_path / "no.zarr")
        lines = run.stderr.strip().splitlines()
        assert run.returncode != 0 and len(lines) == 1, run.stderr
        assert "--level 2" in lines[0] and "levels 0..1" in lines[0] and src.name in lines[0]
        assert not (tmp_path / "no.zarr").exists()

    # a holostream store (itself an OME-Zarr image) at its level 1: ngff/1, with the
    # geometry its NGFF metadata gives, along its own axes
    nii = rotated_nifti(tmp_path / "scan.nii", volume())
    first = tmp_path / "first.zarr"
    assert cli("-q", "ingest", nii, "-o", first).returncode == 0
    again = tmp_path / "again.zarr"
    run = cli("-q", "ingest", first, "--level", 1, "-o", again)
    assert run.returncode == 0, run.stderr
    a, b = open_volume(first), open_volume(again)
    np.testing.assert_array_equal(np.asarray(b.data[:]), zarr.open_array(first / "ngff/1")[:])
    np.testing.assert_allclose(b.spacing, np.multiply(a.spacing, 2))
    np.testing.assert_allclose(b.geometry.axes, a.geometry.axes)
    centre = np.asarray(a.geometry.origin) + (0.5 * np.asarray(a.spacing)) @ np.asarray(
        a.geometry.axes)  # level-1 voxel 0 is the centre of level-0 voxels 0..1
    np.testing.assert_allclose(b.geometry.origin, centre, atol=1e-9)
    assert b.attrs["modality"] == a.attrs["modality"]
    assert json.loads((again / "zarr.json").read_text())["attributes"]["ome"]


def test_level_errors_are_one_line(tmp_path: Path) -> None:
    """--level on a Zarr array that is no OME-Zarr image, an image with two channels and
    malformed multiscales: one line naming the file, nothing written."""
    plain = tmp_path / "plain.zarr"
    zarr.create_array(plain, shape=(4, 8, 8), dtype="u1")[:] = 1
    run = cli("-q", "ingest", plain, "--level", 1, "-o", tmp_path / "a.zarr")
    lines = run.stderr.strip().splitlines()
    assert run.returncode != 0 and len(lines) == 1, run.stderr
    assert "--level needs an OME-Zarr image" in lines[0] and "plain.zarr" in lines[0]

    two = tmp_path / "two.ome.zarr"
    data = np.zeros((2, 4, 8, 8), np.uint8)
    _write_ngff05(two, [data, data[:, ::2, ::2, ::2]],
                  [[1, 1, 1, 1], [1, 2, 2, 2]], [[0, 0, 0, 0], [0, 0.5, 0.5, 0.5]])
    run = cli("-q", "ingest", two, "-o", tmp_path / "b.zarr")
    lines = run.stderr.strip().splitlines()
    assert run.returncode != 0 and len(lines) == 1, run.stderr
    assert "two.ome.zarr" in lines[0] and "2 entries along its channel axis 'c'" in lines[0]

    bad = tmp_path / "bad.ome.zarr"
    g = zarr.open_group(bad, mode="w", zarr_format=3)
    g.create_array("0", shape=(4, 8, 8), dtype="u1", dimension_names=("z", "y", "x"))
    g.attrs["ome"] = {"version": "0.5", "multiscales": [{
        "axes": [{"name": n, "type": "space"} for n in "zyx"],
        "datasets": [{"path": "0", "coordinateTransformations": [
            {"type": "affine", "affine": [1, 2]}]}]}]}
    run = cli("-q", "ingest", bad, "-o", tmp_path / "c.zarr")
    lines = run.stderr.strip().splitlines()
    assert run.returncode != 0 and len(lines) == 1, run.stderr
    assert "malformed OME-Zarr multiscales" in lines[0] and "'affine'" in lines[0]
    assert not any((tmp_path / n).exists() for n in ("a.zarr", "b.zarr", "c.zarr"))
