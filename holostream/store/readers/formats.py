"""The scan formats holostream reads and the reader that opens each."""

from __future__ import annotations

#: format name → "module:function" opening it as ``fn(path: str, options) -> PlaneSource``
SCAN_FORMATS: dict[str, str] = {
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
