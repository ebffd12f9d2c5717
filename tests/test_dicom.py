"""DICOM series reader: real series from ../shared/data and synthetic ones made here."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pydicom
import pytest
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.uid import (
    DeflatedExplicitVRLittleEndian,
    ExplicitVRLittleEndian,
    JPEG2000Lossless,
    JPEGBaseline8Bit,
    JPEGLSLossless,
    MRImageStorage,
    RLELossless,
    generate_uid,
)

from holostream.errors import InputError
from holostream.store.readers import ReaderOptions
from holostream.store.readers.dicom import open_dicom

AXIAL = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]


def _ramp(z: float, rows: int = 8, cols: int = 6) -> np.ndarray:
    """A small plane that differs from slice to slice and from pixel to pixel."""
    return (np.arange(rows * cols, dtype=np.uint16).reshape(rows, cols) * 3
            + int(z * 10) % 1000).astype(np.uint16)


def make_slice(path: Path, z: float, *, series: str | None = None, number: int = 1,
               rows: int = 8, cols: int = 6, iop: list[float] | None = None,
               arr: np.ndarray | None = None, bits_stored: int = 16, **extra: object,
               ) -> Path:
    """Write one MR slice at ``z`` mm along an axial normal; ``extra`` sets header fields."""
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = MRImageStorage
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = MRImageStorage
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.Modality = "MR"
    ds.SeriesInstanceUID = series or "1.2.826.0.1.3680043.8.498.1"
    ds.SeriesNumber = number
    ds.SeriesDescription = f"test series {number}"
    ds.ImagePositionPatient = [-10.0, -20.0, z]
    ds.ImageOrientationPatient = iop or AXIAL
    ds.PixelSpacing = [0.5, 0.75]
    ds.SliceThickness = 1.0
    ds.set_pixel_data(_ramp(z, rows, cols) if arr is None else arr, "MONOCHROME2", bits_stored)
    for key, value in extra.items():
        setattr(ds, key, value)
    path.parent.mkdir(parents=True, exist_ok=True)
    ds.save_as(path, enforce_file_format=True)
    return path


def make_series(folder: Path, zs: list[float], **kw: object) -> list[Path]:
    return [make_slice(folder / f"im{i:03d}.dcm", z, **kw) for i, z in enumerate(zs)]


def opened(path: Path, **opts: object):
    return open_dicom(str(path), ReaderOptions(**opts))  # type: ignore[arg-type]


# --- real series --------------------------------------------------------------------


def test_pacsman_is_ordered_by_position(shared_data: Path) -> None:
    folder = shared_data / "dicom-pacsman"
    src = opened(folder)
    assert src.shape == (128, 128, 128)
    assert src.modality == "MR"
    assert src.description == "DICOM MR series, 128 slices of 128 x 128"
    geo = src.geometry
    assert geo.positions == tuple(float(k) for k in range(128))
    assert geo.spacing == (1.0, 1.0, 1.0)
    assert geo.origin == (-63.0, 0.0, 0.0)
    # IOP [0,-1,0, 1,0,0]: x along the row direction, y along the column direction
    assert geo.axes == ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, -1.0, 0.0))
    names = [Path(f["path"]).name for f in src.provenance.files]
    assert names == [f"slice{k}.dcm" for k in range(128)]  # not the file-name order
    assert all(len(f["sha256"]) == 64 for f in src.provenance.files[:3])
    for k in (0, 9, 100):
        ds = pydicom.dcmread(folder / f"slice{k}.dcm")
        expected = pydicom.pixels.apply_rescale(ds.pixel_array, ds)
        plane = src.read_plane(k)
        assert plane.dtype == src.dtype and plane.shape == (128, 128)
        np.testing.assert_array_equal(plane, expected)


def test_mr_scout_file_order_is_reversed(shared_data: Path) -> None:
    folder = shared_data / "dicom-mr-scout"  # also holds LICENSE.txt, CITATION.txt
    src = opened(folder)
    assert src.shape == (3, 512, 512)
    assert src.dtype == np.uint16  # 12 bits stored, no rescale
    assert src.geometry.positions == (0.0, 12.0, 24.0)
    assert src.geometry.origin[2] == -12.0
    assert src.geometry.spacing == (12.0, 0.9765625, 0.9765625)
    names = [Path(f["path"]).name for f in src.provenance.files]
    assert names == ["1-3.dcm", "1-2.dcm", "1-1.dcm"]
    for k, name in enumerate(names):
        np.testing.assert_array_equal(src.read_plane(k),
                                      pydicom.dcmread(folder / name).pixel_array)


# --- series selection ---------------------------------------------------------------


def test_two_series_are_listed_and_chosen(tmp_path: Path) -> None:
    uid_a, uid_b = generate_uid(), generate_uid()
    make_series(tmp_path, [0, 1, 2], series=uid_a, number=7)
    for i, z in enumerate([5.0, 7.0]):
        make_slice(tmp_path / f"b{i}.dcm", z, series=uid_b, number=3, rows=4, cols=4,
                   Modality="CT")
    with pytest.raises(InputError) as err:
        opened(tmp_path)
    msg = str(err.value)
    assert "2 DICOM series" in msg and "--series" in msg
    assert "1) series 3, CT, 2 slices of 4 x 4" in msg
    assert "2) series 7, MR, 3 slices of 8 x 6, 'test series 7'" in msg
    assert uid_a not in msg and uid_b not in msg
    assert opened(tmp_path, series="1").shape == (2, 4, 4)
    assert opened(tmp_path, series="2").shape == (3, 8, 6)
    assert opened(tmp_path, series=uid_a).shape == (3, 8, 6)
    with pytest.raises(InputError, match="from 1 to 2"):
        opened(tmp_path, series="3")


def test_subfolders_are_searched(shared_data: Path, tmp_path: Path) -> None:
    """Slices in nest/a/b/ (and nest/a/c/) are found; hidden folders are not entered;
    series are grouped across folders as before."""
    from holostream.store.readers import open_scan

    nest = tmp_path / "nest"
    copy_to = [nest / "a" / "b", nest / "a" / "c"]
    for i, k in enumerate(range(10)):
        dst = copy_to[i % 2]
        dst.mkdir(parents=True, exist_ok=True)
        shutil.copy(shared_data / "dicom-pacsman" / f"slice{k}.dcm", dst)
    hidden = nest / ".trash"
    make_series(hidden, [100.0, 101.0], rows=4, cols=4, series=generate_uid())
    with open_scan(nest) as src:
        assert src.shape == (10, 128, 128)
        flat = open_scan(shared_data / "dicom-pacsman")
        for k in (0, 9):
            np.testing.assert_array_equal(src.read_plane(k), flat.read_plane(k))
        assert all(f["path"].startswith(str(nest / "a")) for f in src.provenance.files)
    other = nest / "x" / "y"
    uid = generate_uid()
    make_series(other, [0.0, 1.0], rows=4, cols=4, series=uid, number=9)
    with pytest.raises(InputError, match=r"nest: folder holds 2 DICOM series"):
        opened(nest)
    assert opened(nest, series=uid).shape == (2, 4, 4)
    pacsman = str(pydicom.dcmread(shared_data / "dicom-pacsman" / "slice0.dcm").SeriesInstanceUID)
    # a missing slice is named by its path below the folder opened
    (nest / "a" / "b" / "slice4.dcm").unlink()
    with pytest.raises(InputError, match=r"\(a/c/slice3\.dcm, a/c/slice5\.dcm\)"):
        opened(nest, series=pacsman)


def test_non_dicom_and_imageless_files_are_skipped(tmp_path: Path) -> None:
    (tmp_path / "LICENSE").write_text("CC BY 4.0\n")
    (tmp_path / "empty").write_bytes(b"")
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = "1.2.840.10008.1.3.10"  # Media Storage Directory
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.save_as(tmp_path / "DICOMDIR", enforce_file_format=True)
    with pytest.raises(InputError, match="no DICOM images in folder"):
        opened(tmp_path)
    make_series(tmp_path, [0, 1])
    assert opened(tmp_path).shape == (2, 8, 6)


def test_single_file_is_a_one_slice_series(tmp_path: Path) -> None:
    f = make_series(tmp_path, [0, 1, 2])[1]
    src = opened(f)
    assert src.shape == (1, 8, 6)
    assert src.geometry.spacing == (1.0, 0.5, 0.75)  # SliceThickness; PixelSpacing rows, cols
    np.testing.assert_array_equal(src.read_plane(0), _ramp(1.0))


# --- consistency, positions ---------------------------------------------------------


def test_mixed_sizes_name_the_file(tmp_path: Path) -> None:
    make_series(tmp_path, [0, 1, 2])
    make_slice(tmp_path / "odd.dcm", 3, rows=4, cols=4)
    with pytest.raises(InputError, match=r"odd\.dcm: image size 4 x 4 differs"):
        opened(tmp_path)


def test_mixed_orientations_are_refused(tmp_path: Path) -> None:
    make_series(tmp_path, [0, 1, 2])
    make_slice(tmp_path / "tilted.dcm", 3, iop=[1, 0, 0, 0, 0.8, 0.6])
    with pytest.raises(InputError, match=r"tilted\.dcm: mixed orientations"):
        opened(tmp_path)


def test_duplicate_position(tmp_path: Path) -> None:
    make_series(tmp_path, [0, 1, 2, 2, 3])
    with pytest.raises(InputError, match=r"same position 2 mm \(im002.dcm, im003.dcm\)"):
        opened(tmp_path)


def test_missing_slice_and_allow_gaps(tmp_path: Path) -> None:
    make_series(tmp_path, [0, 2, 4, 8, 10])
    with pytest.raises(InputError, match=r"missing slice\(s\) between positions 4 and 8 mm"):
        opened(tmp_path)
    src = opened(tmp_path, allow_gaps=True)
    assert src.geometry.positions == (0.0, 2.0, 4.0, 8.0, 10.0)
    assert src.geometry.spacing[0] == 2.0
    assert any("missing slice" in n for n in src.provenance.notes)


def test_non_uniform_spacing_is_kept(tmp_path: Path) -> None:
    zs = [0.0, 3.0, 7.0, 12.0, 22.0, 29.0, 35.0]
    make_series(tmp_path, list(reversed(zs)))  # file order opposite to position order
    src = opened(tmp_path)
    assert src.geometry.positions == tuple(zs)
    assert not src.geometry.is_uniform()
    assert src.provenance.params["positions_mm"] == zs
    np.testing.assert_array_equal(src.read_plane(4), _ramp(22.0))


def test_oblique_positions_project_on_the_normal(tmp_path: Path) -> None:
    c, s = np.cos(0.3), np.sin(0.3)
    iop = [1.0, 0.0, 0.0, 0.0, c, -s]  # normal (0, s, c)
    for i, d in enumerate([4.0, 0.0, 2.0]):
        make_slice(tmp_path / f"s{i}.dcm", 0.0, iop=iop,
                   ImagePositionPatient=[5.0, d * s, d * c])
    src = opened(tmp_path)
    assert np.allclose(src.geometry.positions, (0.0, 2.0, 4.0))
    assert np.allclose(src.geometry.axes[0], (0.0, s, c))
    assert np.allclose(src.geometry.axes[1], (0.0, c, -s))
    assert np.allclose(src.geometry.origin, (5.0, 0.0, 0.0))


def test_without_positions_slice_location_orders(tmp_path: Path) -> None:
    for i, z in enumerate([2.0, 0.0, 1.0]):
        f = make_slice(tmp_path / f"s{i}.dcm", z, SliceLocation=z)
        ds = pydicom.dcmread(f)
        del ds.ImagePositionPatient
        ds.save_as(f)
    src = opened(tmp_path)
    assert src.geometry.positions == (0.0, 1.0, 2.0)
    assert any("SliceLocation" in n for n in src.provenance.notes)
    np.testing.assert_array_equal(src.read_plane(2), _ramp(2.0))


# --- pixel data ---------------------------------------------------------------------


def test_truncated_pixel_data_names_the_file(tmp_path: Path) -> None:
    files = make_series(tmp_path, [0, 1, 2])
    data = files[1].read_bytes()
    files[1].write_bytes(data[:-20])
    with pytest.raises(InputError, match=r"im001\.dcm: pixel data truncated"):
        opened(tmp_path)


def test_truncated_compressed_pixel_data_names_the_file(tmp_path: Path) -> None:
    files = make_series(tmp_path, [0, 1])
    ds = pydicom.dcmread(files[0])
    ds.compress(RLELossless)
    ds.save_as(files[0])
    files[0].write_bytes(files[0].read_bytes()[:-30])
    with pytest.raises(InputError, match=r"im000\.dcm: pixel data truncated"):
        opened(tmp_path)


def test_corrupt_compressed_data_fails_when_read(tmp_path: Path) -> None:
    files = make_series(tmp_path, [0, 1])
    ds = pydicom.dcmread(files[1])
    ds.compress(RLELossless)
    ds.save_as(files[1])
    data = bytearray(files[1].read_bytes())
    header = data.rindex(b"\xfe\xff\x00\xe0")  # the frame's item; RLE header follows it
    data[header + 8:header + 72] = b"\x01" * 64  # nonsense segment count and offsets
    files[1].write_bytes(bytes(data))
    src = opened(tmp_path)
    src.read_plane(0)
    with pytest.raises(InputError, match=r"im001\.dcm: cannot decode pixel data \(RLE"):
        src.read_plane(1)


def assert_compressed_copy_decodes_identically(plain: list[Path], packed: Path,
                                               syntax: str) -> None:
    """Compress the 3-slice series ``plain`` into ``packed`` with ``syntax``: the same
    planes come out, and the syntax is recorded."""
    packed.mkdir()
    for f in plain:
        ds = pydicom.dcmread(f)
        ds.compress(syntax)
        ds.save_as(packed / f.name)
    a, b = opened(plain[0].parent), opened(packed)
    assert b.provenance.params["transfer_syntax"] == [str(syntax)]
    for k in range(3):
        np.testing.assert_array_equal(a.read_plane(k), b.read_plane(k))


@pytest.mark.parametrize("syntax", [RLELossless, JPEG2000Lossless])
def test_compressed_copy_decodes_identically(tmp_path: Path, syntax: str) -> None:
    plain = make_series(tmp_path / "plain", [0, 1, 2], rows=64, cols=48)
    assert_compressed_copy_decodes_identically(plain, tmp_path / "packed", syntax)


def test_deflated_pacsman_slices(shared_data: Path, tmp_path: Path) -> None:
    """Deflated Explicit VR Little Endian: offsets lie inside the deflated stream, so the
    pixels are decoded from the whole dataset; they equal the uncompressed originals."""
    src = shared_data / "dicom-pacsman"
    for k in range(4):
        ds = pydicom.dcmread(src / f"slice{k}.dcm")
        ds.file_meta.TransferSyntaxUID = DeflatedExplicitVRLittleEndian
        ds.save_as(tmp_path / f"slice{k}.dcm", enforce_file_format=True)
    with opened(tmp_path) as packed:
        assert packed.provenance.params["transfer_syntax"] == [
            str(DeflatedExplicitVRLittleEndian)]
        assert packed.shape == (4, 128, 128)
        for k in range(4):
            want = pydicom.dcmread(src / f"slice{k}.dcm").pixel_array
            np.testing.assert_array_equal(packed.read_plane(k), want)


def _pacsman_8bit(shared_data: Path, tmp_path: Path, n: int = 3) -> list[Path]:
    """Three pacsman slices as 8-bit MONOCHROME2 (0, 100, 200) with smooth edges."""
    out = []
    for k in range(n):
        ds = pydicom.dcmread(shared_data / "dicom-pacsman" / f"slice{k + 60}.dcm")
        arr = (ds.pixel_array.astype(np.int32) * 100).clip(0, 255).astype(np.uint8)
        ds.set_pixel_data(arr, "MONOCHROME2", 8)
        ds.RescaleSlope, ds.RescaleIntercept = 1, 0
        path = tmp_path / "plain" / f"slice{k}.dcm"
        path.parent.mkdir(exist_ok=True)
        ds.save_as(path, enforce_file_format=True)
        out.append(path)
    return out


def test_jpeg_baseline_round_trip(shared_data: Path, tmp_path: Path) -> None:
    """JPEG Baseline (Process 1), encoded here with Pillow and decoded by the reader
    (pylibjpeg-libjpeg): equal to Pillow's own decoding within 1 and near the input."""
    import io

    from PIL import Image
    from pydicom.encaps import encapsulate

    plain = _pacsman_8bit(shared_data, tmp_path)
    (tmp_path / "jpeg").mkdir()
    pillow = []
    for f in plain:
        ds = pydicom.dcmread(f)
        buf = io.BytesIO()
        Image.fromarray(ds.pixel_array).save(buf, "JPEG", quality=95)
        pillow.append(np.asarray(Image.open(io.BytesIO(buf.getvalue()))).astype(int))
        ds.PixelData = encapsulate([buf.getvalue()])
        ds["PixelData"].VR = "OB"
        ds.file_meta.TransferSyntaxUID = JPEGBaseline8Bit
        ds.save_as(tmp_path / "jpeg" / f.name, enforce_file_format=True)
    a, b = opened(tmp_path / "plain"), opened(tmp_path / "jpeg")
    assert b.provenance.params["transfer_syntax"] == [str(JPEGBaseline8Bit)]
    assert b.dtype == np.uint8
    for k in range(3):
        got = b.read_plane(k).astype(int)
        assert np.abs(got - pillow[k]).max() <= 1
        assert np.abs(got - a.read_plane(k).astype(int)).mean() < 2


