"""NIfTI-1 / NIfTI-2 (``.nii``, ``.nii.gz``, ``.hdr``/``.img`` pairs) through nibabel.

nibabel's array is ``(i, j, k)`` with ``k`` slowest on disk; store plane ``k`` is
``data[:, :, k].T`` (rows = j, columns = i), read through the lazy ``dataobj`` proxy.
The file handle is kept open, so reading a ``.nii.gz`` front to back inflates it once
(planes asked for out of order restart the stream). Orientation comes from the
sform/qform affine, converted from NIfTI's RAS+ to LPS.
"""

from __future__ import annotations

import gzip
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from holostream.errors import InputError
from holostream.store.limits import check_volume_size
from holostream.store.readers._common import (
    ReaderSource,
    library_messages,
    resolve_spacing,
    store_dtype,
)
from holostream.store.readers.options import ReaderOptions
from holostream.store.source import Geometry

_RAS_TO_LPS = np.diag([-1.0, -1.0, 1.0])
#: the loggers nibabel reports header problems on
NIBABEL_LOGGERS = ("nibabel", "nibabel.global")
_UNIT_MM = {"mm": 1.0, "meter": 1000.0, "micron": 1e-3}


class NiftiSource(ReaderSource):
    """Planes of a NIfTI image, sliced from nibabel's array proxy."""

    def __init__(self, image: Any, path: Path, extra: int, scaled: bool) -> None:
        self._image = image
        self._proxy = image.dataobj
        self._path = path
        self._extra = extra
        self._scaled = scaled

    def read_plane(self, k: int) -> np.ndarray:
        k = self._check_index(k)
        slicer = (slice(None), slice(None), k) + (0,) * self._extra
        try:
            with self._lock, library_messages("nibabel", NIBABEL_LOGGERS, self.notes):
                block = np.asarray(self._proxy[slicer])
        except (OSError, EOFError, zlib.error, gzip.BadGzipFile, ValueError) as exc:
            text = " ".join(str(exc).split())
            short = isinstance(exc, EOFError) or "ended before" in text
            what = "truncated: " if short else ""
            raise InputError(f"{what}cannot read plane {k} ({text})", self._path) from None
        return np.array(block.T, dtype=self.dtype, order="C")

    def close(self) -> None:
        opener = getattr(self._proxy, "_opener", None)
        if opener is not None and not opener.closed:
            opener.close_if_mine()


def _load(path: Path) -> Any:
    import nibabel as nib
    from nibabel.filebasedimages import ImageFileError

    try:
        image = nib.load(str(path), keep_file_open=True)
    except FileNotFoundError:
        raise InputError("no such file", path) from None
    except (ImageFileError, OSError, EOFError, ValueError, zlib.error, gzip.BadGzipFile,
            nib.spatialimages.HeaderDataError) as exc:
        raise InputError(f"not a readable NIfTI file ({str(exc).splitlines()[0]})",
                         path) from None
    if not hasattr(image, "dataobj") or not hasattr(image, "affine"):
        raise InputError(f"nibabel reads this as {type(image).__name__}, not a volume image",
                         path)
    return image


def open_nifti(path: str, options: ReaderOptions) -> NiftiSource:
    """Open a NIfTI (or Analyze) image as a plane source.

    What nibabel warns or logs (e.g. a header it fixes) goes into the provenance
    notes, never to stderr."""
    import nibabel  # noqa: F401 - imported first: it adds a stderr handler on import

    notes: list[str] = []
    with library_messages("nibabel", NIBABEL_LOGGERS, notes):
        return _open_nifti(Path(path), options, notes)


