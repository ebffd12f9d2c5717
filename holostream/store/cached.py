"""The cached array opener of slab and render tasks: a zarr array opened once per
process while its metadata is unchanged."""

from __future__ import annotations

import functools
from typing import Any

from holostream.store.location import open_array as open_zarr_array
from holostream.store.location import stamp


@functools.lru_cache(maxsize=64)
def _open_cached(path: str, mode: str, stamp: object) -> Any:
    return open_zarr_array(path, mode=mode)


def open_cached_array(path: str, mode: str = "r") -> Any:
    """A zarr array, opened once per process while its metadata file is unchanged
    (opening costs ~1 ms; slab tasks open arrays thousands of times). On an object store
    the metadata object's ETag tells (one HEAD request instead of a GET)."""
    return _open_cached(path, mode, stamp(f"{path}/zarr.json"))
