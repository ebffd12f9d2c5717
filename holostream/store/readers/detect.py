"""Which reader a path needs, from what it is (folder or file), its name and its first
bytes. A name's extension is checked against the file's content where the format has
a signature, so a text file called ``scan.nii`` is refused here with a clear message.
"""

from __future__ import annotations

import gzip
import os
import re
import struct
import zlib
from pathlib import Path

from holostream.errors import InputError
from holostream.store.readers._common import split_inner_path
from holostream.store.readers.formats import SCAN_FORMATS

_TIFF_MAGIC = (b"II*\0", b"MM\0*", b"II+\0", b"MM\0+")
_HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
_NPY_MAGIC = b"\x93NUMPY"
_GZIP_MAGIC = b"\x1f\x8b"
_OTHER_IMAGES = {b"\x89PNG\r\n\x1a\n": "a PNG image", b"\xff\xd8\xff": "a JPEG image",
                 b"GIF8": "a GIF image", b"BM": "a BMP image", b"%PDF": "a PDF document",
                 b"PK\x03\x04": "a ZIP archive"}
_EXPLICIT_VRS = {b"AE", b"AS", b"AT", b"CS", b"DA", b"DS", b"DT", b"FL", b"FD", b"IS",
                 b"LO", b"LT", b"OB", b"OD", b"OF", b"OL", b"OW", b"PN", b"SH", b"SL",
                 b"SQ", b"SS", b"ST", b"TM", b"UC", b"UI", b"UL", b"UN", b"UR", b"US",
                 b"UT", b"OV", b"SV", b"UV"}
_NUMBERED = re.compile(r"^.*?\d+$")
_RAW_SUFFIXES = (".raw", ".img", ".bin", ".dat")
_HDF5_SUFFIXES = (".h5", ".hdf5", ".hdf", ".he5")


def _head(path: Path, n: int = 512) -> bytes:
    try:
        with path.open("rb") as f:
            return f.read(n)
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path) from None


def is_dicom(path: Path) -> bool:
    """True if ``path`` starts like a DICOM file: ``DICM`` at byte 128, or (no preamble)
    a group 0002/0008 element with an explicit VR."""
    head = _head(path, 132)
    if len(head) >= 132 and head[128:132] == b"DICM":
        return True
    if len(head) >= 8:
        group = struct.unpack("<H", head[:2])[0]
        return group in (0x0002, 0x0008) and head[4:6] in _EXPLICIT_VRS
    return False


def _nifti_header(head: bytes) -> bool:
    """A NIfTI-1/2 or Analyze header: sizeof_hdr 348 or 540 in either byte order."""
    if len(head) < 4:
        return False
    return any(struct.unpack(f"{e}i", head[:4])[0] in (348, 540) for e in "<>")


def _gz_nifti(path: Path) -> bool:
    try:
        with gzip.open(path, "rb") as f:
            return _nifti_header(f.read(4))
    except (OSError, EOFError, zlib.error):
        return False


def _metaimage_header(head: bytes) -> bool:
    text = head.decode("latin-1").lower()
    return "\0" not in text[:64] and any(k in text for k in ("ndims", "dimsize", "objecttype"))


def _sniff(path: Path) -> str | None:
    """The format a file's first bytes show, or None."""
    head = _head(path)
    if head.startswith(_TIFF_MAGIC):
        return "tiff"
    if head.startswith(_NPY_MAGIC):
        return "npy"
    if _hdf5_at(path):
        return "hdf5"
    if head.startswith(_GZIP_MAGIC) and _gz_nifti(path):
        return "nifti"
    if len(head) >= 348 and _nifti_header(head) and head[344:347] in (b"n+1", b"n+2"):
        return "nifti"
    if is_dicom(path):
        return "dicom"
    return None


def _hdf5_at(path: Path) -> bool:
    """HDF5 signature at 0 or after a user block (512, 1024, 2048 … bytes)."""
    try:
        with path.open("rb") as f:
            offset = 0
            while True:
                f.seek(offset)
                sig = f.read(8)
                if sig == _HDF5_MAGIC:
                    return True
                if len(sig) < 8 or offset > (1 << 24):
                    return False
                offset = 512 if offset == 0 else offset * 2
    except OSError:
        return False


def _what_else(path: Path) -> str | None:
    head = _head(path, 16)
    for magic, what in _OTHER_IMAGES.items():
        if head.startswith(magic):
            return what
    if head and all(32 <= b < 127 or b in b"\r\n\t" for b in head):
        return "a text file"
    return None


def _unrecognised(path: Path, why: str = "") -> InputError:
    return InputError(f"not a recognised image file or folder{why} "
                      f"(formats: {', '.join(SCAN_FORMATS)})", path)