def test_jpeg_ls_lossless_round_trip(shared_data: Path, tmp_path: Path) -> None:
    """JPEG-LS Lossless decodes to the input exactly (pydicom's encoder needs pyjpegls)."""
    pytest.importorskip("jpeg_ls", reason="no JPEG-LS encoder (pyjpegls) installed")
    plain = _pacsman_8bit(shared_data, tmp_path)
    assert_compressed_copy_decodes_identically(plain, tmp_path / "jls", JPEGLSLossless)


def test_undecodable_transfer_syntax_is_named(tmp_path: Path) -> None:
    f = make_series(tmp_path, [0])[0]
    ds = pydicom.dcmread(f)
    ds.compress(RLELossless)
    ds.file_meta.TransferSyntaxUID = "1.2.840.10008.1.2.4.100"  # MPEG2
    ds.save_as(f)
    with pytest.raises(InputError, match=r"im000\.dcm: transfer syntax MPEG2 .* cannot be"):
        opened(tmp_path)


def test_colour_images_are_refused(tmp_path: Path) -> None:
    meta_src = make_series(tmp_path, [0])[0]
    ds = pydicom.dcmread(meta_src)
    ds.set_pixel_data(np.zeros((8, 6, 3), np.uint8), "RGB", 8)
    ds.save_as(meta_src)
    with pytest.raises(InputError, match=r"im000\.dcm: colour image \(RGB"):
        opened(tmp_path)


