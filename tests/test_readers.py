"""Readers other than DICOM: real scans from ../shared/data and generated files."""

from __future__ import annotations

import gzip
import time
import tracemalloc
import zlib
from pathlib import Path

import h5py
import nibabel as nib
import numpy as np
import pytest
import tifffile
import zarr

from holostream.errors import InputError, ParameterError
from holostream.store.readers import ReaderOptions, open_scan
from holostream.store.readers.hdf5 import open_hdf5
from holostream.store.readers.metaimage import open_metaimage
from holostream.store.readers.nifti import open_nifti
from holostream.store.readers.npy import open_npy
from holostream.store.readers.raw import open_raw, open_raw_slices
from holostream.store.readers.tiff import open_tiff
from holostream.store.readers.zarr_array import open_zarr
from holostream.store.source import Geometry, PlaneSource

RAS_TO_LPS = np.diag([-1.0, -1.0, 1.0])


def planes(src: PlaneSource) -> np.ndarray:
    """Every plane, read one at a time, stacked (the volumes here are small)."""
    out = np.stack([src.read_plane(k) for k in range(src.shape[0])])
    assert out.shape == src.shape and out.dtype == src.dtype
    return out


def volume(shape: tuple[int, int, int] = (5, 6, 7), dtype: str = "uint16") -> np.ndarray:
    rng = np.random.default_rng(7)
    return rng.integers(0, 1000, size=shape).astype(dtype)


# ------------------------------------------------------------------ real scans


def test_mr_head_metaimage(shared_data: Path) -> None:
    mhd = shared_data / "mr-head" / "HeadMRVolume.mhd"
    with open_scan(mhd) as src:
        assert src.provenance.format == "metaimage"
        assert src.shape == (42, 62, 48) and src.dtype == np.uint8
        assert src.geometry.spacing == (4.0, 4.0, 4.0)
        assert src.geometry.axes is None
        expected = np.fromfile(mhd.with_suffix(".raw"), dtype=np.uint8).reshape(42, 62, 48)
        np.testing.assert_array_equal(planes(src), expected)
        names = [Path(f["path"]).name for f in src.provenance.files]
        assert names == ["HeadMRVolume.mhd", "HeadMRVolume.raw"]


def test_mni_nifti(shared_data: Path) -> None:
    path = shared_data / "mni-avg152" / "avg152T1_RL_nifti.nii.gz"
    img = nib.load(path)
    with open_scan(path) as src:
        assert src.provenance.format == "nifti"
        assert src.shape == (91, 109, 91) and src.dtype == np.uint8
        assert src.geometry.spacing == (2.0, 2.0, 2.0)
        np.testing.assert_array_equal(planes(src), img.get_fdata().transpose(2, 1, 0))
        lps = RAS_TO_LPS @ img.affine[:3, :3]
        expected = [lps[:, c] / np.linalg.norm(lps[:, c]) for c in (2, 1, 0)]
        np.testing.assert_allclose(src.geometry.axes, expected)
        np.testing.assert_allclose(src.geometry.origin, RAS_TO_LPS @ img.affine[:3, 3])
        assert src.geometry.axes[2] == (-1.0, 0.0, 0.0)  # i runs toward the patient's right


@pytest.mark.parametrize("form", ["folder", "prefix", "member"])
def test_ct_head_raw_slices(shared_data: Path, form: str) -> None:
    folder = shared_data / "ct-head-quarter"
    path = {"folder": folder, "prefix": folder / "quarter", "member": folder / "quarter.1"}[form]
    opts = ReaderOptions(shape=(64, 64), dtype="uint16", spacing=(1.5, 3.2, 3.2))
    with open_scan(path, opts) as src:
        assert src.provenance.format == "raw-slices"
        assert src.shape == (93, 64, 64)
        assert src.geometry.spacing == (1.5, 3.2, 3.2)
        for k in (0, 1, 8, 9, 10, 92):  # plane 9 is quarter.10, not quarter.18
            expected = np.fromfile(folder / f"quarter.{k + 1}", dtype="<u2").reshape(64, 64)
            np.testing.assert_array_equal(src.read_plane(k), expected)
        if form == "folder":
            names = [Path(f["path"]).name for f in src.provenance.files]
            assert names[:3] == ["quarter.1", "quarter.2", "quarter.3"]
            assert len(names) == 93


# ------------------------------------------------------------------ raw


