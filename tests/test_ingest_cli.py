"""End to end: ``holostream ingest`` and ``holostream info`` on every real scan in
../shared/data, resampling against scipy, reorientation, the TOML config, the README's
example, and every bad-input case through the command line.

Most runs call :func:`holostream.cli.main` in-process (stdout and stderr captured, the
``holostream`` log routed to stderr as the command line does); the README example and
two bad inputs run ``python -m holostream.cli`` in a real subprocess.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import nibabel as nib
import numpy as np
import pydicom
import pytest
import tifffile
import zarr
from scipy.ndimage import map_coordinates

from holostream.cli import main

ROOT = Path(__file__).resolve().parent.parent
CT_ARGS = ["--shape", "64,64", "--dtype", "uint16", "--input-spacing", "1.5,3.2,3.2"]


# ------------------------------------------------------------------ helpers


def run_cli(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str, str]:
    """``holostream ARGS`` in-process: ``(exit code, stdout, stderr)``."""
    capsys.readouterr()
    log = logging.getLogger("holostream")
    handler = logging.StreamHandler(sys.stderr)
    old_level = log.level
    log.setLevel(logging.WARNING if "-q" in args else logging.INFO)
    log.addHandler(handler)
    try:
        rc = main([str(a) for a in args])
    except SystemExit as exc:  # argparse
        rc = int(exc.code or 0)
    finally:
        log.removeHandler(handler)
        log.setLevel(old_level)
    out, err = capsys.readouterr()
    return rc, out, err


def run_subprocess(*args: object, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """``python -m holostream.cli ARGS`` in a child process."""
    return subprocess.run([sys.executable, "-m", "holostream.cli", *map(str, args)],
                          cwd=cwd, capture_output=True, text=True, timeout=300)


def info_json(capsys: pytest.CaptureFixture[str], store: Path) -> dict:
    rc, out, err = run_cli(capsys, "info", "--json", store)
    assert rc == 0, err
    return json.loads(out)


def store_data(store: Path) -> np.ndarray:
    """The ``data`` array of a store, read with zarr alone."""
    return np.asarray(zarr.open_group(store, mode="r")["data"][:])


def store_attrs(store: Path) -> dict:
    return dict(zarr.open_group(store, mode="r").attrs)


def listing(folder: Path) -> list[str]:
    """Every name in ``folder``, hidden ones included."""
    return sorted(p.name for p in folder.iterdir())


def assert_refused(rc: int, err: str, out_dir: Path, *needles: str,
                   left: tuple[str, ...] = ()) -> str:
    """Exit code 2, one ``holostream: error:`` line holding every needle, no traceback,
    and nothing in ``out_dir`` but ``left``. Returns the line."""
    assert rc == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith("holostream: error: "), line
    for needle in needles:
        assert needle in line, f"{needle!r} not in {line!r}"
    assert listing(out_dir) == sorted(left)
    return line


@pytest.fixture
def dirs(tmp_path: Path) -> tuple[Path, Path]:
    """An input folder and an empty output folder."""
    (tmp_path / "in").mkdir()
    (tmp_path / "out").mkdir()
    return tmp_path / "in", tmp_path / "out"


def copy_pacsman(shared: Path, dst: Path, numbers: list[int] | range) -> Path:
    dst.mkdir(parents=True)
    for k in numbers:
        shutil.copy(shared / "dicom-pacsman" / f"slice{k}.dcm", dst)
    return dst


def ct_volume(shared: Path) -> np.ndarray:
    folder = shared / "ct-head-quarter"
    return np.stack([np.fromfile(folder / f"quarter.{n}", "<u2").reshape(64, 64)
                     for n in range(1, 94)])


def dicom_pixels(path: Path) -> np.ndarray:
    return pydicom.dcmread(path).pixel_array


# ------------------------------------------------------------------ every real scan


def _ct(shared: Path) -> dict:
    return dict(src=shared / "ct-head-quarter", args=CT_ARGS, shape=[93, 64, 64],
                dtype="uint16", spacing=[1.5, 3.2, 3.2], orientation=None, axes=None,
                origin=[0.0, 0.0, 0.0], modality=None, data=ct_volume(shared))


def _mr(shared: Path) -> dict:
    raw = shared / "mr-head" / "HeadMRVolume.raw"
    return dict(src=shared / "mr-head" / "HeadMRVolume.mhd", args=[], shape=[42, 62, 48],
                dtype="uint8", spacing=[4.0, 4.0, 4.0], orientation=None, axes=None,
                origin=[0.0, 0.0, 0.0], modality=None,
                data=np.fromfile(raw, np.uint8).reshape(42, 62, 48))


def _mni(shared: Path) -> dict:
    path = shared / "mni-avg152" / "avg152T1_RL_nifti.nii.gz"
    img = nib.load(path)
    lps = np.diag([-1.0, -1.0, 1.0]) @ img.affine[:3, :3]
    axes = {a: list(lps[:, c] / np.linalg.norm(lps[:, c]))
            for a, c in zip("zyx", (2, 1, 0), strict=True)}
    origin = list(np.diag([-1.0, -1.0, 1.0]) @ img.affine[:3, 3])
    return dict(src=path, args=[], shape=[91, 109, 91], dtype="uint8",
                spacing=[2.0, 2.0, 2.0], orientation="SAR", axes=axes, origin=origin,
                modality=None, data=np.asarray(img.dataobj).transpose(2, 1, 0))


def _pacsman(shared: Path) -> dict:
    folder = shared / "dicom-pacsman"
    # positions 0 … 127 mm along z: slice k is at k mm, whatever the file names' order
    data = np.stack([dicom_pixels(folder / f"slice{k}.dcm") for k in range(128)])
    return dict(src=folder, args=[], shape=[128, 128, 128], dtype="int16",
                spacing=[1.0, 1.0, 1.0], orientation="SLA",
                axes={"z": [0, 0, 1], "y": [1, 0, 0], "x": [0, -1, 0]},
                origin=[-63.0, 0.0, 0.0], modality="MR", data=data,
                positions=[float(k) for k in range(128)])


def _scout(shared: Path) -> dict:
    folder = shared / "dicom-mr-scout"
    # files 1-1, 1-2, 1-3 are at +12, 0, -12 mm: plane order is the reverse of file order
    data = np.stack([dicom_pixels(folder / f"1-{n}.dcm") for n in (3, 2, 1)])
    return dict(src=folder, args=[], shape=[3, 512, 512], dtype="uint16",
                spacing=[12.0, 0.9765625, 0.9765625], orientation="SPL",
                axes={"z": [0, 0, 1], "y": [0, 1, 0], "x": [1, 0, 0]},
                origin=[-250.0, -250.0, -12.0], modality="MR", data=data,
                positions=[0.0, 12.0, 24.0])


SCANS = {"ct-head-quarter": _ct, "mr-head": _mr, "mni-avg152": _mni,
         "dicom-pacsman": _pacsman, "dicom-mr-scout": _scout}


@pytest.mark.parametrize("name", list(SCANS))
def test_real_scan_ingest_and_info(shared_data: Path, dirs: tuple[Path, Path],
                                   capsys: pytest.CaptureFixture[str], name: str) -> None:
    """Values, spacing, orientation and origin survive ingest exactly; ``info --json``
    describes the store correctly."""
    want = SCANS[name](shared_data)
    _, out = dirs
    store = out / f"{name}.zarr"
    rc, stdout, err = run_cli(capsys, "ingest", want["src"], *want["args"], "-o", store)
    assert rc == 0, err
    assert f"volume store  {store}" in stdout  # the summary
    assert listing(out) == [store.name]  # no partial or scratch folder left
    info = info_json(capsys, store)
    data = want["data"]
    assert info["shape"] == want["shape"] == list(data.shape)
    assert info["dtype"] == want["dtype"]
    assert info["spacing_mm"] == want["spacing"]
    assert info["orientation"] == want["orientation"]
    assert info["origin_mm"] == pytest.approx(want["origin"], abs=1e-9)
    assert info["modality"] == want["modality"]
    assert info["value_range"] == [float(data.min()), float(data.max())]
    assert info["arrays"][0]["name"] == "data" and info["arrays"][0]["current"]
    got = store_data(store)
    assert got.dtype == np.dtype(want["dtype"])
    np.testing.assert_array_equal(got, data)
    attrs = store_attrs(store)
    if want["axes"] is None:
        assert attrs["axes"] is None
    else:
        for axis in "zyx":
            assert attrs["axes"][axis] == pytest.approx(want["axes"][axis], abs=1e-12)
    if "positions" in want:
        assert attrs["provenance"]["params"]["positions_mm"] == want["positions"]


def test_ct_slice_prefix_form(shared_data: Path, dirs: tuple[Path, Path],
                              capsys: pytest.CaptureFixture[str]) -> None:
    """The README's ``ct-head-quarter/quarter`` prefix (no such path) reads the series."""
    _, out = dirs
    folder = shared_data / "ct-head-quarter"
    for src, name in ((folder, "folder.zarr"), (folder / "quarter", "prefix.zarr")):
        rc, _, err = run_cli(capsys, "-q", "ingest", src, *CT_ARGS, "-o", out / name)
        assert rc == 0, err
    a, b = info_json(capsys, out / "folder.zarr"), info_json(capsys, out / "prefix.zarr")
    assert b["shape"] == [93, 64, 64] and a["content_key"] == b["content_key"]


