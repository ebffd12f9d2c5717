"""``holostream demo``: the pipeline on the built-in head phantom."""

from __future__ import annotations

import logging
from pathlib import Path

from holostream.info import format_info
from holostream.phantom import PhantomSource
from holostream.store.ingest import write_volume

log = logging.getLogger("holostream")


def run_demo(out: Path, size: int = 128, progress: bool = True) -> Path:
    """Build the phantom volume store in ``out`` and describe it; returns the store path."""
    out.mkdir(parents=True, exist_ok=True)
    store_path = out / "phantom.zarr"
    store = write_volume(PhantomSource((size, size, size)), store_path, overwrite=True,
                         progress=progress)
    print(format_info(store))
    return store_path