@pytest.mark.parametrize("order", ["little", "big"])
def test_raw_byte_order_and_header(tmp_path: Path, order: str) -> None:
    vol = volume()
    path = tmp_path / "vol.raw"
    path.write_bytes(b"H" * 100 + vol.astype(">u2" if order == "big" else "<u2").tobytes())
    opts = ReaderOptions(shape=vol.shape, dtype="uint16", byte_order=order, header_bytes=100)
    with open_raw(str(path), opts) as src:
        assert src.dtype == np.dtype("uint16")  # native order whatever the disk order
        np.testing.assert_array_equal(planes(src), vol)
        np.testing.assert_array_equal(src.read_plane(2), vol[2])  # random access
        assert src.geometry == Geometry(spacing=(1.0, 1.0, 1.0))
        assert any("1 mm" in n for n in src.provenance.notes)
        assert src.provenance.params["byte_order"] == order
        plane = src.read_plane(1)
        plane[:] = 0  # the caller owns the plane
        np.testing.assert_array_equal(src.read_plane(1), vol[1])


def test_raw_needs_shape_and_dtype(tmp_path: Path) -> None:
    path = tmp_path / "vol.raw"
    path.write_bytes(bytes(100))
    with pytest.raises(InputError, match="--shape"):
        open_raw(str(path), ReaderOptions(dtype="uint8"))
    with pytest.raises(InputError, match="--dtype"):
        open_raw(str(path), ReaderOptions(shape=(1, 10, 10)))
    with pytest.raises(ParameterError, match="not a numpy data type"):
        open_raw(str(path), ReaderOptions(shape=(1, 10, 10), dtype="uint77"))


def test_raw_truncated(tmp_path: Path) -> None:
    path = tmp_path / "short.raw"
    path.write_bytes(bytes(999))
    expected = r"short\.raw: truncated: expected 1000 bytes, file has 999"
    with pytest.raises(InputError, match=expected):
        open_raw(str(path), ReaderOptions(shape=(10, 10, 10), dtype="uint8"))


def test_raw_spacing_option(tmp_path: Path) -> None:
    path = tmp_path / "v.bin"
    volume((2, 3, 4), "float32").tofile(path)
    src = open_scan(path, ReaderOptions(shape=(2, 3, 4), dtype="float32",
                                          spacing=(2.5, 0.5, 0.5)))
    assert src.geometry.spacing == (2.5, 0.5, 0.5) and src.dtype == np.float32


def test_huge_declared_sizes_refused_before_allocating(tmp_path: Path) -> None:
    raw = tmp_path / "tiny.raw"
    raw.write_bytes(bytes(64))
    mhd = tmp_path / "huge.mhd"
    mhd.write_text("NDims = 3\nDimSize = 100000 100000 100000\nElementType = MET_USHORT\n"
                   "ElementDataFile = tiny.raw\n")
    npy = tmp_path / "huge.npy"
    with npy.open("wb") as f:
        np.lib.format.write_array_header_1_0(
            f, {"descr": "<u2", "fortran_order": False, "shape": (100000, 100000, 100000)})
    nii = tmp_path / "huge.nii"
    hdr = nib.Nifti2Header()  # NIfTI-1 dims stop at 32767
    hdr.set_data_dtype(np.uint16)
    hdr.set_data_shape((100000, 100000, 100000))
    nii.write_bytes(hdr.binaryblock + bytes(4))
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        for path, opts in [(raw, ReaderOptions(shape=(100000,) * 3, dtype="uint16")),
                           (mhd, ReaderOptions()), (npy, ReaderOptions()), (nii, ReaderOptions())]:
            with pytest.raises(InputError, match="declared") as err:
                open_scan(path, opts)
            assert path.name in str(err.value)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - t0 < 5
    assert peak < 50 << 20


# ------------------------------------------------------------------ raw slices


def _write_slices(folder: Path, vol: np.ndarray, numbers: list[int], name: str = "s.{}") -> None:
    folder.mkdir()
    for n, plane in zip(numbers, vol, strict=True):
        plane.astype("<u2").tofile(folder / name.format(n))


def test_raw_slices_missing_number(tmp_path: Path) -> None:
    vol = volume((6, 4, 4))
    _write_slices(tmp_path / "series", vol, [1, 2, 3, 4, 6, 7])
    with pytest.raises(InputError, match=r"missing slice 5 \(s\.5\); allow gaps \(--allow-gaps\)"):
        open_raw_slices(str(tmp_path / "series"), ReaderOptions(shape=(4, 4), dtype="uint16"))


