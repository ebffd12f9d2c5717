"""Format detection from paths, names and first bytes."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import nibabel as nib
import numpy as np
import pytest
import tifffile
import zarr

from holostream.errors import InputError
from holostream.store.readers import detect_format


def test_real_data(shared_data: Path) -> None:
    ct = shared_data / "ct-head-quarter"
    assert detect_format(str(ct)) == "raw-slices"
    assert detect_format(str(ct / "quarter")) == "raw-slices"
    assert detect_format(str(ct / "quarter.1")) == "raw-slices"
    assert detect_format(str(shared_data / "mr-head" / "HeadMRVolume.mhd")) == "metaimage"
    nii = shared_data / "mni-avg152" / "avg152T1_RL_nifti.nii.gz"
    assert detect_format(str(nii)) == "nifti"
    assert detect_format(str(shared_data / "dicom-pacsman")) == "dicom"
    assert detect_format(str(shared_data / "dicom-mr-scout" / "1-1.dcm")) == "dicom"


def test_generated_files(tmp_path: Path) -> None:
    vol = np.zeros((3, 4, 5), np.uint8)
    nib.save(nib.Nifti1Image(vol, np.eye(4)), tmp_path / "a.nii")
    nib.save(nib.Nifti1Image(vol, np.eye(4)), tmp_path / "b.nii.gz")
    nib.save(nib.Nifti1Pair(vol, np.eye(4)), tmp_path / "pair.img")
    (tmp_path / "b.nii.gz").rename(tmp_path / "b_no_extension")
    tifffile.imwrite(tmp_path / "s.tif", vol, photometric="minisblack")
    np.save(tmp_path / "v.npy", vol)
    with h5py.File(tmp_path / "v.h5", "w") as f:
        f["x"] = vol
    zarr.create_array(store=str(tmp_path / "z"), shape=vol.shape, dtype=vol.dtype)
    (tmp_path / "v.raw").write_bytes(vol.tobytes())
    (tmp_path / "m.mha").write_text("NDims = 3\nDimSize = 5 4 3\nElementType = MET_UCHAR\n"
                                    "ElementDataFile = LOCAL\n")
    folder = tmp_path / "tifs"
    folder.mkdir()
    tifffile.imwrite(folder / "s1.tif", vol[0])
    dicom = tmp_path / "dicomdir"
    dicom.mkdir()
    (dicom / "IM0001").write_bytes(bytes(128) + b"DICM" + bytes(64))
    expected = {
        "a.nii": "nifti", "b_no_extension": "nifti", "pair.img": "nifti", "pair.hdr": "nifti",
        "s.tif": "tiff", "v.npy": "npy", "v.h5": "hdf5", "v.h5:/x": "hdf5", "z": "zarr",
        "v.raw": "raw", "m.mha": "metaimage", "tifs": "tiff", "dicomdir": "dicom",
        "dicomdir/IM0001": "dicom",
    }
    for name, fmt in expected.items():
        assert detect_format(str(tmp_path / name)) == fmt, name


def test_hdf5_without_extension_is_sniffed(tmp_path: Path) -> None:
    with h5py.File(tmp_path / "scan", "w") as f:
        f["x"] = np.zeros((2, 2, 2))
    assert detect_format(str(tmp_path / "scan")) == "hdf5"


@pytest.mark.parametrize(("name", "content", "message"), [
    ("notes.nii", b"just some text\n", r"notes\.nii: has a NIfTI file name but is a text file"),
    ("scan.nii.gz", b"not gzip at all", r"scan\.nii\.gz: has a NIfTI file name"),
    ("photo.png", b"\x89PNG\r\n\x1a\n" + bytes(40), r"photo\.png: not a recognised .*a PNG image"),
    ("photo.jpg", b"\xff\xd8\xff\xe0" + bytes(40), r"not a recognised .*JPEG"),
    ("fake.tif", b"hello", r"fake\.tif: has a TIFF file name"),
    ("fake.h5", b"hello", r"fake\.h5: has a HDF5 file name"),
    ("fake.npy", bytes(10), r"fake\.npy: has a NumPy file name"),
    ("readme", b"text\n", r"readme: not a recognised image file or folder: .*formats: dicom"),
    ("empty.nii", b"", r"empty\.nii: has a NIfTI file name but is an empty file"),
])
def test_not_images(tmp_path: Path, name: str, content: bytes, message: str) -> None:
    (tmp_path / name).write_bytes(content)
    with pytest.raises(InputError, match=message):
        detect_format(str(tmp_path / name))


def test_missing_and_empty(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file or folder"):
        detect_format(str(tmp_path / "absent.nii"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="not a recognised image file or folder"):
        detect_format(str(tmp_path / "empty"))


def test_dicom_in_subfolders(shared_data: Path, tmp_path: Path) -> None:
    deep = tmp_path / "nest" / "a" / "b"
    deep.mkdir(parents=True)
    (tmp_path / "nest" / "README.txt").write_text("scan export\n")
    with pytest.raises(InputError, match="not a recognised image file or folder"):
        detect_format(str(tmp_path / "nest"))
    shutil.copy(shared_data / "dicom-pacsman" / "slice3.dcm", deep)
    assert detect_format(str(tmp_path / "nest")) == "dicom"
    hidden = tmp_path / "h" / ".cache"
    hidden.mkdir(parents=True)
    shutil.copy(shared_data / "dicom-pacsman" / "slice3.dcm", hidden)
    with pytest.raises(InputError, match="not a recognised image file or folder"):
        detect_format(str(tmp_path / "h"))


def test_repeated_slice_numbers_are_named(tmp_path: Path) -> None:
    for name in ("quarter.1", "quarter.01", "quarter.2", "quarter.3", "quarter.003"):
        (tmp_path / name).write_bytes(bytes(16))
    want = (r"numbered slice files quarter\.N: slice numbers repeat .*: "
            r"1 \(quarter\.01, quarter\.1\); 3 \(quarter\.003, quarter\.3\)$")
    for path in (tmp_path, tmp_path / "quarter"):
        with pytest.raises(InputError, match=want) as err:
            detect_format(str(path))
        assert "no DICOM" not in str(err.value) and "\n" not in str(err.value)