def test_dicom_stores_hold_no_patient_data(shared_data: Path, dirs: tuple[Path, Path],
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """Patient-identifying values of the source files appear in no JSON of the store,
    nor in what ingest and info print."""
    fields = ("PatientName", "PatientID", "PatientBirthDate", "PatientWeight", "StudyDate",
              "StudyInstanceUID", "SeriesInstanceUID", "SOPInstanceUID",
              "FrameOfReferenceUID", "InstitutionName", "InstitutionAddress",
              "StudyDescription")
    _, out = dirs
    for folder in ("dicom-pacsman", "dicom-mr-scout"):
        src = shared_data / folder
        values = set()
        for f in sorted(src.glob("*.dcm")):
            ds = pydicom.dcmread(f, stop_before_pixels=True)
            values |= {str(ds.get(k)) for k in fields if len(str(ds.get(k) or "")) >= 5}
        assert {str(pydicom.dcmread(next(src.glob("*.dcm"))).PatientName)} <= values
        store = out / f"{folder}.zarr"
        rc, printed, err = run_cli(capsys, "ingest", src, "-o", store)
        assert rc == 0, err
        rc, printed2, _ = run_cli(capsys, "info", store)
        blobs = [p.read_text() for p in store.rglob("*.json")] + [printed, printed2, err]
        assert len(blobs) >= 4  # the group's and the array's zarr.json at least
        for value in values:
            for blob in blobs:
                assert value not in blob, f"{value!r} leaked"


# ------------------------------------------------------------------ resampling


def test_ct_isotropic_matches_scipy(shared_data: Path, dirs: tuple[Path, Path],
                                    capsys: pytest.CaptureFixture[str]) -> None:
    """``--isotropic 0.8 --out-dtype float32`` equals map_coordinates(order=1) at the
    documented sample positions (output sample i at i * 0.8 mm from the first input
    sample); the default uint16 output is that rounded half to even and clipped."""
    _, out = dirs
    f32, u16 = out / "f32.zarr", out / "u16.zarr"
    src = shared_data / "ct-head-quarter"
    # linear named: the positions and the cast are checked against map_coordinates(order=1)
    # (the default cubic is checked against order=3 in tests/test_interpolation.py)
    rc, _, err = run_cli(capsys, "-q", "ingest", src, *CT_ARGS, "--isotropic", "0.8",
                         "--interpolation", "linear", "--out-dtype", "float32", "-o", f32)
    assert rc == 0, err
    rc, _, err = run_cli(capsys, "-q", "ingest", src, *CT_ARGS, "--isotropic", "0.8",
                         "--interpolation", "linear", "-o", u16)
    assert rc == 0, err
    nz, ny, nx = 93, 64, 64
    shape = [int(np.floor((n - 1) * s / 0.8 + 1e-9)) + 1
             for n, s in ((nz, 1.5), (ny, 3.2), (nx, 3.2))]
    assert shape == [173, 253, 253]
    for store, dtype in ((f32, "float32"), (u16, "uint16")):
        info = info_json(capsys, store)
        assert info["shape"] == shape and info["dtype"] == dtype
        assert info["spacing_mm"] == [0.8, 0.8, 0.8]
        assert info["origin_mm"] == [0.0, 0.0, 0.0]

    coords = np.meshgrid(np.arange(shape[0]) * 0.8 / 1.5, np.arange(shape[1]) * 0.8 / 3.2,
                         np.arange(shape[2]) * 0.8 / 3.2, indexing="ij")
    ref = map_coordinates(ct_volume(shared_data).astype(np.float64), coords, order=1,
                          mode="nearest")
    del coords
    got = store_data(f32)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-3)
    assert info_json(capsys, f32)["value_range"] == [float(got.min()), float(got.max())]

    cast = store_data(u16)
    assert cast.dtype == np.uint16
    # exactly the float32 result rounded half to even and clipped ...
    np.testing.assert_array_equal(cast, np.clip(np.rint(got), 0, 65535).astype(np.uint16))
    # ... which is the rounded reference, except exactly at halves, where float32 and
    # float64 arithmetic may fall on either side of .5
    rounded = np.clip(np.rint(ref), 0, 65535).astype(np.uint16)
    differ = cast != rounded
    assert np.abs(cast.astype(np.int32) - rounded).max() <= 1
    assert np.all(np.abs(ref[differ] - np.floor(ref[differ]) - 0.5) < 1e-3)


