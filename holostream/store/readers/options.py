"""What a user may tell a scan reader (``--format``, ``--shape``, ``--dtype`` ...)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class ReaderOptions:
    """Everything a user may tell a reader. Unused fields are ignored by a format."""

    #: force a format (see :data:`~holostream.store.readers.formats.SCAN_FORMATS`)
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