def test_raw_slices_allow_gaps(tmp_path: Path) -> None:
    """With allow_gaps a missing number is accepted: planes are placed at their slice
    number × the slice spacing, and the z resampler interpolates across the gap."""
    from holostream.store.preprocess import PreprocessParams, build_pipeline

    vol = volume((6, 4, 4))
    _write_slices(tmp_path / "series", vol, [1, 2, 3, 4, 6, 7])
    opts = ReaderOptions(shape=(4, 4), dtype="uint16", allow_gaps=True, spacing=(2.0, 1, 1))
    with open_raw_slices(str(tmp_path / "series"), opts) as src:
        assert src.shape == (6, 4, 4)
        assert src.geometry.positions == (0.0, 2.0, 4.0, 6.0, 10.0, 12.0)
        assert any("s.4, s.6" in n and "accepted missing" in n for n in src.notes)
        assert src.provenance.params["missing"] == [5]
        out = build_pipeline(src, PreprocessParams(dtype="float32"), tmp_path)
        assert out.shape == (7, 4, 4) and out.geometry.positions is None
        got = np.stack([out.read_plane(k) for k in range(7)])
    ref = vol.astype(np.float32)
    np.testing.assert_array_equal(got[:4], ref[:4])
    np.testing.assert_allclose(got[4], (ref[3] + ref[4]) / 2)
    np.testing.assert_array_equal(got[5:], ref[4:])


def test_raw_slices_wrong_size_and_z_check(tmp_path: Path) -> None:
    vol = volume((3, 4, 4))
    folder = tmp_path / "series"
    _write_slices(folder, vol, [0, 1, 2], "img_{:03d}.raw")
    (folder / "notes.txt").write_text("ignored")
    opts = ReaderOptions(shape=(3, 4, 4), dtype="uint16")
    src = open_raw_slices(str(folder), opts)
    np.testing.assert_array_equal(planes(src), vol)
    with pytest.raises(InputError, match="asks for 5 planes"):
        open_raw_slices(str(folder), ReaderOptions(shape=(5, 4, 4), dtype="uint16"))
    with (folder / "img_001.raw").open("ab") as f:
        f.write(b"xx")
    with pytest.raises(InputError, match=r"img_001\.raw: wrong size: expected 32 bytes"):
        open_raw_slices(str(folder), opts)
    with pytest.raises(InputError, match="--shape Y,X"):
        open_raw_slices(str(folder), ReaderOptions(dtype="uint16"))


# ------------------------------------------------------------------ MetaImage


def _mhd(fields: dict[str, str]) -> str:
    return "".join(f"{k} = {v}\n" for k, v in fields.items())


def test_metaimage_zraw_big_endian_with_orientation(tmp_path: Path) -> None:
    vol = volume((6, 5, 4), "int16") - 500
    data = zlib.compress(vol.astype(">i2").tobytes(), 6)
    (tmp_path / "v.zraw").write_bytes(data)
    (tmp_path / "v.mhd").write_text(_mhd({
        "ObjectType": "Image", "NDims": "3", "DimSize": "4 5 6", "ElementType": "MET_SHORT",
        "BinaryDataByteOrderMSB": "True", "CompressedData": "True",
        "CompressedDataSize": str(len(data)), "ElementSpacing": "0.5 0.75 2",
        "Offset": "10 20 30", "TransformMatrix": "0 1 0 -1 0 0 0 0 1",
        "Modality": "MET_MOD_CT", "ElementDataFile": "v.zraw"}))
    with open_scan(tmp_path / "v.mhd") as src:
        assert src.shape == (6, 5, 4) and src.dtype == np.int16
        assert src.modality == "CT"
        assert src.geometry.spacing == (2.0, 0.75, 0.5)
        assert src.geometry.origin == (10.0, 20.0, 30.0)
        assert src.geometry.axes == ((0, 0, 1), (-1, 0, 0), (0, 1, 0))
        np.testing.assert_array_equal(planes(src), vol)
        np.testing.assert_array_equal(src.read_plane(1), vol[1])  # restarts the stream
        np.testing.assert_array_equal(src.read_plane(4), vol[4])  # skips ahead


