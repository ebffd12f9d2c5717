"""Values with units (HU for CT, --rescale for raw CT) and label volumes (nearest
resampling, the store's mark, label tables in classification)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import zarr
from clitools import run_cli
from dicomtools import new_dataset
from pydicom.dataset import Dataset
from pydicom.uid import CTImageStorage

from holostream.cli import main
from holostream.errors import ParameterError
from holostream.params import ClassifyParams
from holostream.raycast.labels import LabelTable, label_lookup
from holostream.raycast.shading import Shading
from holostream.store.units import HU, is_label_volume, value_units
from holostream.store.volume import open_volume

SEGMENTATION = "1.2.840.10008.5.1.4.1.1.66.4"




def refused(rc: int, err: str, *needles: str) -> None:
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("holostream: error: "), err
    for n in needles:
        assert n in lines[0], (n, lines[0])


def data(store: Path) -> np.ndarray:
    return np.asarray(zarr.open_group(store, mode="r")["data"][:])


def info(capsys: pytest.CaptureFixture[str], store: Path) -> dict:
    rc, out, err = run_cli(capsys, "info", "--json", store)
    assert rc == 0, err
    return json.loads(out)


def ct_slices(folder: Path, n: int = 12) -> np.ndarray:
    """A CT stored as VTK's head is: raw uint16 slices, values offset by +1024."""
    folder.mkdir()
    rng = np.random.default_rng(4)
    hu = rng.integers(-1000, 2500, (n, 24, 20))
    raw = (hu + 1024).astype(np.uint16)
    for k in range(n):
        raw[k].tofile(folder / f"ct.{k + 1}")
    return raw


# ------------------------------------------------------------------ units