def test_float_rescale(tmp_path: Path) -> None:
    make_series(tmp_path, [0, 1, 2], RescaleSlope=0.5, RescaleIntercept=-10.25)
    src = opened(tmp_path)
    assert src.dtype == np.float32
    np.testing.assert_allclose(src.read_plane(1), _ramp(1.0) * 0.5 - 10.25)


def test_integer_rescale_picks_smallest_type(tmp_path: Path) -> None:
    def arr12(z: float) -> np.ndarray:
        return (_ramp(z) * 50 % 4096).astype(np.uint16)

    for i, z in enumerate([0.0, 1.0]):
        make_slice(tmp_path / "ct" / f"s{i}.dcm", z, arr=arr12(z), bits_stored=12,
                   RescaleSlope=1, RescaleIntercept=-1024)
    src = opened(tmp_path / "ct")
    assert src.dtype == np.int16  # [0, 4095] - 1024
    np.testing.assert_array_equal(src.read_plane(1), arr12(1.0).astype(np.int32) - 1024)
    small = (np.arange(48).reshape(8, 6)).astype(np.uint8)
    make_slice(tmp_path / "u8" / "s.dcm", 0, arr=small, bits_stored=8)
    assert opened(tmp_path / "u8").dtype == np.uint8
    make_slice(tmp_path / "i8" / "s.dcm", 0, arr=small, bits_stored=8, RescaleIntercept=-128)
    assert opened(tmp_path / "i8").dtype == np.int8
    make_slice(tmp_path / "i32" / "s.dcm", 0, bits_stored=16, RescaleIntercept=-1024)
    assert opened(tmp_path / "i32").dtype == np.int32


