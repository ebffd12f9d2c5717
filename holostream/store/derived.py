"""Derived arrays of a volume store (gradient, opacity, occupancy), written atomically.

A derived array is written under a temporary name inside the store and renamed over the
old one only when complete, so a failure (bad parameters, full disk, Ctrl-C) leaves the
previous array intact and current. Each array records its key, its inputs' keys and its
parameters; :meth:`VolumeStore.status` compares them to tell current from stale.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from holostream.errors import StoreError
from holostream.store.volume import VolumeStore, blosc

DONE_DIR = "_done"


def derive_key(kind: str, inputs: dict[str, str | None], params: dict[str, Any]) -> str:
    """The key of a derived array: a hash of its inputs' keys and its parameters."""
    doc = json.dumps({"kind": kind, "inputs": inputs, "params": params}, sort_keys=True,
                     default=str)
    return hashlib.sha256(doc.encode()).hexdigest()[:32]


def check_writable(store: VolumeStore) -> None:
    """Refuse early, with a clear message, a store whose folder cannot take new files."""
    try:
        fd, probe = tempfile.mkstemp(dir=store.path, prefix=".holostream-probe-")
    except OSError as exc:
        raise StoreError(f"the store is read-only ({exc.strerror}); derived arrays cannot be "
                         "written", store.path) from None
    os.close(fd)
    os.unlink(probe)


class DerivedWriter:
    """``with DerivedWriter(store, specs) as arrays: ...write into arrays[name]``.

    Several arrays may be written together (opacity with occupancy): all are published
    at the end, or none. The temporary arrays are named after the first spec's key, so
    a stage interrupted by a kill or Ctrl-C finds them again when run with the same
    inputs and parameters: slab tasks record finished slabs with :func:`mark_done`
    (marker files, safe across threads and processes) and :attr:`done` lists them.
    Temporary arrays of any other key are deleted (that stage restarts cleanly).
    On an error that is not an interruption, the temporary arrays are deleted.
    """

    def __init__(self, store: VolumeStore, specs: dict[str, dict[str, Any]],
                 compressor: str = "lz4") -> None:
        self.store = store
        self.specs = specs
        self.compressor = compressor
        first = next(iter(specs.values()))
        self.tag = str(first["key"])[:16]
        self.arrays: dict[str, zarr.Array] = {}
        self.resumed = False

    def path_of(self, name: str) -> str:
        """The temporary array's name inside the store (what slab tasks write to)."""
        return self._tmp_name(name)

    def _tmp_name(self, name: str) -> str:
        return f"_partial_{name}_{self.tag}"

    @property
    def marker_dir(self) -> Path:
        return self.store.path / self._tmp_name(next(iter(self.specs))) / DONE_DIR

    @property
    def done(self) -> set[str]:
        d = self.marker_dir
        return {p.name.split(".")[0] for p in d.iterdir()} if d.is_dir() else set()

    def __enter__(self) -> dict[str, zarr.Array]:
        check_writable(self.store)
        keep = {self._tmp_name(name) for name in self.specs}
        _remove_leftovers(self.store.path, keep)
        if all((self.store.path / n / "zarr.json").is_file() for n in keep):
            self.resumed = True
            for name in self.specs:
                self.arrays[name] = zarr.open_array(self.store.path / self._tmp_name(name),
                                                    mode="r+")
            return self.arrays
        try:
            for name, spec in self.specs.items():
                dtype = np.dtype(spec["dtype"])
                shutil.rmtree(self.store.path / self._tmp_name(name), ignore_errors=True)
                self.arrays[name] = self.store.group.create_array(
                    self._tmp_name(name), shape=spec["shape"], chunks=spec["chunks"],
                    dtype=dtype, fill_value=spec.get("fill_value", 0),
                    compressors=blosc(spec.get("compressor", self.compressor), dtype.itemsize),
                    dimension_names=spec.get("dims"))
        except BaseException as exc:
            self._cleanup()
            if isinstance(exc, OSError):
                raise _os_error(exc, self.store.path) from exc
            raise
        return self.arrays

    def _cleanup(self) -> None:
        # a task still running on another thread may write one more chunk after the
        # failure that stopped the stage: remove until the folder stays gone
        for name in self.specs:
            path = self.store.path / self._tmp_name(name)
            for _ in range(50):
                shutil.rmtree(path, ignore_errors=True)
                time.sleep(0.02)
                if not path.exists():
                    break

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is KeyboardInterrupt or (isinstance(exc, StoreError) and
                                            "interrupted" in str(exc)):
            return  # keep the finished slabs: the same command resumes
        if exc_type is not None:
            self._cleanup()
            if isinstance(exc, OSError):
                raise _os_error(exc, self.store.path) from exc
            return
        try:
            for name, spec in self.specs.items():
                self.arrays[name].attrs.update({**spec.get("attrs", {}), "key": spec["key"],
                                                "inputs": spec.get("inputs", {}),
                                                "params": spec.get("params", {}),
                                                "complete": True})
            shutil.rmtree(self.marker_dir, ignore_errors=True)
            for name in self.specs:
                final = self.store.path / name
                trash = self.store.path / f"_old_{name}_{self.tag}"
                if final.exists():
                    final.rename(trash)
                (self.store.path / self._tmp_name(name)).rename(final)
                shutil.rmtree(trash, ignore_errors=True)
        except OSError as err:
            self._cleanup()
            raise _os_error(err, self.store.path) from err


def _remove_leftovers(path: Path, keep: set[str] = frozenset()) -> None:
    """Delete temporary arrays an interrupted stage left behind (``_partial_*``,
    ``_old_*``), except those in ``keep``."""
    for p in path.iterdir():
        if p.is_dir() and p.name.startswith(("_partial_", "_old_")) and p.name not in keep:
            shutil.rmtree(p, ignore_errors=True)


def mark_done(marker_dir: str | Path, slab: str, payload: np.ndarray | None = None) -> None:
    """Record a finished slab (with an optional small result, e.g. a histogram)."""
    d = Path(marker_dir)
    d.mkdir(exist_ok=True)
    if payload is None:
        (d / slab).write_text("done\n")
        return
    tmp = d / f".{slab}.tmp.npy"
    np.save(tmp, payload)
    os.replace(tmp, d / f"{slab}.npy")


def done_payload(marker_dir: str | Path, slab: str) -> np.ndarray | None:
    path = Path(marker_dir) / f"{slab}.npy"
    return np.load(path) if path.is_file() else None


def _os_error(exc: OSError, where: Path) -> StoreError:
    if exc.errno == errno.ENOSPC:
        return StoreError("the disk is full; the previous arrays are intact", where)
    if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        return StoreError(f"the store is read-only ({exc.strerror})", where)
    return StoreError(f"cannot write derived array: {exc.strerror or exc}", where)