def _open_nifti(p: Path, options: ReaderOptions, notes: list[str]) -> NiftiSource:
    image = _load(p)
    header = image.header
    nshape = tuple(int(n) for n in image.shape)
    if len(nshape) < 3 or any(n != 1 for n in nshape[3:]):
        dims = " x ".join(map(str, nshape))
        raise InputError(f"image is {dims}; holostream reads 3-D volumes (4-D only with one "
                         "volume)", p)
    ni, nj, nk = nshape[:3]
    shape = (nk, nj, ni)
    disk = header.get_data_dtype()
    if disk.fields is not None or disk.kind == "c":
        raise InputError(f"data type {disk} (RGB or complex) is not a single-channel numeric "
                         "type", p)
    proxy = image.dataobj
    slope = float(getattr(proxy, "slope", 1.0))
    inter = float(getattr(proxy, "inter", 0.0))
    scaled = slope != 1.0 or inter != 0.0
    if scaled:
        dtype = np.dtype(np.float32)
        notes.append(f"values scaled by scl_slope {slope:g}, scl_inter {inter:g} to float32")
    else:
        dtype = store_dtype(disk, p, notes)
        if dtype.kind == "f" and dtype.itemsize > 4:
            notes.append(f"{dtype} values stored as float32")
            dtype = np.dtype(np.float32)
    check_volume_size(shape, disk, p, options.out_dir)
    _check_length(p, image, disk, nshape)

    units = header.get_xyzt_units()[0] if hasattr(header, "get_xyzt_units") else "unknown"
    mm = _UNIT_MM.get(units, 1.0)
    if units not in _UNIT_MM:
        notes.append(f"spatial unit {units!r}; assumed mm")
    zooms = [float(z) * mm for z in _raw_pixdim(image, header)]
    spacing = resolve_spacing(options, (zooms[2], zooms[1], zooms[0]), notes,
                              f"the {kind_name(image)} header", field="pixdim[1..3]", where=p)
    geometry = Geometry(spacing=spacing)
    codes = _xform_codes(header)
    if codes:
        affine = np.asarray(image.affine, dtype=float)
        lps = _RAS_TO_LPS @ affine[:3, :3] * mm
        cols = [lps[:, c] for c in (2, 1, 0)]  # index axes k, j, i → store z, y, x
        norms = [float(np.linalg.norm(c)) for c in cols]
        if min(norms) > 1e-9:
            axes = tuple(tuple(float(v) for v in c / n) for c, n in zip(cols, norms, strict=True))
            origin = tuple(float(v) for v in _RAS_TO_LPS @ affine[:3, 3] * mm)
            geometry = Geometry(spacing=spacing, origin=origin, axes=axes)  # type: ignore
        else:
            notes.append("affine is degenerate; orientation ignored")
    else:
        notes.append("no sform/qform in the header: patient orientation unknown")
    kind = type(image).__name__.replace("Image", "")
    src = NiftiSource(image, p, len(nshape) - 3, scaled)
    src._setup(fmt="nifti", shape=shape, dtype=dtype, geometry=geometry,
               files=_files_read(image),
               notes=notes,
               params={"spacing": list(spacing), "xform": codes,
                       "scl_slope": slope, "scl_inter": inter, "units": units},
               description=f"{kind} {p.name} ({ni}x{nj}x{nk} {disk.name})")
    return src


def _files_read(image: Any) -> list[Path]:
    """The files nibabel read the image from, for the provenance digests: the image and
    header (one file for ``.nii``) and an SPM ``.mat`` sidecar only when there is one
    (nibabel names it for every Analyze pair, and reads it only if it exists)."""
    names = {str(fm.filename) for key, fm in image.file_map.items()
             if fm.filename and (key != "mat" or Path(fm.filename).is_file())}
    return [Path(f) for f in sorted(names)]


def kind_name(image: Any) -> str:
    """``"NIfTI-1"``, ``"Analyze"`` ... from nibabel's image class."""
    name = type(image).__name__.replace("Image", "")
    return {"Nifti1": "NIfTI-1", "Nifti2": "NIfTI-2", "Nifti1Pair": "NIfTI-1",
            "Nifti2Pair": "NIfTI-2", "Spm2Analyze": "Analyze", "Spm99Analyze": "Analyze"
            }.get(name, name)


def _raw_pixdim(image: Any, header: Any) -> list[float]:
    """``pixdim[1..3]`` as the file holds them (i, j, k order).

    nibabel fixes a zero (to 1) or negative (to its absolute value) voxel size when it
    loads a header, with a log message; holostream refuses them instead, so the header
    is read again here unchecked."""
    from nibabel.openers import ImageOpener

    zooms = [float(z) for z in header.get_zooms()[:3]]
    fm = image.file_map.get("header") or image.file_map.get("image")
    name = getattr(fm, "filename", None)
    if not name or "pixdim" not in header:
        return zooms
    try:
        with ImageOpener(name) as f:
            raw = type(header).from_fileobj(f, check=False)
        return [float(z) for z in raw["pixdim"][1:4]]
    except (OSError, EOFError, ValueError, zlib.error):
        return zooms


def _xform_codes(header: Any) -> dict[str, int]:
    """The non-zero sform/qform codes (empty for Analyze or an unoriented NIfTI)."""
    codes: dict[str, int] = {}
    for name in ("sform", "qform"):
        getter = getattr(header, f"get_{name}", None)
        if getter is None:
            continue
        code = int(getter(coded=True)[1] or 0)
        if code > 0:
            codes[name] = code
    return codes


def _check_length(path: Path, image: Any, disk: np.dtype, nshape: tuple[int, ...]) -> None:
    """An uncompressed image file must hold the declared data."""
    img_file = image.file_map.get("image")
    name = getattr(img_file, "filename", None)
    if not name or str(name).endswith((".gz", ".bz2", ".zst")):
        return
    offset = int(getattr(image.dataobj, "offset", 0))
    need = offset + int(np.prod(nshape, dtype=np.int64)) * disk.itemsize
    size = Path(name).stat().st_size
    if size < need:
        raise InputError(f"truncated: expected {need} bytes, file has {size}", name)