def test_metaimage_mha_local_and_list(tmp_path: Path) -> None:
    vol = volume((3, 4, 5), "float32")
    head = _mhd({"NDims": "3", "DimSize": "5 4 3", "ElementType": "MET_FLOAT",
                 "ElementDataFile": "LOCAL"}).encode()
    (tmp_path / "v.mha").write_bytes(head + vol.astype("<f4").tobytes())
    src = open_metaimage(str(tmp_path / "v.mha"), ReaderOptions(spacing=(3, 2, 1)))
    np.testing.assert_array_equal(planes(src), vol)
    assert src.geometry.spacing == (3.0, 2.0, 1.0)
    assert [Path(f["path"]).name for f in src.provenance.files] == ["v.mha"]
    # compressed inline, HeaderSize = -1 for the uncompressed trailing form
    comp = zlib.compress(vol.tobytes())
    head = _mhd({"NDims": "3", "DimSize": "5 4 3", "ElementType": "MET_FLOAT",
                 "CompressedData": "True", "ElementDataFile": "LOCAL"}).encode()
    (tmp_path / "c.mha").write_bytes(head + comp)
    np.testing.assert_array_equal(planes(open_metaimage(str(tmp_path / "c.mha"),
                                                        ReaderOptions())), vol)
    (tmp_path / "t.raw").write_bytes(b"junk header" + vol.tobytes())
    (tmp_path / "t.mhd").write_text(_mhd({"NDims": "3", "DimSize": "5 4 3",
                                          "ElementType": "MET_FLOAT", "HeaderSize": "-1",
                                          "ElementDataFile": "t.raw"}))
    np.testing.assert_array_equal(planes(open_metaimage(str(tmp_path / "t.mhd"),
                                                        ReaderOptions())), vol)
    for k in range(3):
        vol[k].tofile(tmp_path / f"slice{k}.raw")
    (tmp_path / "l.mhd").write_text(_mhd({"NDims": "3", "DimSize": "5 4 3",
                                          "ElementType": "MET_FLOAT",
                                          "ElementDataFile": "LIST"}) +
                                    "slice0.raw\nslice1.raw\nslice2.raw\n")
    np.testing.assert_array_equal(planes(open_metaimage(str(tmp_path / "l.mhd"),
                                                        ReaderOptions())), vol)


def test_metaimage_bad_inputs(tmp_path: Path) -> None:
    vol = volume((4, 4, 4), "uint8")
    (tmp_path / "short.raw").write_bytes(vol.tobytes()[:-1])
    (tmp_path / "short.mhd").write_text(_mhd({"NDims": "3", "DimSize": "4 4 4",
                                              "ElementType": "MET_UCHAR",
                                              "ElementDataFile": "short.raw"}))
    with pytest.raises(InputError, match=r"short\.raw: truncated: expected 64 bytes"):
        open_metaimage(str(tmp_path / "short.mhd"), ReaderOptions())
    comp = zlib.compress(vol.tobytes())[:-12]
    (tmp_path / "cut.zraw").write_bytes(comp)
    (tmp_path / "cut.mhd").write_text(_mhd({"NDims": "3", "DimSize": "4 4 4",
                                            "ElementType": "MET_UCHAR",
                                            "CompressedData": "True",
                                            "ElementDataFile": "cut.zraw"}))
    src = open_metaimage(str(tmp_path / "cut.mhd"), ReaderOptions())
    with pytest.raises(InputError, match=r"cut\.zraw: truncated"):
        planes(src)
    (tmp_path / "rgb.mhd").write_text(_mhd({"NDims": "3", "DimSize": "4 4 4",
                                            "ElementNumberOfChannels": "3",
                                            "ElementType": "MET_UCHAR_ARRAY",
                                            "ElementDataFile": "short.raw"}))
    with pytest.raises(InputError, match="3 channels"):
        open_metaimage(str(tmp_path / "rgb.mhd"), ReaderOptions())
    (tmp_path / "gone.mhd").write_text(_mhd({"NDims": "3", "DimSize": "4 4 4",
                                             "ElementType": "MET_UCHAR",
                                             "ElementDataFile": "absent.raw"}))
    with pytest.raises(InputError, match="absent.raw"):
        open_metaimage(str(tmp_path / "gone.mhd"), ReaderOptions())


# ------------------------------------------------------------------ NIfTI


def _rotated_affine() -> np.ndarray:
    c, s = np.cos(0.3), np.sin(0.3)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    affine = np.eye(4)
    affine[:3, :3] = rot @ np.diag([0.8, 0.9, 2.5])
    affine[:3, 3] = [-40.0, 12.0, 7.5]
    return affine


def test_nifti_affine_to_lps(tmp_path: Path) -> None:
    data = volume((7, 6, 5), "int16")  # (i, j, k)
    affine = _rotated_affine()
    img = nib.Nifti1Image(data, affine)
    img.set_sform(affine, code=1)
    path = tmp_path / "rot.nii"
    nib.save(img, path)
    with open_scan(path) as src:
        assert src.shape == (5, 6, 7) and src.dtype == np.int16
        np.testing.assert_allclose(src.geometry.spacing, (2.5, 0.9, 0.8))
        np.testing.assert_array_equal(planes(src), data.transpose(2, 1, 0))
        z, y, x = (np.asarray(a) for a in src.geometry.axes)
        c, s = np.cos(0.3), np.sin(0.3)
        np.testing.assert_allclose(x, [-c, -s, 0], atol=1e-6)  # RAS (c, s, 0) → LPS
        np.testing.assert_allclose(y, [s, -c, 0], atol=1e-6)
        np.testing.assert_allclose(z, [0, 0, 1], atol=1e-6)
        np.testing.assert_allclose(src.geometry.origin, (40.0, -12.0, 7.5))
        # voxel (z=1, y=2, x=3) lies where the affine puts (i=3, j=2, k=1), in LPS
        g = src.geometry
        pos = np.asarray(g.origin) + sum(n * sp * np.asarray(a) for n, sp, a in
                                         zip((1, 2, 3), g.spacing, g.axes, strict=True))
        np.testing.assert_allclose(pos, RAS_TO_LPS @ (affine @ [3, 2, 1, 1])[:3], atol=1e-5)