def test_per_slice_rescale(tmp_path: Path) -> None:
    make_slice(tmp_path / "a.dcm", 0.0, RescaleSlope=1, RescaleIntercept=0)
    make_slice(tmp_path / "b.dcm", 1.0, RescaleSlope=1, RescaleIntercept=100)
    make_slice(tmp_path / "c.dcm", 2.0, RescaleSlope=2, RescaleIntercept=0)
    src = opened(tmp_path)
    assert src.dtype == np.float32  # one slope is not 1
    np.testing.assert_array_equal(src.read_plane(0), _ramp(0.0))
    np.testing.assert_array_equal(src.read_plane(1), _ramp(1.0) + 100.0)
    np.testing.assert_array_equal(src.read_plane(2), _ramp(2.0) * 2.0)
    assert src.provenance.params["rescale"]["intercept"] == [0.0, 100.0, 0.0]
    (tmp_path / "c.dcm").unlink()
    src = opened(tmp_path)
    assert src.dtype == np.int32  # uint16 range + 100
    np.testing.assert_array_equal(src.read_plane(1), _ramp(1.0).astype(np.int32) + 100)


def test_monochrome1_is_kept_and_noted(tmp_path: Path) -> None:
    make_series(tmp_path, [0, 1], PhotometricInterpretation="MONOCHROME1")
    src = opened(tmp_path)
    np.testing.assert_array_equal(src.read_plane(0), _ramp(0.0))
    assert any("MONOCHROME1" in n for n in src.provenance.notes)


