"""Derived arrays of a volume store (gradient, opacity, occupancy), written atomically.

A derived array is written under a temporary name inside the store and renamed over the
old one only when complete, so a failure (bad parameters, full disk, Ctrl-C) leaves the
previous array intact and current. Each array records its key, its inputs' keys and its
parameters; :meth:`VolumeStore.status` compares them to tell current from stale.

On an object store (a :class:`~holostream.store.location.Location`), where a rename
copies every chunk, the arrays are written in place under their own names, created with
``complete: false`` and this pass's key, and marked complete last (the first array of a
pass last of all); readers treat an incomplete array as missing. A failed pass there
leaves the array missing rather than the previous one current.
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from holostream.errors import Interrupted, ReadOnlyStoreError, StoreError
from holostream.store.location import Location, locate, open_array, rmtree, write_atomic
from holostream.store.volume import VolumeStore, blosc

DONE_DIR = "_done"


def derive_key(kind: str, inputs: dict[str, str | None], params: dict[str, Any]) -> str:
    """The key of a derived array: a hash of its inputs' keys and its parameters."""
    doc = json.dumps({"kind": kind, "inputs": inputs, "params": params}, sort_keys=True,
                     default=str)
    return hashlib.sha256(doc.encode()).hexdigest()[:32]


def check_writable(store: VolumeStore) -> None:
    """Refuse early, with a clear message, a store whose folder cannot take new files."""
    if isinstance(store.path, Location):
        probe = store.path / f".holostream-probe-{uuid.uuid4().hex[:8]}"
        probe.write_bytes(b"")  # access denied, or no such bucket: one line naming it
        probe.unlink(missing_ok=True)
        return
    try:
        fd, probe = tempfile.mkstemp(dir=store.path, prefix=".holostream-probe-")
    except OSError as exc:
        raise ReadOnlyStoreError(f"the store is read-only ({exc.strerror}); derived arrays "
                                 "cannot be "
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

    @property
    def in_place(self) -> bool:
        """Whether the arrays are written under their own names (object stores)."""
        return isinstance(self.store.path, Location)

    def _tmp_name(self, name: str) -> str:
        return name if self.in_place else f"_partial_{name}_{self.tag}"

    @property
    def marker_dir(self) -> Path | Location:
        return self.store.path / self._tmp_name(next(iter(self.specs))) / DONE_DIR

    @property
    def done(self) -> set[str]:
        d = self.marker_dir
        return {p.name.split(".")[0] for p in d.iterdir()} if d.is_dir() else set()

    def __enter__(self) -> dict[str, zarr.Array]:
        check_writable(self.store)
        keep = {self._tmp_name(name) for name in self.specs}
        if not self.in_place:
            _remove_leftovers(self.store.path, keep)
        if self._resumable():
            self.resumed = True
            for name in self.specs:
                self.arrays[name] = open_array(self.store.path / self._tmp_name(name),
                                               mode="r+")
            return self.arrays
        try:
            for name, spec in self.specs.items():
                dtype = np.dtype(spec["dtype"])
                rmtree(self.store.path / self._tmp_name(name))
                self.arrays[name] = self.store.group.create_array(
                    self._tmp_name(name), shape=spec["shape"], chunks=spec["chunks"],
                    shards=spec.get("shards"),
                    dtype=dtype, fill_value=spec.get("fill_value", 0),
                    compressors=blosc(spec.get("compressor", self.compressor), dtype.itemsize),
                    dimension_names=spec.get("dims"),
                    attributes={"key": spec["key"], "complete": False})
        except BaseException as exc:
            self._cleanup()
            if isinstance(exc, OSError):
                raise _os_error(exc, self.store.path) from exc
            raise
        return self.arrays

    def _resumable(self) -> bool:
        """Whether an interrupted pass of this key left its arrays (in place: every array
        carries this key and the first, marked complete last, is not complete)."""
        if not self.in_place:
            return all((self.store.path / self._tmp_name(n) / "zarr.json").is_file()
                       for n in self.specs)
        attrs = [_array_attrs(self.store.path / n) for n in self.specs]
        return all(a is not None and a.get("key") == spec["key"]
                   for a, spec in zip(attrs, self.specs.values(), strict=True)) \
            and not attrs[0].get("complete", False)  # type: ignore[union-attr]

    def _cleanup(self) -> None:
        # a task still running on another thread may write one more chunk after the
        # failure that stopped the stage: remove until the folder stays gone
        for name in self.specs:
            path = self.store.path / self._tmp_name(name)
            for _ in range(50):
                rmtree(path)
                time.sleep(0.02)
                if not path.exists():
                    break

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is KeyboardInterrupt or isinstance(exc, Interrupted):
            return  # keep the finished slabs: the same command resumes
        if exc_type is not None:
            self._cleanup()
            if isinstance(exc, OSError):
                raise _os_error(exc, self.store.path) from exc
            return
        try:
            # the first array last: in place, its completeness stands for the whole pass
            for name, spec in reversed(self.specs.items()):
                self.arrays[name].attrs.update({**spec.get("attrs", {}), "key": spec["key"],
                                                "inputs": spec.get("inputs", {}),
                                                "params": spec.get("params", {}),
                                                "complete": True})
            rmtree(self.marker_dir)
            if self.in_place:
                return
            for name in self.specs:
                final = self.store.path / name
                trash = self.store.path / f"_old_{name}_{self.tag}"
                if final.exists():
                    final.rename(trash)
                (self.store.path / self._tmp_name(name)).rename(final)
                rmtree(trash)
        except OSError as err:
            self._cleanup()
            raise _os_error(err, self.store.path) from err


def _remove_leftovers(path: Path, keep: set[str] = frozenset()) -> None:
    """Delete temporary arrays an interrupted stage left behind (``_partial_*``,
    ``_old_*``), except those in ``keep``."""
    for p in path.iterdir():
        if p.is_dir() and p.name.startswith(("_partial_", "_old_")) and p.name not in keep:
            rmtree(p)


def _array_attrs(folder: Path | Location) -> dict[str, Any] | None:
    try:
        return dict(json.loads((folder / "zarr.json").read_text()).get("attributes", {}))
    except (OSError, ValueError):
        return None


def interrupted_attrs(store: VolumeStore, name: str, key: str) -> dict[str, Any] | None:
    """The attributes of array ``name`` as an interrupted pass of ``key`` left it, or
    ``None`` when there is no such pass."""
    if isinstance(store.path, Location):
        attrs = _array_attrs(store.path / name)
        if attrs is None or attrs.get("key") != key or attrs.get("complete", False):
            return None
        return attrs
    return _array_attrs(store.path / f"_partial_{name}_{key[:16]}")


def mark_done(marker_dir: str | Path | Location, slab: str,
              payload: np.ndarray | dict[str, np.ndarray] | None = None) -> None:
    """Record a finished slab (with an optional small result: a histogram, or several
    named arrays)."""
    d = locate(marker_dir)
    d.mkdir(exist_ok=True)
    if payload is None:
        (d / slab).write_text("done\n")
        return
    buf = io.BytesIO()
    if isinstance(payload, dict):
        np.savez(buf, **payload)
        write_atomic(d / f"{slab}.npz", buf.getvalue())
        return
    np.save(buf, payload)
    write_atomic(d / f"{slab}.npy", buf.getvalue())


def done_payload(marker_dir: str | Path | Location, slab: str
                 ) -> np.ndarray | dict[str, np.ndarray] | None:
    """The result :func:`mark_done` recorded with a slab, or ``None``."""
    d = locate(marker_dir)
    path = d / f"{slab}.npy"
    if path.is_file():
        return np.load(io.BytesIO(path.read_bytes()))
    path = d / f"{slab}.npz"
    if path.is_file():
        with np.load(io.BytesIO(path.read_bytes())) as z:
            return {name: z[name] for name in z.files}
    return None


def _os_error(exc: OSError, where: Path) -> StoreError:
    if exc.errno == errno.ENOSPC:
        return StoreError("the disk is full; the previous arrays are intact", where)
    if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
        return ReadOnlyStoreError(f"the store is read-only ({exc.strerror})", where)
    return StoreError(f"cannot write derived array: {exc.strerror or exc}", where)