def test_nifti_scaling_and_4d(tmp_path: Path) -> None:
    data = volume((4, 3, 2), "int16")
    img = nib.Nifti1Image(data[..., None], np.eye(4))
    img.header.set_slope_inter(0.5, -10)
    nib.save(img, tmp_path / "s.nii.gz")
    src = open_nifti(str(tmp_path / "s.nii.gz"), ReaderOptions())
    assert src.dtype == np.float32 and src.shape == (2, 3, 4)
    np.testing.assert_allclose(planes(src), data.transpose(2, 1, 0) * 0.5 - 10)
    nib.save(nib.Nifti1Image(np.zeros((4, 3, 2, 3), np.uint8), np.eye(4)), tmp_path / "t.nii")
    with pytest.raises(InputError, match="3-D volumes"):
        open_nifti(str(tmp_path / "t.nii"), ReaderOptions())
    nib.save(nib.Nifti2Image(data, np.eye(4)), tmp_path / "n2.nii")
    np.testing.assert_array_equal(planes(open_scan(tmp_path / "n2.nii")),
                                  data.transpose(2, 1, 0))


def test_nifti_truncated(tmp_path: Path) -> None:
    nib.save(nib.Nifti1Image(volume((32, 32, 32), "uint8"), np.eye(4)), tmp_path / "a.nii")
    blob = (tmp_path / "a.nii").read_bytes()
    (tmp_path / "cut.nii").write_bytes(blob[:-10])
    with pytest.raises(InputError, match=r"cut\.nii: truncated"):
        open_nifti(str(tmp_path / "cut.nii"), ReaderOptions())
    (tmp_path / "cut.nii.gz").write_bytes(gzip.compress(blob)[:-3000])
    src = open_nifti(str(tmp_path / "cut.nii.gz"), ReaderOptions())
    with pytest.raises(InputError, match=r"cut\.nii\.gz"):
        planes(src)


def test_nifti_gz_sequential_reads_are_linear(tmp_path: Path) -> None:
    """Reading every plane of a .nii.gz in order costs about one inflate of the file
    (as reading only the last plane does), not one inflate per plane."""
    rng = np.random.default_rng(1)
    data = rng.integers(0, 4, size=(128, 128, 256), dtype=np.uint8)  # 4 MiB, compressible
    path = tmp_path / "big.nii.gz"
    nib.save(nib.Nifti1Image(data, np.eye(4)), path)
    with open_nifti(str(path), ReaderOptions()) as src:
        t0 = time.perf_counter()
        np.testing.assert_array_equal(src.read_plane(255), data[:, :, 255].T)
        last = time.perf_counter() - t0
    with open_nifti(str(path), ReaderOptions()) as src:
        t0 = time.perf_counter()
        for k in range(src.shape[0]):
            src.read_plane(k)
        every = time.perf_counter() - t0
    # re-inflating from the start for each plane would cost about 128 x `last`
    assert every < 8 * last + 0.05, (every, last)


# ------------------------------------------------------------------ TIFF


def test_tiff_multipage_and_folder(tmp_path: Path) -> None:
    vol = volume((12, 5, 6))
    tifffile.imwrite(tmp_path / "stack.tif", vol, imagej=True, resolution=(2.0, 4.0),
                     metadata={"spacing": 3.0, "unit": "um", "axes": "ZYX"})
    with open_scan(tmp_path / "stack.tif") as src:
        assert src.provenance.format == "tiff"
        np.testing.assert_array_equal(planes(src), vol)
        np.testing.assert_allclose(src.geometry.spacing, (0.003, 0.00025, 0.0005))
    folder = tmp_path / "slices"
    folder.mkdir()
    for k, plane in enumerate(vol):
        tifffile.imwrite(folder / f"img{k}.tif", plane)  # img10 sorts after img9
    (folder / "readme.txt").write_text("not a slice")
    with open_scan(folder, ReaderOptions(spacing=(1, 2, 3))) as src:
        np.testing.assert_array_equal(planes(src), vol)
        assert src.geometry.spacing == (1.0, 2.0, 3.0)