# --- multi-frame --------------------------------------------------------------------


def _enhanced(path: Path, zs: list[float], slopes: list[float] | None = None) -> np.ndarray:
    frames = np.stack([_ramp(z) for z in zs])
    ds = pydicom.dcmread(make_slice(path, 0.0))
    del ds.ImagePositionPatient, ds.ImageOrientationPatient, ds.PixelSpacing
    ds.SOPClassUID = ds.file_meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.4.1"
    ds.set_pixel_data(frames, "MONOCHROME2", 16)
    shared = Dataset()
    orient, measures = Dataset(), Dataset()
    orient.ImageOrientationPatient = AXIAL
    measures.PixelSpacing, measures.SliceThickness = [0.5, 0.5], 2.0
    shared.PlaneOrientationSequence = [orient]
    shared.PixelMeasuresSequence = [measures]
    ds.SharedFunctionalGroupsSequence = [shared]
    per = []
    for i, z in enumerate(zs):
        item, plane = Dataset(), Dataset()
        plane.ImagePositionPatient = [0.0, 0.0, z]
        item.PlanePositionSequence = [plane]
        if slopes is not None:
            tr = Dataset()
            tr.RescaleSlope, tr.RescaleIntercept = slopes[i], 0
            item.PixelValueTransformationSequence = [tr]
        per.append(item)
    ds.PerFrameFunctionalGroupsSequence = per
    ds.save_as(path)
    return frames


