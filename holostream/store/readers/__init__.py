"""Readers for the scan formats medical users have, each producing a
:class:`~holostream.store.source.PlaneSource` that streams plane by plane.

``open_source(path, options)`` detects the format (overridable with
``options.format``) and opens the right reader. Each reader module holds one format.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from holostream.errors import InputError
from holostream.store.source import PlaneSource

#: format name → "module:function" opening it as ``fn(path: str, options) -> PlaneSource``
FORMATS: dict[str, str] = {
    "dicom": "holostream.store.readers.dicom:open_dicom",
    "nifti": "holostream.store.readers.nifti:open_nifti",
    "metaimage": "holostream.store.readers.metaimage:open_metaimage",
    "raw": "holostream.store.readers.raw:open_raw",
    "raw-slices": "holostream.store.readers.raw:open_raw_slices",
    "tiff": "holostream.store.readers.tiff:open_tiff",
    "hdf5": "holostream.store.readers.hdf5:open_hdf5",
    "npy": "holostream.store.readers.npy:open_npy",
    "zarr": "holostream.store.readers.zarr_array:open_zarr",
}


@dataclass
class ReaderOptions:
    """Everything a user may tell a reader. Unused fields are ignored by a format."""

    #: force a format from :data:`FORMATS` instead of detecting it
    format: str | None = None
    #: raw: ``(Z, Y, X)``; raw-slices: ``(Y, X)``
    shape: tuple[int, ...] | None = None
    #: raw / raw-slices: numpy dtype name, e.g. ``"uint16"``
    dtype: str | None = None
    #: raw / raw-slices: ``"little"`` or ``"big"``
    byte_order: str = "little"
    #: override of the voxel spacing ``(sz, sy, sx)`` in mm (``--input-spacing``)
    spacing: tuple[float, float, float] | None = None
    #: raw / raw-slices: bytes to skip at the start of each file
    header_bytes: int = 0
    #: DICOM: which series (a SeriesInstanceUID, or its number in the listing)
    series: str | None = None
    #: DICOM / raw-slices: resample across missing slices instead of refusing
    allow_gaps: bool = False
    #: HDF5 / Zarr: path of the dataset inside the file (also ``file.h5:/path``)
    dataset: str | None = None
    #: OME-Zarr: the resolution level to read (0: full resolution; ``--level``)
    level: int | None = None
    #: output directory of the ingest, for the disk-space check
    out_dir: str | None = None


def detect_format(path: str) -> str:
    """The format name of ``path`` (a file, folder or ``file.h5:/dataset``)."""
    from holostream.store.readers.detect import detect

    return detect(path)


def open_source(path: str | Path, options: ReaderOptions | None = None) -> PlaneSource:
    """Open ``path`` as a plane source; raises :class:`InputError` naming the file."""
    import importlib

    opts = options or ReaderOptions()
    path = str(path)
    fmt = opts.format or detect_format(path)
    if fmt not in FORMATS:
        raise InputError(f"unknown format {fmt!r} (known: {', '.join(FORMATS)})", path)
    module, func = FORMATS[fmt].split(":")
    opener = getattr(importlib.import_module(module), func)
    return opener(path, opts)


def exists(path: str) -> bool:
    """True if ``path`` (or the file part of ``file.h5:/dataset``) exists."""
    return Path(path).exists() or Path(path.split(":", 1)[0]).exists()