def test_tiff_bad_inputs(tmp_path: Path) -> None:
    folder = tmp_path / "mixed"
    folder.mkdir()
    tifffile.imwrite(folder / "a1.tif", np.zeros((5, 6), np.uint8))
    tifffile.imwrite(folder / "a2.tif", np.zeros((5, 7), np.uint8))
    with pytest.raises(InputError, match=r"a2\.tif: slice 1 is 5x7 uint8, but a1\.tif is 5x6"):
        open_tiff(str(folder), ReaderOptions())
    tifffile.imwrite(tmp_path / "rgb.tif", np.zeros((4, 5, 6, 3), np.uint8), photometric="rgb")
    with pytest.raises(InputError, match="samples per pixel"):
        open_tiff(str(tmp_path / "rgb.tif"), ReaderOptions())
    with tifffile.TiffWriter(tmp_path / "pages.tif") as w:
        w.write(np.zeros((5, 6), np.uint16))
        w.write(np.zeros((5, 6), np.uint16))
        w.write(np.zeros((4, 6), np.uint16))
    with pytest.raises(InputError, match="page 2 is 4x6"):
        open_tiff(str(tmp_path / "pages.tif"), ReaderOptions())


def test_tiff_truncated_names_the_page(tmp_path: Path,
                                      caplog: pytest.LogCaptureFixture) -> None:
    vol = volume((10, 32, 32))
    tifffile.imwrite(tmp_path / "s.tif", vol, photometric="minisblack")
    blob = (tmp_path / "s.tif").read_bytes()
    (tmp_path / "cut.tif").write_bytes(blob[:len(blob) * 6 // 10])
    with pytest.raises(InputError, match=r"cut\.tif: truncated: page 1 cannot be read "
                                         r"\(1 page readable of the 10 its metadata"):
        open_tiff(str(tmp_path / "cut.tif"), ReaderOptions())
    # nothing of tifffile's own line reaches a handler above its logger
    assert not [r for r in caplog.records if r.name == "tifffile"]
    folder = tmp_path / "slices"
    folder.mkdir()
    for k in range(3):
        tifffile.imwrite(folder / f"z{k}.tif", vol[k], photometric="minisblack")
    (folder / "z2.tif").write_bytes((folder / "z2.tif").read_bytes()[:1000])
    with pytest.raises(InputError, match=r"z2\.tif: truncated: page 0 needs bytes up to"):
        open_tiff(str(folder), ReaderOptions())


def test_nifti_library_messages_are_notes(shared_data: Path, tmp_path: Path,
                                          capfd: pytest.CaptureFixture[str]) -> None:
    """nibabel fixes the MNI header's qfac and says so: a note (once), never stderr."""
    import logging

    logging.getLogger("nibabel.global").setLevel(logging.DEBUG)  # as verbose as it gets
    try:
        with open_scan(shared_data / "mni-avg152" / "avg152T1_RL_nifti.nii.gz") as src:
            src.read_plane(0)
            qfac = [n for n in src.provenance.notes if "qfac" in n]
    finally:
        logging.getLogger("nibabel.global").setLevel(logging.NOTSET)
    assert qfac == ["nibabel: pixdim[0] (qfac) should be 1 (default) or -1; setting qfac to 1"]
    assert "qfac" not in capfd.readouterr().err


# ------------------------------------------------------------------ HDF5


def test_hdf5_dataset_forms(tmp_path: Path) -> None:
    vol = volume((6, 5, 4), "float32")
    path = tmp_path / "scan.h5"
    with h5py.File(path, "w") as f:
        ds = f.create_dataset("grp/vol", data=vol, chunks=(3, 5, 4), compression="gzip")
        ds.attrs["element_size_um"] = [2000.0, 500.0, 250.0]
        f.create_dataset("meta/table", data=np.arange(10))
    with open_scan(f"{path}:/grp/vol") as src:
        assert src.provenance.format == "hdf5"
        np.testing.assert_array_equal(planes(src), vol)
        assert src.geometry.spacing == (2.0, 0.5, 0.25)
    for opts_path, opts in [(str(path), ReaderOptions(dataset="grp/vol")),
                            (str(path), ReaderOptions()),  # the only 3-D dataset
                            (f"{path}:/grp", ReaderOptions())]:
        with open_hdf5(opts_path, opts) as src:
            np.testing.assert_array_equal(src.read_plane(5), vol[5])
    with pytest.raises(InputError, match="no dataset '/nope'"):
        open_hdf5(f"{path}:/nope", ReaderOptions())


def test_hdf5_several_datasets(tmp_path: Path) -> None:
    path = tmp_path / "two.h5"
    with h5py.File(path, "w") as f:
        f["a"] = np.zeros((2, 3, 4), np.uint8)
        f["b/c"] = np.zeros((2, 3, 4), np.uint8)
        f["flat"] = np.zeros((3, 4), np.uint8)
    with pytest.raises(InputError, match=r"2 3-D datasets.*/a, /b/c"):
        open_scan(path)
    with open_scan(path, ReaderOptions(dataset="/b/c")) as src:
        assert src.shape == (2, 3, 4)
        assert any("1 mm" in n for n in src.provenance.notes)
    with pytest.raises(InputError, match="not a 3-D volume"):
        open_scan(f"{path}:/flat")


# ------------------------------------------------------------------ npy


def test_npy(tmp_path: Path) -> None:
    vol = volume((4, 3, 5), ">i4")
    np.save(tmp_path / "v.npy", vol)
    with open_scan(tmp_path / "v.npy") as src:
        assert src.dtype == np.dtype("int32") and src.dtype.isnative
        np.testing.assert_array_equal(planes(src), vol)
        src.read_plane(0)[:] = -1
        np.testing.assert_array_equal(src.read_plane(0), vol[0])
    np.save(tmp_path / "flat.npy", np.zeros((3, 4)))
    with pytest.raises(InputError, match="not a 3-D volume"):
        open_npy(str(tmp_path / "flat.npy"), ReaderOptions())
    blob = (tmp_path / "v.npy").read_bytes()
    (tmp_path / "cut.npy").write_bytes(blob[:-4])
    with pytest.raises(InputError, match=r"cut\.npy: truncated"):
        open_npy(str(tmp_path / "cut.npy"), ReaderOptions())


# ------------------------------------------------------------------ Zarr


@pytest.mark.parametrize("zarr_format", [2, 3])
def test_zarr_array(tmp_path: Path, zarr_format: int) -> None:
    vol = volume((7, 5, 6))
    path = tmp_path / "a.zarr"
    arr = zarr.create_array(store=str(path), shape=vol.shape, dtype=vol.dtype, chunks=(3, 5, 3),
                            zarr_format=zarr_format)
    arr[:] = vol
    with open_scan(path) as src:
        assert src.provenance.format == "zarr"
        np.testing.assert_array_equal(planes(src), vol)
        np.testing.assert_array_equal(src.read_plane(1), vol[1])
        files = src.provenance.files
        assert len(files) == 1 and files[0]["files"] > 1  # one digest over the array folder


def test_zarr_group_and_volume_store(tmp_path: Path) -> None:
    vol = volume((3, 4, 5), "float32")
    g = zarr.open_group(str(tmp_path / "g.zarr"), mode="w")
    g.create_array("x/one", shape=vol.shape, dtype=vol.dtype)[:] = vol
    g.create_array("x/two", shape=vol.shape, dtype=vol.dtype)[:] = vol * 2
    with pytest.raises(InputError, match=r"2 3-D arrays \(x/one, x/two\)"):
        open_zarr(str(tmp_path / "g.zarr"), ReaderOptions())
    src = open_zarr(str(tmp_path / "g.zarr"), ReaderOptions(dataset="x/two"))
    np.testing.assert_array_equal(planes(src), vol * 2)
    np.testing.assert_array_equal(planes(open_scan(f"{tmp_path / 'g.zarr'}:/x/one")), vol)

    store = zarr.open_group(str(tmp_path / "vol.zarr"), mode="w", zarr_format=3)
    store.create_array("data", shape=vol.shape, dtype=vol.dtype, chunks=(1, 4, 5))[:] = vol
    store.create_array("opacity", shape=vol.shape, dtype="float32")
    geom = Geometry(spacing=(2.0, 0.5, 0.25), origin=(1.0, 2.0, 3.0),
                    axes=((0, 0, 1), (0, 1, 0), (1, 0, 0)))
    store.attrs.update({**geom.to_attrs(), "modality": "MR"})
    with open_scan(tmp_path / "vol.zarr") as src:
        assert src.geometry == geom and src.modality == "MR"
        np.testing.assert_array_equal(planes(src), vol)


# ------------------------------------------------------------------ not images


def test_non_image_files_give_input_errors(tmp_path: Path) -> None:
    text = tmp_path / "notes.nii"
    text.write_text("this is not a NIfTI file\n" * 10)
    with pytest.raises(InputError, match=r"notes\.nii: .*NIfTI"):
        open_scan(text)
    with pytest.raises(InputError, match=r"notes\.nii: not a readable NIfTI"):
        open_nifti(str(text), ReaderOptions())
    png = tmp_path / "photo.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))
    with pytest.raises(InputError, match=r"photo\.png: not a recognised image .*PNG"):
        open_scan(png)
    bad_mhd = tmp_path / "x.mha"
    bad_mhd.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(64))
    with pytest.raises(InputError, match=r"x\.mha"):
        open_scan(bad_mhd)
    with pytest.raises(InputError, match="not a MetaImage header"):
        open_metaimage(str(bad_mhd), ReaderOptions())


# ------------------------------------------------------------------ streaming


STREAM_SHAPE = (32, 512, 512)  # 16 MiB of uint16; a plane is 512 KiB


@pytest.fixture(scope="module")
def stream_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[str, ReaderOptions]]:
    """One 16 MiB volume written in every format."""
    d = tmp_path_factory.mktemp("stream")
    rng = np.random.default_rng(3)
    vol = rng.integers(0, 16, size=STREAM_SHAPE, dtype=np.uint16)
    vol.tofile(d / "v.raw")
    (d / "v.zraw").write_bytes(zlib.compress(vol.tobytes(), 1))
    (d / "v.mhd").write_text(_mhd({"NDims": "3", "DimSize": "512 512 32",
                                   "ElementType": "MET_USHORT", "CompressedData": "True",
                                   "ElementDataFile": "v.zraw"}))
    nib.save(nib.Nifti1Image(vol.transpose(2, 1, 0), np.eye(4)), d / "v.nii.gz")
    tifffile.imwrite(d / "v.tif", vol, photometric="minisblack")
    with h5py.File(d / "v.h5", "w") as f:
        f.create_dataset("v", data=vol, chunks=(1, 512, 512), compression="gzip",
                         compression_opts=1)
    np.save(d / "v.npy", vol)
    zarr.create_array(store=str(d / "v.zarr"), shape=vol.shape, dtype=vol.dtype,
                      chunks=(1, 512, 512))[:] = vol
    raw_opts = ReaderOptions(shape=STREAM_SHAPE, dtype="uint16")
    return {"raw": (str(d / "v.raw"), raw_opts), "metaimage-zlib": (str(d / "v.mhd"),
                                                                     ReaderOptions()),
            "nifti-gz": (str(d / "v.nii.gz"), ReaderOptions()),
            "tiff": (str(d / "v.tif"), ReaderOptions()), "hdf5": (str(d / "v.h5"), ReaderOptions()),
            "npy": (str(d / "v.npy"), ReaderOptions()), "zarr": (str(d / "v.zarr"),
                                                                 ReaderOptions())}