# ------------------------------------------------------------------ reorientation, config


VIEW_CASES = {  # PACSMAN's index axes: z → superior, y → left, x → anterior
    # new z = -old x, new y = -old z, new x = old y; voxel 0 = old (127, 0, 127)
    "anterior": ("PIL", "z → posterior, y → inferior, x → left", "an anterior",
                 (2, 0, 1), (0, 1), [-63.0, -127.0, 127.0]),
    # new z = -old y, new y = -old z, new x = -old x; voxel 0 = old (127, 127, 127)
    "left": ("RIP", "z → right, y → inferior, x → posterior", "a left",
             (1, 0, 2), (0, 1, 2), [64.0, -127.0, 127.0]),
}


@pytest.mark.parametrize("view", list(VIEW_CASES))
def test_dicom_view(shared_data: Path, dirs: tuple[Path, Path],
                    capsys: pytest.CaptureFixture[str], view: str) -> None:
    """PACSMAN reoriented for a named viewer (through the out-of-core transpose): the
    planes, orientation and origin, and what ``info`` says of them."""
    code, words, viewer, perm, flips, origin = VIEW_CASES[view]
    _, out = dirs
    store = out / f"{view}.zarr"
    rc, _, err = run_cli(capsys, "-q", "ingest", shared_data / "dicom-pacsman",
                         "--view", view, "-o", store)
    assert rc == 0, err
    assert listing(out) == [store.name]  # the scratch transpose is gone
    info = info_json(capsys, store)
    assert info["orientation"] == code
    assert info["shape"] == [128, 128, 128] and info["spacing_mm"] == [1.0, 1.0, 1.0]
    assert info["origin_mm"] == origin
    rc, text, _ = run_cli(capsys, "info", store)
    assert f"orientation {code} ({words}); planes face {viewer} viewer" in text, text
    plain = np.stack([dicom_pixels(shared_data / "dicom-pacsman" / f"slice{k}.dcm")
                      for k in range(128)])
    np.testing.assert_array_equal(store_data(store), np.flip(np.transpose(plain, perm), flips))