def test_enhanced_multi_frame_planes(tmp_path: Path) -> None:
    zs = [4.0, 0.0, 2.0]
    frames = _enhanced(tmp_path / "mf.dcm", zs, slopes=[1.0, 2.0, 1.0])
    src = opened(tmp_path)
    assert src.shape == (3, 8, 6)
    assert src.geometry.positions == (0.0, 2.0, 4.0)
    assert src.geometry.spacing == (2.0, 0.5, 0.5)
    assert "multi-frame" in src.description
    np.testing.assert_array_equal(src.read_plane(0), frames[1] * 2.0)
    np.testing.assert_array_equal(src.read_plane(2), frames[0])


def test_multi_frame_without_positions_is_refused(tmp_path: Path) -> None:
    f = make_series(tmp_path, [0])[0]
    ds = pydicom.dcmread(f)
    ds.set_pixel_data(np.zeros((2, 8, 6), np.uint16), "MONOCHROME2", 16)
    ds.save_as(f)
    with pytest.raises(InputError, match="multi-frame DICOM .* not supported"):
        opened(tmp_path)


# --- patient data -------------------------------------------------------------------


def test_patient_fields_never_leak(tmp_path: Path) -> None:
    phi = {"PatientName": "Doe^Jane", "PatientID": "PID12345", "PatientBirthDate": "19700131",
           "InstitutionName": "St Elsewhere", "ReferringPhysicianName": "House^Greg",
           "AccessionNumber": "ACC998877", "StudyInstanceUID": "1.2.3.999.4242"}
    series = "1.2.3.999.5151"
    make_series(tmp_path / "one", [0, 1, 2], series=series, **phi)
    make_slice(tmp_path / "two" / "a.dcm", 0, series=series, **phi)
    make_slice(tmp_path / "two" / "b.dcm", 5, series="1.2.3.999.6161", number=2, **phi)
    (tmp_path / "dup").mkdir()
    for name in ("a.dcm", "b.dcm"):  # two slices at one position
        shutil.copy(tmp_path / "one" / "im000.dcm", tmp_path / "dup" / name)
    texts = []
    src = opened(tmp_path / "one")
    texts += [repr(src.provenance.to_attrs()), str(src.provenance.to_attrs()),
              src.description, repr(src.geometry)]
    for folder in ("two", "dup"):
        with pytest.raises(InputError) as err:
            opened(tmp_path / folder)
        texts.append(str(err.value))
    blob = "\n".join(texts)
    for value in [*phi.values(), series, "1.2.3.999.6161", "Doe", "Jane", "19700131"]:
        assert value not in blob
