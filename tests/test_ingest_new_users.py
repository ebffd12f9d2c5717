"""What new users hit on real files (issue 13, ingest items): each test builds its own
input, as the other software writes it where there is such software (nibabel writes
ANALYZE and NIfTI, pydicom builds DICOM datasets)."""

from __future__ import annotations

import subprocess
import sys
import zlib
from pathlib import Path

import nibabel as nib
import numpy as np
import pydicom
import pytest
import zarr
from clitools import run_cli
from dicomtools import new_dataset
from pydicom.encaps import encapsulate
from pydicom.uid import (
    CTImageStorage,
    ExplicitVRLittleEndian,
    JPEGExtended12Bit,
    RTDoseStorage,
)

from holostream.errors import InputError
from holostream.store.readers import open_scan


def run_subprocess(*args: object) -> subprocess.CompletedProcess[str]:
    """``python -m holostream.cli ARGS`` in a child process: what a user's terminal shows."""
    return subprocess.run([sys.executable, "-m", "holostream.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


def one_error_line(proc: subprocess.CompletedProcess[str], *needles: str) -> str:
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("holostream: error: "), lines[0]
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def store_data(store: Path) -> np.ndarray:
    return np.asarray(zarr.open_group(store, mode="r")["data"][:])


def volume(shape: tuple[int, int, int], dtype: str = "int16", seed: int = 3) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 3000, shape).astype(dtype)


def _mhd(fields: dict[str, str]) -> str:
    return "".join(f"{k} = {v}\n" for k, v in fields.items())


# ------------------------------------------------------------------ 1. CompressedDataSize


def _zlib_mha(path: Path, vol: np.ndarray, declared: int | None, payload: bytes | None = None
              ) -> bytes:
    data = payload if payload is not None else zlib.compress(vol.tobytes(), 6)
    fields = {"ObjectType": "Image", "NDims": "3",
              "DimSize": " ".join(map(str, vol.shape[::-1])), "ElementType": "MET_SHORT",
              "BinaryDataByteOrderMSB": "False", "CompressedData": "True"}
    if declared is not None:
        fields["CompressedDataSize"] = str(declared)
    fields["ElementDataFile"] = "LOCAL"
    path.write_bytes(_mhd(fields).encode() + data)
    return data


def test_compressed_data_size_is_a_hint(tmp_path: Path) -> None:
    """VTK's own example data declare fewer compressed bytes than the stream holds
    (260020 of 262087): the stream is inflated to its end, not cut at the header's count."""
    vol = volume((80, 64, 64))  # random: the stream is ~ as long as the data, many blocks
    data = zlib.compress(vol.tobytes(), 6)
    assert len(data) > 2 * (1 << 18)  # more than the reader's block of compressed bytes
    for declared in (len(data) - 2067, len(data) + 5000, len(data)):
        path = tmp_path / f"v{declared}.mha"
        _zlib_mha(path, vol, declared, data)
        with open_scan(path) as src:
            got = np.stack([src.read_plane(k) for k in range(src.shape[0])])
        np.testing.assert_array_equal(got, vol)


def test_compressed_failures_say_which(tmp_path: Path) -> None:
    vol = volume((6, 32, 32))
    # the stream is complete but holds fewer voxels than DimSize says
    short = zlib.compress(vol[:5].tobytes())
    _zlib_mha(tmp_path / "short.mha", vol, len(short), short)
    with open_scan(tmp_path / "short.mha") as src, pytest.raises(
            InputError, match=r"short\.mha: the zlib stream ends complete after "
                              r"10240 of the 12288 bytes .* plane 5"):
        [src.read_plane(k) for k in range(6)]
    # the file ends inside the stream
    cut = zlib.compress(vol.tobytes())[:-300]
    _zlib_mha(tmp_path / "cut.mha", vol, len(cut) + 300, cut)
    with open_scan(tmp_path / "cut.mha") as src, pytest.raises(
            InputError, match=r"cut\.mha: truncated: the file ends inside the "
                              r"zlib stream, after \d+ of 12288 bytes"):
        [src.read_plane(k) for k in range(6)]


# ------------------------------------------------------------------ 2. ANALYZE 7.5


def test_analyze_pair_read_as_nibabel_reads_it(tmp_path: Path) -> None:
    vol = np.random.default_rng(1).integers(-1000, 3000, (12, 10, 8)).astype(np.int16)
    nib.save(nib.AnalyzeImage(vol, np.diag([0.9, 1.1, 2.5, 1.0])), tmp_path / "scan.hdr")
    assert not (tmp_path / "scan.mat").exists()  # nibabel names it, but there is none
    expect = np.asarray(nib.load(tmp_path / "scan.hdr").dataobj).transpose(2, 1, 0)
    for given in ("scan.hdr", "scan.img"):
        out = tmp_path / f"{given}.zarr"
        proc = run_subprocess("ingest", tmp_path / given, "-o", out)
        assert proc.returncode == 0, proc.stderr
        assert "Traceback" not in proc.stderr
        np.testing.assert_array_equal(store_data(out), expect)
        attrs = dict(zarr.open_group(out, mode="r").attrs)
        assert attrs["spacing"] == pytest.approx([2.5, 1.1, 0.9])
        names = sorted(Path(f["path"]).name for f in attrs["provenance"]["files"])
        assert names == ["scan.hdr", "scan.img"]


def test_spm_analyze_with_mat_sidecar_hashes_it(tmp_path: Path) -> None:
    vol = np.arange(6 * 7 * 8, dtype=np.int16).reshape(8, 7, 6)
    c, s = np.cos(0.3), np.sin(0.3)
    affine = np.array([[2 * c, -2 * s, 0, 5], [2 * s, 2 * c, 0, 6], [0, 0, 3, 7], [0, 0, 0, 1]])
    nib.save(nib.Spm99AnalyzeImage(vol, affine), tmp_path / "spm.img")
    assert (tmp_path / "spm.mat").is_file()  # the rotation needs the SPM sidecar
    with open_scan(tmp_path / "spm.hdr") as src:
        names = sorted(Path(f["path"]).name for f in src.provenance.files)
        assert names == ["spm.hdr", "spm.img", "spm.mat"]
        got = np.stack([src.read_plane(k) for k in range(src.shape[0])])
    np.testing.assert_array_equal(got, vol.transpose(2, 1, 0))


# ------------------------------------------------------------------ 5. bad spacing


@pytest.mark.parametrize("bad", [float("nan"), 0.0, -1.5])
def test_bad_header_spacing_refused_naming_the_field(tmp_path: Path, bad: float) -> None:
    vol = volume((4, 5, 6), "uint8")
    (tmp_path / "v.raw").write_bytes(vol.tobytes())
    (tmp_path / "v.mhd").write_text(_mhd({
        "NDims": "3", "DimSize": "6 5 4", "ElementType": "MET_UCHAR",
        "ElementSpacing": f"1 {bad} 2", "ElementDataFile": "v.raw"}))
    out = tmp_path / "out"
    out.mkdir()
    proc = run_subprocess("ingest", tmp_path / "v.mhd", "-o", out / "m.zarr")
    one_error_line(proc, "v.mhd", "ElementSpacing", "--input-spacing")
    assert list(out.iterdir()) == []
    # the user's spacing is the way through
    proc = run_subprocess("ingest", tmp_path / "v.mhd", "-o", out / "m.zarr",
                          "--input-spacing", "2,1,1")
    assert proc.returncode == 0, proc.stderr

    # NIfTI: nibabel would quietly set a zero to 1 mm and a negative to its absolute value
    img = nib.Nifti1Image(vol.transpose(2, 1, 0), np.eye(4))
    nib.save(img, tmp_path / "v.nii")
    raw = bytearray((tmp_path / "v.nii").read_bytes())
    raw[80:84] = np.float32(bad).tobytes()  # pixdim[2], bytes 76 + 4 * 1
    (tmp_path / "v.nii").write_bytes(bytes(raw))
    proc = run_subprocess("ingest", tmp_path / "v.nii", "-o", out / "n.zarr")
    one_error_line(proc, "v.nii", "pixdim[1..3]", "--input-spacing")
    assert [p.name for p in out.iterdir()] == ["m.zarr"]


# ------------------------------------------------------------------ 8. second pass line


@pytest.mark.parametrize("dtype", ["float32", "int32"])
def test_second_pass_reports_its_planes(tmp_path: Path, dtype: str,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    np.save(tmp_path / "v.npy", volume((23, 16, 16), dtype))
    rc, _, err = run_cli(capsys, "ingest", tmp_path / "v.npy", "-o", tmp_path / "v.zarr")
    assert rc == 0, err
    assert "0 planes" not in err
    assert "histogram of v.zarr: 23 planes" in err


# ------------------------------------------------------------------ DICOM builders


def dicom_dataset(sop_class: str, transfer_syntax: str, modality: str) -> pydicom.Dataset:
    """A minimal valid DICOM dataset (pydicom writes it), without pixel data."""
    ds = new_dataset(sop_class, transfer_syntax)
    ds.SeriesInstanceUID = "1.2.826.0.1.3680043.8.498.77"
    ds.Modality = modality
    ds.ImageOrientationPatient = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    ds.PixelSpacing = [2.0, 2.5]
    return ds


# ------------------------------------------------------------------ 4. library output


def _bad_jpeg12(folder: Path) -> None:
    """A 12-bit lossy JPEG series whose frames no installed plugin can decode: pydicom
    logs each plugin's traceback before it raises."""
    folder.mkdir()
    for i in range(2):
        ds = dicom_dataset(CTImageStorage, JPEGExtended12Bit, "CT")
        ds.ImagePositionPatient = [0.0, 0.0, float(i)]
        ds.Rows = ds.Columns = 64
        ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 12, 11, 0
        ds.PixelData = encapsulate([b"\xff\xd8\xff\xc1" + bytes(400)])
        ds["PixelData"].VR = "OB"
        ds.save_as(folder / f"{i}.dcm", enforce_file_format=True)


def test_library_tracebacks_go_to_the_log(tmp_path: Path) -> None:
    _bad_jpeg12(tmp_path / "jpeg12")
    (tmp_path / "out").mkdir()
    proc = run_subprocess("ingest", tmp_path / "jpeg12", "-o", tmp_path / "out" / "j.zarr")
    one_error_line(proc, "0.dcm", "cannot decode pixel data", "JPEG Extended")
    assert list((tmp_path / "out").iterdir()) == []
    # the log (-v) has what the libraries said
    proc = run_subprocess("-v", "ingest", tmp_path / "jpeg12", "-o",
                          tmp_path / "out" / "j.zarr")
    assert proc.returncode == 2
    assert "pydicom (0.dcm)" in proc.stderr and "Traceback" not in proc.stderr


def test_header_warnings_go_to_the_log(tmp_path: Path) -> None:
    """A header pydicom warns about (a value too long for its VR) but holostream reads:
    exit 0, no library line on the terminal, the warning in the log (-v)."""
    folder = tmp_path / "warned"
    folder.mkdir()
    for i in range(3):
        ds = dicom_dataset(CTImageStorage, ExplicitVRLittleEndian, "CT")
        ds.ImagePositionPatient = [0.0, 0.0, 2.0 * i]
        ds.set_pixel_data(np.full((16, 16), i, np.uint16), "MONOCHROME2", 16)
        # SeriesDescription longer than LO's 64 characters: pydicom warns when it reads it
        ds.add(pydicom.DataElement(0x0008103E, "LO", "x" * 80,
                                   validation_mode=pydicom.config.IGNORE))
        ds.save_as(folder / f"{i}.dcm", enforce_file_format=True)
    proc = run_subprocess("ingest", folder, "-o", tmp_path / "w.zarr")
    assert proc.returncode == 0, proc.stderr
    assert "exceeds the maximum length" not in proc.stderr
    assert proc.stderr.strip().splitlines() == ["writing w.zarr: 3 planes in "
                                                + proc.stderr.split(" in ")[1].strip()]
    proc = run_subprocess("-q", "-v", "ingest", folder, "-o", tmp_path / "v.zarr")
    assert proc.returncode == 0, proc.stderr
    assert "pydicom (0.dcm): The value length (80) exceeds the maximum length" in proc.stderr
    proc = run_subprocess("-q", "ingest", folder, "-o", tmp_path / "q.zarr")
    assert proc.stderr == ""


# ------------------------------------------------------------------ 7. RT dose


def _rt_dose(path: Path, offsets: list[float], z0: float = -40.0) -> np.ndarray:
    frames = np.random.default_rng(5).integers(0, 60000, (len(offsets), 12, 10)
                                               ).astype(np.uint32)
    ds = dicom_dataset(RTDoseStorage, ExplicitVRLittleEndian, "RTDOSE")
    ds.ImagePositionPatient = [-12.0, -20.0, z0]
    ds.NumberOfFrames, ds.Rows, ds.Columns = frames.shape
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 32, 32, 31, 0
    ds.PixelData = frames.astype("<u4").tobytes()
    ds["PixelData"].VR = "OW"
    ds.FrameIncrementPointer = 0x3004000C
    ds.GridFrameOffsetVector = offsets
    ds.DoseUnits, ds.DoseType, ds.DoseSummationType = "GY", "PHYSICAL", "PLAN"
    ds.DoseGridScaling = 2.5e-5
    ds.save_as(path, enforce_file_format=True)
    return frames


def test_rt_dose_positions_from_grid_frame_offsets(tmp_path: Path) -> None:
    (tmp_path / "rel").mkdir()
    frames = _rt_dose(tmp_path / "rel" / "dose.dcm", [0.0, 3.0, 6.0, 9.0, 12.0])
    with open_scan(tmp_path / "rel" / "dose.dcm") as src:
        assert src.shape == (5, 12, 10)
        assert src.geometry.spacing == (3.0, 2.0, 2.5)
        assert src.geometry.origin == (-12.0, -20.0, -40.0)
        assert src.units == "Gy" and src.modality == "RTDOSE"
        got = np.stack([src.read_plane(k) for k in range(5)])
    np.testing.assert_allclose(got, frames * 2.5e-5, rtol=1e-6)
    # the absolute form (axial only): each offset is the frame's z; here in reverse order
    (tmp_path / "abs").mkdir()
    frames = _rt_dose(tmp_path / "abs" / "dose.dcm", [-40.0, -44.0, -48.0], z0=-40.0)
    with open_scan(tmp_path / "abs" / "dose.dcm") as src:
        assert src.geometry.spacing[0] == 4.0 and src.geometry.origin[2] == -48.0
        np.testing.assert_allclose(src.read_plane(0), frames[2] * 2.5e-5, rtol=1e-6)
    # neither form: said in one line
    _rt_dose(tmp_path / "odd.dcm", [5.0, 8.0, 11.0])
    with pytest.raises(InputError, match=r"odd\.dcm: GridFrameOffsetVector starts at 5"):
        open_scan(tmp_path / "odd.dcm")


def test_bad_spacing_attribute_of_hdf5_and_zarr(tmp_path: Path) -> None:
    """The same rule for formats whose spacing is an attribute: named, then refused."""
    import h5py

    with h5py.File(tmp_path / "v.h5", "w") as f:
        f.create_dataset("scan", data=volume((4, 5, 6), "uint8")).attrs["spacing"] = \
            [2.0, 0.0, 1.0]
    proc = run_subprocess("ingest", f"{tmp_path / 'v.h5'}:/scan", "-o", tmp_path / "h.zarr")
    one_error_line(proc, "v.h5:/scan", "attribute 'spacing' (2 0 1)", "--input-spacing")
    z = zarr.open_array(tmp_path / "a.zarr", mode="w", shape=(4, 5, 6), dtype="uint8")
    z[:] = volume((4, 5, 6), "uint8")
    z.attrs["spacing"] = [1.0, -1.0, 1.0]
    proc = run_subprocess("ingest", tmp_path / "a.zarr", "-o", tmp_path / "z.zarr")
    one_error_line(proc, "a.zarr", "spacing (1 -1 1)", "--input-spacing")