def _mismatch(path: Path, fmt: str) -> InputError:
    what = _what_else(path) if path.stat().st_size else "an empty file"
    shown = f"is {what}" if what else "does not hold the data its name says"
    return InputError(f"has a {fmt} file name but {shown} (formats: {', '.join(SCAN_FORMATS)})",
                      path)


def _detect_dir(p: Path) -> str:
    names = {f.name for f in p.iterdir()}
    if p.suffix.lower() == ".zarr" or names & {"zarr.json", ".zarray", ".zgroup"}:
        return "zarr"
    files = sorted((f for f in p.iterdir() if f.is_file() and not f.name.startswith(".")),
                   key=lambda f: f.name)
    if any(is_dicom(f) for f in files):
        return "dicom"
    if any(f.suffix.lower() in (".tif", ".tiff") for f in files):
        return "tiff"
    if _is_slice_series(p):
        return "raw-slices"
    if find_dicom(p) is not None:
        return "dicom"
    raise _unrecognised(p, ": no DICOM, TIFF, Zarr or numbered slice files in it")


def _is_slice_series(p: Path) -> bool:
    """Whether ``p`` names a numbered raw slice series (its folder, or its prefix); a
    series with a number twice is an error, not a no."""
    from holostream.store.readers.raw import RepeatedNumbers, numbered_series

    try:
        numbered_series(str(p))
    except RepeatedNumbers:
        raise
    except InputError:
        return False
    return True


def find_dicom(root: Path) -> Path | None:
    """The first DICOM file found in ``root``'s subfolders (hidden folders and Zarr
    stores not entered), or None."""
    for folder, dirs, names in os.walk(root):
        dirs[:] = sorted(d for d in dirs if not d.startswith(".")
                         and not d.lower().endswith(".zarr"))
        if Path(folder) == root:
            continue  # the folder's own files were checked already
        for name in sorted(names):
            f = Path(folder) / name
            try:
                if not name.startswith(".") and f.is_file() and is_dicom(f):
                    return f
            except InputError:
                continue  # unreadable: not evidence either way
    return None


def detect(path: str) -> str:
    """The reader format for ``path``: a file, a folder, ``file.h5:/dataset`` or the
    prefix of a numbered slice series (``…/quarter`` for ``quarter.1 …``)."""
    file_part, inner = split_inner_path(path)
    p = Path(file_part)
    if inner is not None:
        if p.is_dir():
            return "zarr"
        if p.suffix.lower() in _HDF5_SUFFIXES or _hdf5_at(p):
            return "hdf5"
        raise InputError("a ':/dataset' suffix needs an HDF5 file or a Zarr store", p)
    if not p.exists():
        if p.parent.is_dir() and _is_slice_series(p):
            return "raw-slices"
        raise InputError("no such file or folder", p)
    if p.is_dir():
        return _detect_dir(p)
    name = p.name.lower()
    head = _head(p)
    if name.endswith((".nii", ".nii.gz", ".hdr")):
        ok = _gz_nifti(p) if name.endswith(".gz") else _nifti_header(head)
        if not ok:
            raise _mismatch(p, "NIfTI")
        return "nifti"
    if name.endswith((".mhd", ".mha")):
        if not _metaimage_header(head):
            raise _mismatch(p, "MetaImage")
        return "metaimage"
    if name.endswith((".tif", ".tiff")):
        if not head.startswith(_TIFF_MAGIC):
            raise _mismatch(p, "TIFF")
        return "tiff"
    if name.endswith(_HDF5_SUFFIXES):
        if not _hdf5_at(p):
            raise _mismatch(p, "HDF5")
        return "hdf5"
    if name.endswith(".npy"):
        if not head.startswith(_NPY_MAGIC):
            raise _mismatch(p, "NumPy")
        return "npy"
    if name.endswith(".zarr"):
        return "zarr"
    if name.endswith(".dcm") or is_dicom(p):
        if not is_dicom(p):
            raise _mismatch(p, "DICOM")
        return "dicom"
    if name.endswith(".img") and p.with_suffix(".hdr").is_file() and \
            _nifti_header(_head(p.with_suffix(".hdr"), 4)):
        return "nifti"  # an Analyze / NIfTI-1 pair
    if name.endswith(_RAW_SUFFIXES):
        return "raw"
    sniffed = _sniff(p)
    if sniffed is not None:
        return sniffed
    if _NUMBERED.match(p.name):
        return "raw-slices"
    what = _what_else(p)
    raise _unrecognised(p, f": it is {what}" if what else "")