@pytest.mark.parametrize("fmt", ["raw", "metaimage-zlib", "nifti-gz", "tiff", "hdf5", "npy",
                                 "zarr"])
def test_readers_stream_plane_by_plane(stream_files: dict, fmt: str) -> None:
    """Reading every plane keeps a few planes in memory, never the 16 MiB volume."""
    path, opts = stream_files[fmt]
    src = open_scan(path, opts)
    tracemalloc.start()
    try:
        total = 0
        for k in range(src.shape[0]):
            total += int(src.read_plane(k)[::97, ::89].sum())
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
        src.close()
    assert total > 0
    assert peak < 6 * src.plane_nbytes, f"{fmt}: peak {peak / 2**20:.1f} MiB"


def test_spacing_option_overrides_the_file(shared_data: Path) -> None:
    nii = shared_data / "mni-avg152" / "avg152T1_RL_nifti.nii.gz"
    with open_scan(nii, ReaderOptions(spacing=(1.0, 1.5, 2.5))) as src:
        assert src.geometry.spacing == (1.0, 1.5, 2.5)
        assert src.geometry.axes is not None  # orientation is kept
        assert any("overrides" in n for n in src.provenance.notes)
        with pytest.raises(IndexError):
            src.read_plane(91)


def test_spacing_messages_name_input_spacing(tmp_path: Path, shared_data: Path) -> None:
    """A reader's spacing is --input-spacing (--spacing is the resampling target)."""
    path = tmp_path / "v.raw"
    volume((2, 3, 4), "uint8").tofile(path)
    with open_scan(path, ReaderOptions(shape=(2, 3, 4), dtype="uint8")) as src:
        note = next(n for n in src.notes if "assumed 1 mm" in n)
        assert "--input-spacing" in note and "--spacing)" not in note
    bad = (1.0, -2.0, 1.0)
    with pytest.raises(ParameterError,
                       match=r"^--input-spacing 1,-2,1 must be three positive numbers"):
        open_scan(path, ReaderOptions(shape=(2, 3, 4), dtype="uint8", spacing=bad))
    with pytest.raises(ParameterError, match=r"^--input-spacing 1,-2,1 must be three positive"):
        open_scan(shared_data / "dicom-pacsman", ReaderOptions(spacing=bad))
