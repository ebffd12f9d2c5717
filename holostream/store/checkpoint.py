"""Checkpoint files of a render's chains, inside the partial frame store.

``_checkpoints/NAME.IIIIII.npz`` holds chain ``NAME``'s colour and coverage after slab
``IIIIII`` (and that index): one file per index, so the one a resumed chain started
from stays readable while the chain writes newer ones. A file cut short by a kill is
skipped (:func:`latest_checkpoint` falls back to the one before).
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from holostream.errors import StoreError
from holostream.store.location import Location, atomic_writer, locate

#: a checkpoint is written through buffers of this size
BUFFER = 1 << 20
#: the folder of checkpoints inside a partial frame store
CKPT_DIR = "_checkpoints"


def checkpoint_path(frames: str | Path | Location, name: str, index: int) -> Path | Location:
    """The checkpoint of chain ``name`` after slab ``index``. Each index has its own
    file, so the one a resumed chain started from stays readable while the chain writes
    newer ones: a restore that Dask recomputes (a lost worker) reads the state it was
    planned for, never a later one."""
    return locate(frames) / CKPT_DIR / f"{name}.{index:06d}.npz"


def chain_checkpoints(frames: str | Path | Location, name: str) -> dict[int, Path | Location]:
    """The checkpoint files of chain ``name`` by slab index."""
    folder = locate(frames) / CKPT_DIR
    if not folder.is_dir():
        return {}
    out = {}
    for p in folder.iterdir():
        stem, _, rest = p.name.partition(".")
        index, _, ext = rest.partition(".")
        if stem == name and ext == "npz" and index.isdigit():
            out[int(index)] = p
    return out


def load_checkpoint(frames: str | Path | Location, name: str, index: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The state of chain ``name`` after slab ``index``, from its checkpoint."""
    path = checkpoint_path(frames, name, index)
    with path.open("rb") as f, np.load(f) as z:
        if int(z["index"]) != index:
            raise StoreError(f"checkpoint {path.name} holds slab {int(z['index'])}, not "
                             f"{index}; run again with --restart", path)
        return (np.ascontiguousarray(z["color"]), np.ascontiguousarray(z["coverage"]))


def latest_checkpoint(frames: str | Path | Location, name: str,
                      shape: tuple[int, int, int]) -> int:
    """The last slab index a chain's checkpoints reached, or -1 (none that is whole and
    this chain's)."""
    for index, path in sorted(chain_checkpoints(frames, name).items(), reverse=True):
        try:
            with path.open("rb") as f, np.load(f) as z:
                if (z["coverage"].shape == shape and z["color"].shape == (*shape, 3)
                        and int(z["index"]) == index):
                    return index
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            pass  # a checkpoint cut short by a kill: try the one before
    return -1


def save_checkpoint(frames: str | Path | Location, name: str, index: int,
                    state: tuple[np.ndarray, np.ndarray], keep: int = -1) -> None:
    """Write chain ``name``'s state after slab ``index`` atomically (a synced sibling
    renamed over it, or one upload): an ``.npz`` written straight from the arrays' memory
    in pieces of :data:`BUFFER` bytes (numpy's savez copies through 16 MiB buffers);
    then delete the chain's older checkpoints but ``keep``."""
    path = checkpoint_path(frames, name, index)
    path.parent.mkdir(exist_ok=True)
    arrays = {"color": state[0], "coverage": state[1], "index": np.asarray(index, np.int64)}
    with atomic_writer(path) as f, \
            zipfile.ZipFile(f, "w", zipfile.ZIP_STORED, allowZip64=True) as z:
        for key, arr in arrays.items():
            arr = arr if arr.flags.c_contiguous else np.ascontiguousarray(arr)
            with z.open(f"{key}.npy", "w", force_zip64=True) as entry:
                np.lib.format.write_array_header_1_0(
                    entry, np.lib.format.header_data_from_array_1_0(arr))
                data = memoryview(arr.reshape(-1)).cast("B")
                for i in range(0, len(data), BUFFER):
                    entry.write(data[i:i + BUFFER])
    for old, p in chain_checkpoints(frames, name).items():
        if old < index and old != keep:
            p.unlink(missing_ok=True)


def remove_checkpoints(frames: str | Path | Location, name: str) -> None:
    """Delete every checkpoint of chain ``name`` (its frames are written)."""
    for path in chain_checkpoints(frames, name).values():
        path.unlink(missing_ok=True)