def test_rescale_makes_hu_and_info_shows_it(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    raw = ct_slices(tmp_path / "ct")
    args = ["ingest", tmp_path / "ct" / "ct", "--shape", "24,20", "--dtype", "uint16",
            "--input-spacing", "1.5,0.8,0.8"]
    rc, _, err = run_cli(capsys, *args, "-o", tmp_path / "raw.zarr")
    assert rc == 0, err
    assert value_units(open_volume(tmp_path / "raw.zarr")) is None
    assert info(capsys, tmp_path / "raw.zarr")["units"] is None
    rc, out, err = run_cli(capsys, *args, "--rescale", "1,-1024", "-o", tmp_path / "hu.zarr")
    assert rc == 0, err
    assert "units       Hounsfield units (HU)" in out
    store = open_volume(tmp_path / "hu.zarr")
    assert value_units(store) == HU and not is_label_volume(store)
    assert store.attrs["values"] == {"units": "HU", "labels": False}
    got = data(tmp_path / "hu.zarr")
    assert got.dtype == np.int32  # uint16 - 1024 needs more than int16 in general
    np.testing.assert_array_equal(got, raw.astype(np.int32) - 1024)
    rc, out, _ = run_cli(capsys, "info", tmp_path / "raw.zarr")
    assert "units       raw / unknown" in out
    rc, _, err = run_cli(capsys, *args, "--rescale", "0,5", "-o", tmp_path / "bad.zarr")
    refused(rc, err, "rescale slope must not be 0")


def _dicom_ct(folder: Path, intercept: float | None, modality: str = "CT") -> None:
    folder.mkdir()
    for k in range(4):
        ds = new_dataset(CTImageStorage)
        ds.SeriesInstanceUID = "1.2.826.0.1.3680043.8.498.5"
        ds.Modality = modality
        ds.ImagePositionPatient = [0.0, 0.0, 2.0 * k]
        ds.ImageOrientationPatient = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        ds.PixelSpacing = [0.5, 0.5]
        ds.set_pixel_data(np.full((8, 8), 1000 + k, np.uint16), "MONOCHROME2", 12)
        if intercept is not None:
            ds.RescaleSlope, ds.RescaleIntercept = 1, intercept
        ds.save_as(folder / f"{k}.dcm", enforce_file_format=True)


def test_dicom_ct_is_in_hu_once_rescaled(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    _dicom_ct(tmp_path / "ct", -1024.0)
    rc, _, err = run_cli(capsys, "ingest", tmp_path / "ct", "-o", tmp_path / "ct.zarr")
    assert rc == 0, err
    assert info(capsys, tmp_path / "ct.zarr")["units"] == "HU"
    assert data(tmp_path / "ct.zarr")[2, 0, 0] == 1002 - 1024
    # already HU: --rescale would convert twice
    rc, _, err = run_cli(capsys, "ingest", tmp_path / "ct", "--rescale", "1,-1024",
                         "-o", tmp_path / "twice.zarr")
    refused(rc, err, "already in HU")
    # a CT without a rescale is raw, and says how to convert it
    _dicom_ct(tmp_path / "noscale", None)
    rc, _, err = run_cli(capsys, "ingest", tmp_path / "noscale", "-o", tmp_path / "n.zarr")
    assert rc == 0, err
    d = info(capsys, tmp_path / "n.zarr")
    assert d["units"] is None and any("--rescale" in n for n in d["notes"])
    # MR has no absolute units
    _dicom_ct(tmp_path / "mr", -1024.0, modality="MR")
    rc, _, err = run_cli(capsys, "ingest", tmp_path / "mr", "-o", tmp_path / "mr.zarr")
    assert rc == 0, err
    assert info(capsys, tmp_path / "mr.zarr")["units"] is None


# ------------------------------------------------------------------ label volumes


def label_volume() -> np.ndarray:
    """Tissue labels 0 (outside), 17 and 21 in blocks, on anisotropic voxels."""
    lab = np.zeros((10, 16, 16), np.uint8)
    lab[2:8, 3:13, 3:8] = 17
    lab[2:8, 3:13, 8:13] = 21
    return lab


def test_isotropic_labels_stay_labels(tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    np.save(tmp_path / "seg.npy", label_volume())
    common = ["ingest", tmp_path / "seg.npy", "--input-spacing", "3,1.5,1.5",
              "--isotropic", "0.5"]
    rc, _, err = run_cli(capsys, *common, "-o", tmp_path / "lin.zarr")
    assert rc == 0, err
    assert set(np.unique(data(tmp_path / "lin.zarr"))) - {0, 17, 21}  # linear invents 19 ...
    rc, out, err = run_cli(capsys, *common, "--labels", "-o", tmp_path / "lab.zarr")
    assert rc == 0, err
    got = data(tmp_path / "lab.zarr")
    assert got.dtype == np.uint8 and set(np.unique(got)) == {0, 17, 21}
    store = open_volume(tmp_path / "lab.zarr")
    assert is_label_volume(store) and store.attrs["values"]["labels"] is True
    assert "a label volume" in out
    stages = store.attrs["provenance"]["params"]["preprocess_stages"]
    assert {s.get("interpolation") for s in stages if "resample" in s["stage"]} == {"nearest"}
    # what would invent labels is refused
    rc, _, err = run_cli(capsys, *common, "--labels", "--interpolation", "cubic",
                         "-o", tmp_path / "x.zarr")
    refused(rc, err, "nearest-neighbour interpolation only, not cubic")
    rc, _, err = run_cli(capsys, *common, "--labels", "--lowpass", "1",
                         "-o", tmp_path / "x.zarr")
    refused(rc, err, "cannot be applied to a label volume")
    assert not (tmp_path / "x.zarr").exists()


def test_ome_zarr_levels_of_a_label_volume_are_labels(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The downsampled OME-Zarr levels of a label store pick voxels (a 2x2x2 mean of
    labels 17 and 21 would invent 19)."""
    import zarr

    lab = np.full((140, 140, 140), 17, np.uint8)
    lab[:, :, 1::2] = 21  # every 2x2x2 block holds both labels
    lab[:20] = 0
    np.save(tmp_path / "seg.npy", lab)
    rc, _, err = run_cli(capsys, "ingest", tmp_path / "seg.npy", "--labels",
                         "-o", tmp_path / "lab.zarr")
    assert rc == 0, err
    levels = zarr.open_group(str(tmp_path / "lab.zarr"), mode="r")["ngff"]
    names = sorted(levels.array_keys())
    assert names  # 140 voxels a side: at least one level below the full resolution
    for name in names:
        assert set(np.unique(levels[name][:])) <= {0, 17, 21}


def _segmentation(path: Path, lab: np.ndarray) -> None:
    """A DICOM SEG (one binary-valued segment per frame position) as pydicom writes it."""
    ds = new_dataset(SEGMENTATION)
    ds.SeriesInstanceUID = "1.2.826.0.1.3680043.8.498.9"
    ds.Modality = "SEG"
    ds.SegmentationType = "FRACTIONAL"
    ds.set_pixel_data(lab, "MONOCHROME2", 8)
    shared, orient, measures = Dataset(), Dataset(), Dataset()
    orient.ImageOrientationPatient = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    measures.PixelSpacing, measures.SliceThickness = [1.5, 1.5], 3.0
    shared.PlaneOrientationSequence, shared.PixelMeasuresSequence = [orient], [measures]
    ds.SharedFunctionalGroupsSequence = [shared]
    per = []
    for k in range(lab.shape[0]):
        item, plane = Dataset(), Dataset()
        plane.ImagePositionPatient = [0.0, 0.0, 3.0 * k]
        item.PlanePositionSequence = [plane]
        per.append(item)
    ds.PerFrameFunctionalGroupsSequence = per
    ds.save_as(path, enforce_file_format=True)


def test_dicom_seg_resamples_nearest_automatically(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "seg").mkdir()
    _segmentation(tmp_path / "seg" / "seg.dcm", label_volume())
    rc, _, err = run_cli(capsys, "ingest", tmp_path / "seg", "--isotropic", "0.5",
                         "-o", tmp_path / "s.zarr")
    assert rc == 0, err
    assert set(np.unique(data(tmp_path / "s.zarr"))) == {0, 17, 21}
    assert info(capsys, tmp_path / "s.zarr")["labels"] is True
    rc, _, err = run_cli(capsys, "ingest", tmp_path / "seg", "--isotropic", "0.5",
                         "--interpolation", "linear", "-o", tmp_path / "l.zarr")
    refused(rc, err, "is a segmentation", "nearest-neighbour interpolation only")


# ------------------------------------------------------------------ label tables

TABLE = """
[labels]
default = { opacity = 0.0, colour = [0.1, 0.1, 0.1] }
17 = { name = "bone", opacity = 1.0, colour = [0.93, 0.89, 0.80] }
21 = { name = "skin", opacity = 0.25, colour = [0.9, 0.65, 0.55] }
18 = { opacity = 0.5 }
"""


def test_label_table_maps_each_label(tmp_path: Path) -> None:
    (tmp_path / "t.toml").write_text(TABLE)
    table = LabelTable.from_toml(tmp_path / "t.toml")
    values = np.array([[0, 17, 18], [19, 21, 255]], np.uint8)
    np.testing.assert_array_equal(table(values), np.float32([[0, 1, 0.5], [0, 0.25, 0]]))
    np.testing.assert_allclose(table.colours(values)[1, 1], [0.9, 0.65, 0.55], rtol=1e-6)
    np.testing.assert_allclose(table.colours(values)[1, 2], [0.1, 0.1, 0.1], rtol=1e-6)
    # the shader's tissue thresholds give each integer label exactly its colour
    shading = Shading(tissue_colours=table.tissue_colours())
    _, colours = shading.tissue_table()
    every = np.arange(0, 40)
    np.testing.assert_allclose(colours[shading.tissue_index(every)], table.colours(every),
                               rtol=1e-6)
    assert LabelTable.from_value(table.to_attrs()) == table
    np.testing.assert_array_equal(
        label_lookup(np.array([1.0, 2.0, 2.5]), np.array([2.0]), np.array([7.0]), -1.0),
        [-1.0, 7.0, -1.0])
    for bad, msg in (('[labels]\n17 = { opacity = 2 }', "opacity 2 is not a number"),
                     ('[labels]\nbone = { opacity = 1 }', "not a whole-number label"),
                     ('[labels]\n17 = { opacity = 1, colour = [1, 2] }', "colour"),
                     ('[labels]\n17 = { opacity = 1, shine = 3 }', "unknown keys")):
        (tmp_path / "b.toml").write_text(bad)
        with pytest.raises(ParameterError, match=msg):
            LabelTable.from_toml(tmp_path / "b.toml")


def test_classify_with_a_label_table(tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    np.save(tmp_path / "seg.npy", label_volume())
    rc, _, err = run_cli(capsys, "-q", "ingest", tmp_path / "seg.npy", "--labels",
                         "-o", tmp_path / "s.zarr")
    assert rc == 0, err
    (tmp_path / "t.toml").write_text(TABLE)
    rc, out, err = run_cli(capsys, "classify", tmp_path / "s.zarr", "--labels",
                           tmp_path / "t.toml", "--gradient-scale", "off")
    assert rc == 0, err
    assert "labels 17:1,18:0.5,21:0.25" in out
    opacity = np.asarray(zarr.open_group(tmp_path / "s.zarr", mode="r")["opacity"][:])
    lab = label_volume()
    expect = np.where(lab == 17, 1.0, np.where(lab == 21, 0.25, 0.0)).astype(np.float32)
    np.testing.assert_array_equal(opacity, expect)
    params = ClassifyParams.from_dict({"labels": str(tmp_path / "t.toml")})
    assert params.key_params()["tf"]["kind"] == "labels"


def test_a_label_volume_renders_in_its_tables_colours(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Rendered without tissue colours of its own, a store classified with a label table
    shows each label in the table's colour: the same frames as giving those colours as
    the shading's tissue colours, and others than the uncoloured lights alone."""
    from holostream.params import RenderParams
    from holostream.raycast.render import render

    np.save(tmp_path / "seg.npy", label_volume())
    assert main(["-q", "ingest", str(tmp_path / "seg.npy"), "--labels",
                 "-o", str(tmp_path / "s.zarr")]) == 0
    (tmp_path / "t.toml").write_text(TABLE)
    assert main(["-q", "classify", str(tmp_path / "s.zarr"), "--labels",
                 str(tmp_path / "t.toml"), "--gradient-scale", "off"]) == 0
    table = LabelTable.from_toml(tmp_path / "t.toml")
    base = {"printer": {"views": 6, "viewing_distance": 80.0}, "width": 24}
    auto = render(tmp_path / "s.zarr", tmp_path / "auto.zarr", RenderParams.from_dict(base),
                  progress=False)
    given = RenderParams.from_dict(base)
    given = given.__class__(**{**given.__dict__, "shading": Shading(
        **{**given.shading.__dict__, "tissue_colours": table.tissue_colours()})})
    explicit = render(tmp_path / "s.zarr", tmp_path / "given.zarr", given, progress=False)
    assert auto.coverage[:].max() > 0.5
    np.testing.assert_array_equal(auto.color[:], explicit.color[:])
    assert auto.attrs["params"]["shading"]["tissue_colours"]
    # white tissue colours (the lights alone) colour otherwise: the table's colours show
    white = given.__class__(**{**given.__dict__, "shading": Shading(
        **{**given.shading.__dict__, "tissue_colours": ((0.0, (1.0, 1.0, 1.0)),)})})
    lights = render(tmp_path / "s.zarr", tmp_path / "white.zarr", white, progress=False)
    assert not np.array_equal(auto.color[:], lights.color[:])


def test_binary_seg_of_two_segments_is_one_label_map(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    """A BINARY SEG as segmentation tools write it: 1-bit frames, one per segment and
    position where the segment is present, each naming its segment; segment 2 overlaps
    segment 1 on two positions."""
    from pydicom.pixels import pack_bits

    rng = np.random.default_rng(8)
    frames, where = [], []
    for seg, zs in ((1, range(0, 5)), (2, range(3, 7))):
        for z in zs:
            frames.append(rng.random((12, 16)) > 0.6)
            where.append((seg, z))
    ds = new_dataset(SEGMENTATION)
    ds.SeriesInstanceUID = "1.2.826.0.1.3680043.8.498.10"
    ds.Modality, ds.SegmentationType = "SEG", "BINARY"
    ds.NumberOfFrames, ds.Rows, ds.Columns = len(frames), 12, 16
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 1, 1, 0, 0
    ds.PixelData = pack_bits(np.stack(frames).astype(np.uint8))
    shared, orient, measures = Dataset(), Dataset(), Dataset()
    orient.ImageOrientationPatient = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    measures.PixelSpacing, measures.SliceThickness = [0.8, 0.8], 2.0
    shared.PlaneOrientationSequence, shared.PixelMeasuresSequence = [orient], [measures]
    ds.SharedFunctionalGroupsSequence = [shared]
    per = []
    for seg, z in where:
        item, plane, ident = Dataset(), Dataset(), Dataset()
        plane.ImagePositionPatient = [0.0, 0.0, 2.0 * z]
        ident.ReferencedSegmentNumber = seg
        item.PlanePositionSequence, item.SegmentIdentificationSequence = [plane], [ident]
        per.append(item)
    ds.PerFrameFunctionalGroupsSequence = per
    (tmp_path / "seg").mkdir()
    ds.save_as(tmp_path / "seg" / "seg.dcm", enforce_file_format=True)

    rc, _, err = run_cli(capsys, "ingest", tmp_path / "seg", "-o", tmp_path / "s.zarr")
    assert rc == 0, err
    expect = np.zeros((7, 12, 16), np.uint8)
    for (seg, z), mask in zip(where, frames, strict=True):
        expect[z][mask] = seg  # segment 2 after 1: the higher number wins
    got = data(tmp_path / "s.zarr")
    np.testing.assert_array_equal(got, expect)
    d = info(capsys, tmp_path / "s.zarr")
    assert d["labels"] is True and d["spacing_mm"] == [2.0, 0.8, 0.8]
    assert any("9 frames of 2 segment(s) [1, 2] merged into 7 label planes" in n
               for n in d["notes"])


def test_ingest_table_of_a_config_file(tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    """The new options from the [ingest] table of --config, as the flags' names."""
    raw = ct_slices(tmp_path / "ct", n=6)
    (tmp_path / "a.toml").write_text('[ingest]\nshape = [24, 20]\ndtype = "uint16"\n'
                                     'input-spacing = [2.0, 0.8, 0.8]\nrescale = "1,-1024"\n'
                                     'spacing = 1.0\ninterpolation = "cubic"\n')
    rc, _, err = run_cli(capsys, "ingest", tmp_path / "ct" / "ct", "--config",
                         tmp_path / "a.toml", "-o", tmp_path / "a.zarr")
    assert rc == 0, err
    store = open_volume(tmp_path / "a.zarr")
    assert value_units(store) == HU and store.shape == (11, 24, 20)
    stages = {s["stage"]: s for s in store.attrs["provenance"]["params"]["preprocess_stages"]}
    assert stages["z_resample"]["interpolation"] == "cubic"
    assert stages["rescale"] == {"stage": "rescale", "slope": 1.0, "intercept": -1024.0,
                                 "units": "HU"}
    np.testing.assert_array_equal(data(tmp_path / "a.zarr")[::2], raw.astype(np.int32) - 1024)
    (tmp_path / "b.toml").write_text('[ingest]\nlabels = true\nrescale = [1, 0]\n')
    rc, _, err = run_cli(capsys, "ingest", tmp_path / "ct" / "ct", "--shape", "24,20",
                         "--dtype", "uint16", "--config", tmp_path / "b.toml",
                         "-o", tmp_path / "b.zarr")
    refused(rc, err, "rescale (--rescale) cannot be applied to a label volume")