def test_config_toml_ingest_table(shared_data: Path, dirs: tuple[Path, Path],
                                  capsys: pytest.CaptureFixture[str]) -> None:
    """The ``[ingest]`` table takes the flags' own names (``-`` or ``_``) and values, and
    makes the same store; flags override it."""
    inp, out = dirs
    cfg = inp / "ct.toml"
    cfg.write_text('[ingest]\nformat = "raw-slices"\nshape = [64, 64]\ndtype = "uint16"\n'
                   "input-spacing = [1.5, 3.2, 3.2]\nisotropic = 0.8\n"
                   'out_dtype = "float32"\n')
    src = shared_data / "ct-head-quarter"
    rc, _, err = run_cli(capsys, "-q", "ingest", src, "--config", cfg, "-o", out / "toml.zarr")
    assert rc == 0, err
    rc, _, err = run_cli(capsys, "-q", "ingest", src, "--format", "raw-slices", *CT_ARGS,
                         "--isotropic", "0.8", "--out-dtype", "float32", "-o", out / "flags.zarr")
    assert rc == 0, err
    a, b = info_json(capsys, out / "toml.zarr"), info_json(capsys, out / "flags.zarr")
    assert a["shape"] == [173, 253, 253] and a["dtype"] == "float32"
    assert a["content_key"] == b["content_key"]
    # flags override the file
    rc, _, err = run_cli(capsys, "-q", "ingest", src, "--config", cfg, "--out-dtype", "uint16",
                         "--isotropic", "3.2", "-o", out / "override.zarr")
    assert rc == 0, err
    c = info_json(capsys, out / "override.zarr")
    assert c["dtype"] == "uint16" and c["spacing_mm"] == [3.2, 3.2, 3.2]
    assert c["shape"] == [44, 64, 64]
    # options whose flag and parameter names differ, in the flags' form
    filt = inp / "filters.toml"
    filt.write_text('[ingest]\nlowpass = 0.8\nwindow = "100:3000"\nspacing = 3\n')
    rc, _, err = run_cli(capsys, "-q", "ingest", src, *CT_ARGS, "--config", filt,
                         "-o", out / "filt-toml.zarr")
    assert rc == 0, err
    rc, _, err = run_cli(capsys, "-q", "ingest", src, *CT_ARGS, "--lowpass", "0.8", "--window",
                         "100:3000", "--spacing", "3", "-o", out / "filt-flags.zarr")
    assert rc == 0, err
    d, e = info_json(capsys, out / "filt-toml.zarr"), info_json(capsys, out / "filt-flags.zarr")
    assert d["content_key"] == e["content_key"]
    assert d["shape"] == [47, 64, 64] and d["spacing_mm"] == [3.0, 3.2, 3.2]
    assert d["value_range"][0] == 100 and d["value_range"][1] <= 3000


def test_readme_ingest_example_as_written(shared_data: Path, tmp_path: Path) -> None:
    """The README's example, copied from the README, run by a shell in a folder whose
    ``../shared/data`` is the real data (as from the repository's root)."""
    text = (ROOT / "README.md").read_text()
    m = re.search(r"^ +(holostream ingest \.\./shared/data/ct-head-quarter[^\n]*\\\n[^\n]*)$",
                  text, re.M)
    assert m, "the README's ingest example is missing"
    command = m.group(1).replace("\\\n", " ")
    assert command.split()[-2:] == ["-o", "head.zarr"]
    (tmp_path / "shared").mkdir()
    (tmp_path / "shared" / "data").symlink_to(shared_data.resolve())
    cwd = tmp_path / "project"
    cwd.mkdir()
    bindir = Path(sys.executable).parent
    env = {**os.environ, "PATH": f"{bindir}{os.pathsep}{os.environ.get('PATH', '')}"}
    if not (bindir / "holostream").exists():  # no console script: the module does the same
        command = command.replace("holostream", f"{sys.executable} -m holostream.cli", 1)
    proc = subprocess.run(command, shell=True, cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "173 planes x 253 rows x 253 columns" in proc.stdout
    assert "0.8 x 0.8 x 0.8 mm" in proc.stdout
    assert listing(cwd) == ["head.zarr"]
    info = subprocess.run([sys.executable, "-m", "holostream.cli", "info", "--json",
                           "head.zarr"], cwd=cwd, capture_output=True, text=True, timeout=300)
    d = json.loads(info.stdout)
    assert d["shape"] == [173, 253, 253] and d["dtype"] == "uint16"
    assert d["provenance_format"] == "raw-slices"


# ------------------------------------------------------------------ bad input


@pytest.mark.parametrize("form", ["raw", "raw-slices"])
def test_truncated_raw(shared_data: Path, dirs: tuple[Path, Path],
                       capsys: pytest.CaptureFixture[str], form: str) -> None:
    inp, out = dirs
    if form == "raw":
        bad = inp / "head.raw"
        bad.write_bytes((shared_data / "mr-head" / "HeadMRVolume.raw").read_bytes()[:100_000])
        args = [bad, "--shape", "42,62,48", "--dtype", "uint8"]
    else:
        shutil.copytree(shared_data / "ct-head-quarter", inp / "ct")
        bad = inp / "ct" / "quarter.17"
        bad.write_bytes(bad.read_bytes()[:5000])
        args = [inp / "ct", *CT_ARGS]
    rc, _, err = run_cli(capsys, "ingest", *args, "-o", out / "x.zarr")
    assert_refused(rc, err, out, str(bad), "truncated", "5000" if form != "raw" else "100000")


def test_truncated_dicom_pixel_data(shared_data: Path, dirs: tuple[Path, Path],
                                    capsys: pytest.CaptureFixture[str]) -> None:
    inp, out = dirs
    series = copy_pacsman(shared_data, inp / "series", range(4))
    bad = series / "slice2.dcm"
    bad.write_bytes(bad.read_bytes()[:-1000])
    rc, _, err = run_cli(capsys, "ingest", series, "-o", out / "x.zarr")
    assert_refused(rc, err, out, str(bad), "pixel data truncated")


@pytest.mark.parametrize("dims, problem", [("100000 100000 3", "of memory available"),
                                           ("4096 4096 100000", "free on the output disk")])
def test_declared_size_too_large(dirs: tuple[Path, Path], capsys: pytest.CaptureFixture[str],
                                 dims: str, problem: str) -> None:
    """Refused from the header alone, before allocating or reading the (empty) data."""
    inp, out = dirs
    hdr = inp / "huge.mhd"
    hdr.write_text(f"NDims = 3\nDimSize = {dims}\nElementType = MET_USHORT\n"
                   "ElementDataFile = huge.raw\n")
    (inp / "huge.raw").write_bytes(b"")
    rc, _, err = run_cli(capsys, "ingest", hdr, "-o", out / "x.zarr")
    assert_refused(rc, err, out, str(hdr), "declared", problem)


def test_mixed_image_sizes(shared_data: Path, dirs: tuple[Path, Path],
                           capsys: pytest.CaptureFixture[str]) -> None:
    inp, out = dirs
    series = copy_pacsman(shared_data, inp / "series", range(6))
    bad = series / "slice3.dcm"
    ds = pydicom.dcmread(bad)
    ds.set_pixel_data(ds.pixel_array[::2, ::2].copy(), "MONOCHROME2", 16)
    ds.save_as(bad)
    rc, _, err = run_cli(capsys, "ingest", series, "-o", out / "x.zarr")
    assert_refused(rc, err, out, str(bad), "image size 64 x 64 differs", "128 x 128")


def test_missing_slice_refused_then_resampled_with_allow_gaps(
        shared_data: Path, dirs: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    inp, out = dirs
    series = copy_pacsman(shared_data, inp / "series", [0, 1, 2, 3, 5, 6, 7])
    rc, _, err = run_cli(capsys, "ingest", series, "-o", out / "x.zarr")
    assert_refused(rc, err, out, str(series), "missing slice(s) between positions 3 and 5 mm",
                   "slice3.dcm", "slice5.dcm", "uniform 1 mm spacing", "--allow-gaps")

    store = out / "gaps.zarr"
    rc, _, err = run_cli(capsys, "-q", "ingest", series, "--allow-gaps", "-o", store)
    assert rc == 0, err
    info = info_json(capsys, store)
    assert info["shape"] == [8, 128, 128] and info["spacing_mm"] == [1.0, 1.0, 1.0]
    assert any("accepted missing slice(s)" in n for n in info["notes"])
    planes = {k: dicom_pixels(series / f"slice{k}.dcm").astype(np.float32)
              for k in (0, 1, 2, 3, 5, 6, 7)}
    expected = np.stack([planes[k] if k in planes else (planes[3] + planes[5]) / 2
                         for k in range(8)])
    np.testing.assert_array_equal(store_data(store), np.rint(expected).astype(np.int16))


def test_missing_numbered_slice(shared_data: Path, dirs: tuple[Path, Path],
                                capsys: pytest.CaptureFixture[str]) -> None:
    inp, out = dirs
    shutil.copytree(shared_data / "ct-head-quarter", inp / "ct")
    (inp / "ct" / "quarter.40").unlink()
    rc, _, err = run_cli(capsys, "ingest", inp / "ct", *CT_ARGS, "-o", out / "x.zarr")
    assert_refused(rc, err, out, str(inp / "ct"), "missing slice 40", "quarter.40")


def test_duplicate_positions(shared_data: Path, dirs: tuple[Path, Path],
                             capsys: pytest.CaptureFixture[str]) -> None:
    inp, out = dirs
    series = copy_pacsman(shared_data, inp / "series", range(5))
    shutil.copy(series / "slice2.dcm", series / "copy_of_2.dcm")
    rc, _, err = run_cli(capsys, "ingest", series, "-o", out / "x.zarr")
    assert_refused(rc, err, out, str(series), "two slices at the same position 2 mm",
                   "copy_of_2.dcm", "slice2.dcm")


@pytest.mark.parametrize("case", ["real text file", "text named .nii", "folder of text"])
def test_non_image_file(shared_data: Path, dirs: tuple[Path, Path],
                        capsys: pytest.CaptureFixture[str], case: str) -> None:
    inp, out = dirs
    if case == "real text file":
        bad, problem = shared_data / "dicom-mr-scout" / "LICENSE.txt", "it is a text file"
    elif case == "text named .nii":
        bad, problem = inp / "scan.nii", "has a NIfTI file name but is a text file"
        bad.write_text("not an image\n")
    else:
        bad, problem = inp / "notes", "no DICOM, TIFF, Zarr or numbered slice files"
        bad.mkdir()
        (bad / "readme.txt").write_text("hello\n")
    rc, _, err = run_cli(capsys, "ingest", bad, "-o", out / "x.zarr")
    assert_refused(rc, err, out, str(bad), problem)


def test_resampling_too_fine_is_refused_before_allocating(
        shared_data: Path, dirs: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    """1e-8 mm steps would be 10^10 planes: refused from the numbers, not a MemoryError."""
    _, out = dirs
    rc, _, err = run_cli(capsys, "ingest", shared_data / "ct-head-quarter", *CT_ARGS,
                         "--isotropic", "1e-8", "-o", out / "x.zarr")
    assert_refused(rc, err, out, "resampling 138 mm in steps of 1e-08 mm", "more than 131072")


@pytest.fixture
def float_mr(shared_data: Path, dirs: tuple[Path, Path]) -> tuple[np.ndarray, Path]:
    """The real MR head as float32 with a NaN in plane 7 and +Inf, -Inf in plane 30."""
    vol = np.fromfile(shared_data / "mr-head" / "HeadMRVolume.raw", np.uint8)
    vol = vol.reshape(42, 62, 48).astype(np.float32)
    vol[7, 10, 11] = np.nan
    vol[30, 0, 0], vol[30, 61, 47] = np.inf, -np.inf
    path = dirs[0] / "mr-float.npy"
    np.save(path, vol)
    return vol, path


def test_nan_inf_float_volume(float_mr: tuple[np.ndarray, Path], dirs: tuple[Path, Path],
                              capsys: pytest.CaptureFixture[str]) -> None:
    vol, path = float_mr
    _, out = dirs
    rc, _, err = run_cli(capsys, "ingest", path, "-o", out / "x.zarr")
    assert_refused(rc, err, out, str(path), "plane 7 holds NaN/Inf", "--nan-to")
    store = out / "fixed.zarr"
    rc, _, err = run_cli(capsys, "-q", "ingest", path, "--nan-to", "-1", "-o", store)
    assert rc == 0, err
    assert info_json(capsys, store)["value_range"] == [-1.0, 255.0]
    np.testing.assert_array_equal(store_data(store), np.where(np.isfinite(vol), vol, -1))


def test_nan_to_out_of_range_refused(float_mr: tuple[np.ndarray, Path],
                                     dirs: tuple[Path, Path],
                                     capsys: pytest.CaptureFixture[str]) -> None:
    _, path = float_mr
    _, out = dirs
    rc, _, err = run_cli(capsys, "ingest", path, "--nan-to", "1e40", "-o", out / "x.zarr")
    assert_refused(rc, err, out, str(path), "--nan-to", "1e+40", "float32")


def test_info_survives_any_histogram(float_mr: tuple[np.ndarray, Path],
                                     dirs: tuple[Path, Path],
                                     capsys: pytest.CaptureFixture[str]) -> None:
    from holostream.info import text_histogram

    _, path = float_mr
    _, out = dirs
    store = out / "s.zarr"
    rc, _, err = run_cli(capsys, "-q", "ingest", path, "--nan-to", "0", "-o", store)
    assert rc == 0, err
    group = zarr.open_group(store, mode="r+")
    bad = [{"edges": [float("nan")] + [float("inf")] * 256, "counts": [-1] + [0] * 255},
           {"edges": [0.0, 1.0], "counts": [0]}, {"edges": [], "counts": []},
           {"edges": [0.0, 1.0, 2.0], "counts": [float("nan"), 5]}, {}]
    for hist in bad:
        lines = text_histogram(hist)
        assert lines and all(isinstance(line, str) for line in lines)
        group.attrs["histogram"] = hist
        group.attrs["value_range"] = [float("nan"), float("inf")]
        rc, text, err = run_cli(capsys, "info", store)
        assert rc == 0 and "Traceback" not in err, err
        assert "histogram" in text
        rc, _, err = run_cli(capsys, "info", "--plot", out / "h.png", store)
        assert rc == 0 and (out / "h.png").is_file(), err


def _unwritable(folder: Path) -> Path | None:
    """``folder`` made read-only, or ``None`` where that does not stop us (root)."""
    folder.chmod(0o555)
    try:
        (folder / "probe").touch()
    except OSError:
        return folder
    (folder / "probe").unlink()
    folder.chmod(0o755)
    return None


def test_unwritable_output_folder(shared_data: Path, dirs: tuple[Path, Path],
                                  capsys: pytest.CaptureFixture[str]) -> None:
    _, out = dirs
    locked = _unwritable(out)
    # as root permissions do not bind: /proc refuses new files to anyone
    parent = locked if locked is not None else Path("/proc")
    if locked is None and not parent.is_dir():
        pytest.skip("running as root on a system without /proc: no unwritable folder")
    try:
        rc, _, err = run_cli(capsys, "ingest", shared_data / "mr-head" / "HeadMRVolume.mhd",
                             "-o", parent / "x.zarr")
        assert_refused(rc, err, out, f"{parent}: output folder is not writable")
    finally:
        out.chmod(0o755)


def test_existing_output_refused_unless_overwrite(
        shared_data: Path, dirs: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    inp, out = dirs
    store = out / "vol.zarr"
    mhd = shared_data / "mr-head" / "HeadMRVolume.mhd"
    assert run_cli(capsys, "-q", "ingest", mhd, "-o", store)[0] == 0
    key = info_json(capsys, store)["content_key"]
    ct = shared_data / "ct-head-quarter"
    rc, _, err = run_cli(capsys, "ingest", ct, *CT_ARGS, "-o", store)
    assert_refused(rc, err, out, str(store), "output exists", "--overwrite", left=("vol.zarr",))
    assert info_json(capsys, store)["content_key"] == key  # untouched

    rc, _, err = run_cli(capsys, "-q", "ingest", ct, *CT_ARGS, "--overwrite", "-o", store)
    assert rc == 0, err
    assert info_json(capsys, store)["shape"] == [93, 64, 64]
    assert listing(out) == ["vol.zarr"]  # the old store is not left aside

    foreign = out / "photos"
    foreign.mkdir()
    (foreign / "holiday.jpg").write_bytes(b"\xff\xd8\xff")
    rc, _, err = run_cli(capsys, "ingest", mhd, "--overwrite", "-o", foreign)
    assert_refused(rc, err, out, str(foreign), "not a holostream store",
                   left=("photos", "vol.zarr"))
    assert listing(foreign) == ["holiday.jpg"]


@pytest.mark.parametrize("case", ["truncated DICOM", "NaN mid-volume", "truncated NIfTI",
                                  "truncated TIFF"])
def test_bad_input_in_a_real_process(shared_data: Path, dirs: tuple[Path, Path],
                                     float_mr: tuple[np.ndarray, Path], case: str) -> None:
    """Through ``python -m holostream.cli`` (log and all): stderr is the one line."""
    inp, out = dirs
    if case == "truncated DICOM":
        series = copy_pacsman(shared_data, inp / "series", range(3))
        bad = series / "slice1.dcm"
        bad.write_bytes(bad.read_bytes()[:-10])
        src, needle = series, f"{bad}: pixel data truncated"
    elif case == "truncated NIfTI":  # the real MNI head: nibabel also fixes its qfac
        src = inp / "mni.nii.gz"
        blob = (shared_data / "mni-avg152" / "avg152T1_RL_nifti.nii.gz").read_bytes()
        src.write_bytes(blob[:len(blob) // 2])
        needle = f"{src}: truncated: cannot read plane"
    elif case == "truncated TIFF":
        src = inp / "stack.tif"
        vol = np.fromfile(shared_data / "mr-head" / "HeadMRVolume.raw", np.uint8)
        tifffile.imwrite(src, vol.reshape(42, 62, 48), photometric="minisblack")
        src.write_bytes(src.read_bytes()[:-2000])
        needle = f"{src}: truncated: page "
    else:
        src, needle = float_mr[1], f"{float_mr[1]}: plane 7 holds NaN/Inf"
    proc = run_subprocess("ingest", src, "-o", out / "x.zarr")
    line = assert_refused(proc.returncode, proc.stderr, out, needle)
    assert proc.stderr == line + "\n" and proc.stdout == ""


def test_input_spacing_wording(dirs: tuple[Path, Path],
                               capsys: pytest.CaptureFixture[str]) -> None:
    src, out = dirs
    raw = src / "v.raw"
    np.zeros((2, 3, 4), np.uint8).tofile(raw)
    rc, _, err = run_cli(capsys, "ingest", raw, "--shape", "2,3,4", "--dtype", "uint8",
                         "--input-spacing", "1,-2,1", "-o", out / "x.zarr")
    line = assert_refused(rc, err, out, "--input-spacing 1,-2,1 must be three positive")
    assert "--spacing" not in line
    store = out / "ok.zarr"
    rc, text, err = run_cli(capsys, "ingest", raw, "--shape", "2,3,4", "--dtype", "uint8",
                            "-o", store)
    assert rc == 0, err
    assert "assumed 1 mm (give it with --input-spacing)" in info_json(capsys, store)["notes"][0]


def test_repeated_slice_numbers_one_line(shared_data: Path, dirs: tuple[Path, Path],
                                         capsys: pytest.CaptureFixture[str]) -> None:
    src, out = dirs
    for n in (1, 2, 3):
        shutil.copy(shared_data / "ct-head-quarter" / f"quarter.{n}", src)
    shutil.copy(shared_data / "ct-head-quarter" / "quarter.1", src / "quarter.01")
    rc, _, err = run_cli(capsys, "ingest", src, *CT_ARGS, "-o", out / "x.zarr")
    assert_refused(rc, err, out, str(src), "slice number repeats", "1 (quarter.01, quarter.1)")


def test_allow_gaps_raw_slices(shared_data: Path, dirs: tuple[Path, Path],
                               capsys: pytest.CaptureFixture[str]) -> None:
    """The real CT without quarter.50: refused, then with --allow-gaps resampled across
    the gap (the missing plane interpolated from its neighbours)."""
    src, out = dirs
    for n in range(1, 94):
        if n != 50:
            shutil.copy(shared_data / "ct-head-quarter" / f"quarter.{n}", src)
    rc, _, err = run_cli(capsys, "ingest", src, *CT_ARGS, "-o", out / "x.zarr")
    assert_refused(rc, err, out, str(src), "missing slice 50 (quarter.50)", "--allow-gaps")
    store = out / "gaps.zarr"
    rc, _, err = run_cli(capsys, "-q", "ingest", src, *CT_ARGS, "--allow-gaps",
                         "--out-dtype", "float32", "-o", store)
    assert rc == 0, err
    info = info_json(capsys, store)
    assert info["shape"] == [93, 64, 64] and info["spacing_mm"] == [1.5, 3.2, 3.2]
    assert any("quarter.49, quarter.51" in n for n in info["notes"])
    ct = ct_volume(shared_data).astype(np.float32)
    got = store_data(store)
    np.testing.assert_array_equal(got[:49], ct[:49])
    np.testing.assert_array_equal(got[50:], ct[50:])
    np.testing.assert_allclose(got[49], (ct[48] + ct[50]) / 2)


def test_mni_library_messages_go_to_the_notes(shared_data: Path, dirs: tuple[Path, Path]
                                              ) -> None:
    """nibabel's qfac fix of the real MNI head is a provenance note, not stderr."""
    _, out = dirs
    store = out / "mni.zarr"
    proc = run_subprocess("ingest", shared_data / "mni-avg152" / "avg152T1_RL_nifti.nii.gz",
                          "-o", store)
    assert proc.returncode == 0, proc.stderr
    assert "qfac" not in proc.stderr and "qfac" not in proc.stdout.split("note", 1)[0]
    notes = store_attrs(store)["provenance"]["notes"]
    qfac = [n for n in notes if "qfac" in n]
    assert qfac == ["nibabel: pixdim[0] (qfac) should be 1 (default) or -1; setting qfac to 1"]
