"""The volume store: a Zarr v3 group holding ``data`` (Z, Y, X), one plane per chunk,
and the arrays derived from it (``gradient``, ``opacity``, ``occupancy``). The group is
also an OME-Zarr image (NGFF 0.5, :mod:`holostream.store.ngff`): ``data`` is its level 0,
``ngff/1`` ... its downsampled levels, written while the planes stream.

A store is written under a hidden temporary name beside its final path and renamed
into place only when complete, so a path that exists and opens is always whole.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from holostream import __version__
from holostream.errors import Interrupted, StoreError
from holostream.store import ngff
from holostream.store.histogram import Histogram
from holostream.store.location import Location, locate, open_group, partial_place, rmtree
from holostream.store.source import Geometry, Provenance

FORMAT = "holostream-volume"
FORMAT_VERSION = 1
#: the compressors measured in scripts/bench_compressors.py (docs/perf-notes.md); lz4 wins
COMPRESSORS = {
    "lz4": dict(cname="lz4", clevel=5, shuffle="shuffle"),
    "zstd": dict(cname="zstd", clevel=3, shuffle="shuffle"),
    "none": None,
}
DEFAULT_COMPRESSOR = "lz4"


def blosc(name: str, itemsize: int) -> list[BloscCodec]:
    """The zarr compressor list for a name of :data:`COMPRESSORS`."""
    if name not in COMPRESSORS:
        raise StoreError(f"unknown compressor {name!r} (known: {', '.join(COMPRESSORS)})")
    cfg = COMPRESSORS[name]
    return [] if cfg is None else [BloscCodec(typesize=itemsize, **cfg)]


def _marker(kind: str, complete: bool) -> dict[str, Any]:
    return {"format": FORMAT if kind == "volume" else f"holostream-{kind}",
            "version": FORMAT_VERSION, "complete": complete, "software": __version__}


def partial_path(final: Path | Location) -> Path | Location:
    """A hidden sibling of ``final`` to write into before publishing (on an object store
    ``final`` itself: a store there is written in place and marked complete last)."""
    return partial_place(final, f".{{name}}.partial-{uuid.uuid4().hex[:8]}")


def check_output(path: str | Path | Location, overwrite: bool, kind: str = "volume") -> None:
    """Refuse an output that exists (unless ``overwrite`` and it is ours) or whose folder
    cannot be written."""
    path = locate(path)
    if isinstance(path, Location):
        _check_remote_output(path, overwrite, kind)
        return
    if path.exists():
        if not overwrite:
            raise StoreError("output exists (use --overwrite to replace it)", path)
        if not (path.is_dir() and (_is_ours(path) or not any(path.iterdir()))):
            raise StoreError("output exists and is not a holostream store; refusing to "
                             "replace it", path)
    parent = path.absolute().parent
    if not parent.is_dir():
        raise StoreError("output folder does not exist", parent)
    try:  # a real probe: access() says yes to root even where writes fail
        fd, probe = tempfile.mkstemp(dir=parent, prefix=".holostream-probe-")
    except OSError as exc:
        raise StoreError(f"output folder is not writable ({exc.strerror})", parent) from None
    os.close(fd)
    os.unlink(probe)


def _check_remote_output(loc: Location, overwrite: bool, kind: str) -> None:
    """:func:`check_output` on an object store, where a store is written in place: an
    interrupted write of this kind may be replaced (it is what a local partial folder is)."""
    loc.check_root()
    if loc.exists() and not interrupted(loc, kind):
        if not overwrite:
            raise StoreError("output exists (use --overwrite to replace it)", loc)
        if not _is_ours(loc):
            raise StoreError("output exists and is not a holostream store; refusing to "
                             "replace it", loc)
    probe = loc.parent / f".holostream-probe-{uuid.uuid4().hex[:8]}"
    probe.write_bytes(b"")  # a real probe: credentials may allow reads only
    probe.unlink(missing_ok=True)


def start_in_place(loc: Location, kind: str = "volume") -> None:
    """Begin a store written in place on an object store: what is there goes (the caller
    checked that it may), then the group is marked ``complete: false``, so the place reads
    as an interrupted write (resumable, refused by readers) until it is finished."""
    loc.rmtree()
    group = open_group(loc, mode="w", zarr_format=3)
    group.attrs["holostream"] = _marker(kind, complete=False)


def interrupted(path: Path | Location, kind: str = "volume") -> bool:
    """Whether ``path`` holds a ``kind`` store whose write began and did not finish."""
    try:
        meta = json.loads((path / "zarr.json").read_text())
    except (OSError, ValueError):
        return False
    marker = meta.get("attributes", {}).get("holostream")
    return isinstance(marker, dict) and marker.get("format") == _marker(kind, False)["format"] \
        and not marker.get("complete", False)


def _is_ours(path: Path | Location) -> bool:
    try:
        meta = json.loads((path / "zarr.json").read_text())
    except (OSError, ValueError):
        return False
    fmt = meta.get("attributes", {}).get("holostream", {}).get("format", "")
    return isinstance(fmt, str) and fmt.startswith("holostream")


def plane_digest(plane: np.ndarray) -> bytes:
    """SHA-256 of one plane's bytes (C order); the content key combines these in order."""
    return hashlib.sha256(np.ascontiguousarray(plane)).digest()


def content_key(shape: tuple[int, ...], dtype: np.dtype, geometry: Geometry,
                digests: list[bytes]) -> str:
    """The content key: SHA-256 of shape, dtype, geometry and the planes' digests in order
    (so planes hashed by separate tasks give the key of a serial write)."""
    h = hashlib.sha256(json.dumps([list(shape), np.dtype(dtype).str,
                                   geometry.to_attrs()]).encode())
    for d in digests:
        h.update(d)
    return h.hexdigest()[:32]


#: what an ingest keeps inside its partial store, removed when the store is published
WORK_ENTRIES = ("_scratch", "_done", "_ingest.json")


def publish(tmp: Path | Location, final: Path | Location) -> None:
    """Move a finished temporary store into place, replacing an older one of ours."""
    if tmp == final:
        return  # written in place (object stores): its marker says it is complete
    trash = None
    if final.exists():
        trash = final.parent / f".{final.name}.old-{uuid.uuid4().hex[:8]}"
        final.rename(trash)
    tmp.rename(final)
    if trash is not None:
        shutil.rmtree(trash, ignore_errors=True)


class VolumeWriter:
    """Write a new volume store plane by plane; publish on success, delete on failure.

    ``with VolumeWriter(path, shape, dtype, geometry) as w: w.write_plane(k, plane)``.
    Value range, histogram and content key are computed while writing. With ``partial``
    (a fixed path) the writer is resumable: an existing partial store there is reopened,
    planes written by other processes are added with :meth:`record`, and an interruption
    (Ctrl-C) keeps the partial store. ``levels`` is how the OME-Zarr levels are
    downsampled (``mean``; ``nearest`` for label volumes, see :mod:`~holostream.store.ngff`).
    """

    def __init__(self, path: str | Path, shape: tuple[int, int, int], dtype: np.dtype | str,
                 geometry: Geometry, *, modality: str | None = None,
                 provenance: Provenance | None = None, description: str = "",
                 overwrite: bool = False, compressor: str = DEFAULT_COMPRESSOR,
                 partial: str | Path | None = None, levels: str = "mean") -> None:
        self.final = locate(path)
        check_output(self.final, overwrite)
        self.shape = tuple(int(n) for n in shape)
        self.dtype = np.dtype(dtype)
        self.geometry = geometry
        self.modality = modality
        self.provenance = provenance or Provenance(format="unknown")
        self.description = description
        self.compressor = compressor
        self.resumable = partial is not None
        self.tmp = partial_path(self.final) if partial is None or \
            isinstance(self.final, Location) else Path(partial)
        self.scratch = self.tmp / "_scratch"
        self._written = np.zeros(self.shape[0], bool)
        self._digests: list[bytes] = [b""] * self.shape[0]
        self._hist = Histogram(self.dtype)
        self._group: zarr.Group | None = None
        self._data: zarr.Array | None = None
        self.levels = levels
        #: planes whose OME-Zarr level planes a task wrote (else: built in _finish)
        self._levels_done = np.zeros(self.shape[0], bool)
        self._pyramid: ngff.Pyramid | None = None  # levels of in-order write_plane calls
        self._sink: ngff.LevelSink | None = None
        self._levels_rebuild = False  # resumed without level arrays: one pass at the end

    def __enter__(self) -> VolumeWriter:
        if isinstance(self.tmp, Location) and not (self.resumable and interrupted(self.tmp)):
            self.tmp.rmtree()  # in place: the store --overwrite replaces, or a failed write
        if self.resumable and (self.tmp / "data" / "zarr.json").is_file():
            self._group = open_group(self.tmp, mode="r+")
            self._data = self._group["data"]  # type: ignore[assignment]
            # a partial store of an older holostream has no levels: all made at the end
            self._levels_rebuild = self._create_levels()
            return self
        self.tmp.mkdir(exist_ok=self.resumable)
        try:
            # a resumable partial store already holds the ingest's record and scratch
            self._group = open_group(self.tmp, mode="a" if self.resumable else "w",
                                     zarr_format=3)
            self._group.attrs["holostream"] = _marker("volume", complete=False)
            self._data = self._group.create_array(
                "data", shape=self.shape, chunks=(1, *self.shape[1:]), dtype=self.dtype,
                compressors=blosc(self.compressor, self.dtype.itemsize), fill_value=0,
                dimension_names=("z", "y", "x"), overwrite=self.resumable)
            self._create_levels()
        except BaseException:
            rmtree(self.tmp)
            raise
        return self

    def _create_levels(self) -> bool:
        assert self._group is not None
        created = ngff.create_levels(self._group, self.shape, self.dtype,
                                     blosc(self.compressor, self.dtype.itemsize), self.levels)
        self._pyramid = None
        shapes = ngff.level_shapes(self.shape)
        if len(shapes) > 1:
            self._sink = ngff.LevelSink([self._group[f"{ngff.LEVEL_GROUP}/{level}"]
                                         for level in range(1, len(shapes))])
            self._pyramid = ngff.Pyramid(shapes, self.levels, self._sink)
        return created

    def write_plane(self, k: int, plane: np.ndarray) -> None:
        """Store plane ``k`` (in any order)."""
        given = plane
        plane = np.ascontiguousarray(plane, dtype=self.dtype)
        if plane.shape != self.shape[1:]:
            raise StoreError(f"plane {k} has shape {plane.shape}, expected {self.shape[1:]}",
                             self.final)
        assert self._data is not None
        try:
            self._data[k] = plane
        except OSError as exc:
            raise StoreError(f"cannot write plane {k}: {exc.strerror or exc}", self.final) from exc
        self._digests[k] = plane_digest(plane)
        self._hist.add(plane)
        self._written[k] = True
        if self._pyramid is not None:  # levels stream while planes come in order
            if self._pyramid.pushed == k:
                self._pyramid.push(plane.copy() if plane is given else plane)
            else:
                self._pyramid = None

    def record(self, k0: int, digests: list[bytes], hist: Histogram,
               levels: bool = False) -> None:
        """Count planes ``k0 .. k0 + len(digests) - 1`` that a task wrote into ``data``
        itself: their digests and their part of the histogram; ``levels``: the task also
        wrote their OME-Zarr level planes (:class:`~holostream.store.ngff.TaskLevels`)."""
        for i, d in enumerate(digests):
            self._digests[k0 + i] = d
        self._written[k0:k0 + len(digests)] = True
        self._levels_done[k0:k0 + len(digests)] = levels
        self._pyramid = None
        self._hist.merge(hist)

    @property
    def histogram(self) -> Histogram:
        """The histogram so far (a caller may fill its fixed bins for float data)."""
        return self._hist

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if self.resumable and isinstance(exc, KeyboardInterrupt | Interrupted):
            return  # keep the finished planes: the same command resumes
        if exc_type is not None:
            rmtree(self.tmp)
            return
        try:
            self._finish()
        except BaseException:
            rmtree(self.tmp)
            raise

    def _finish(self) -> None:
        if not self._written.all():
            missing = np.flatnonzero(~self._written)
            raise StoreError(f"{missing.size} planes were not written (first: {missing[0]})",
                             self.final)
        assert self._group is not None and self._data is not None
        if self._hist.needs_second_pass and self._hist.binned is None:
            self._hist.start_fixed()
            for k in range(self.shape[0]):
                self._hist.add_fixed(self._data[k])
        self._finish_levels()
        for entry in WORK_ENTRIES:
            path = self.tmp / entry
            if path.is_dir():
                rmtree(path)
            else:
                path.unlink(missing_ok=True)
        key = content_key(self.shape, self.dtype, self.geometry, self._digests)
        self._data.attrs.update({"key": key, "complete": True})
        attrs = {
            **self.geometry.to_attrs(),
            "shape": list(self.shape),
            "dtype": self.dtype.name,
            "modality": self.modality,
            "description": self.description,
            "value_range": [self._hist.lo, self._hist.hi],
            "histogram": self._hist.to_attrs(),
            "provenance": self.provenance.to_attrs(),
            "content_key": key,
            "compressor": self.compressor,
        }
        self._group.attrs.update(attrs)
        self._group.attrs["ome"] = ngff.image_metadata(self.final.name, self.shape,
                                                       self.geometry, self.levels)
        self._group.attrs["holostream"] = _marker("volume", complete=True)
        publish(self.tmp, self.final)

    def _finish_levels(self) -> None:
        """The OME-Zarr levels: the in-order stream's last planes, or every level in one
        pass over ``data`` when neither that stream nor the tasks wrote them all."""
        if self._pyramid is not None and self._pyramid.pushed == self.shape[0]:
            assert self._sink is not None
            self._pyramid.flush()
            self._sink.flush()
        elif ngff.task_multiple(self.shape) > 1 and (self._levels_rebuild
                                                     or not self._levels_done.all()):
            assert self._data is not None
            ngff.build_levels(self.tmp, self._data)
        self._pyramid = None


@dataclass
class ArrayStatus:
    """One array of a store: present, and current against its inputs' keys."""

    name: str
    shape: tuple[int, ...]
    dtype: str
    key: str | None
    current: bool
    reason: str = ""


class VolumeStore:
    """An open, complete volume store. Read planes or row bands of its arrays."""

    def __init__(self, path: str | Path | Location, mode: str = "r") -> None:
        self.path = locate(path)
        self.group = _open_checked(self.path, "volume", mode)
        self.attrs: dict[str, Any] = dict(self.group.attrs)
        missing = [k for k in ("spacing", "content_key", "histogram", "value_range")
                   if k not in self.attrs]
        if missing:
            raise StoreError(f"damaged volume store: attribute(s) {', '.join(missing)} missing",
                             self.path)
        try:
            self.geometry = Geometry.from_attrs(self.attrs)
        except (KeyError, TypeError, ValueError) as exc:
            raise StoreError(f"damaged volume store: bad geometry ({exc})", self.path) from None
        self.data = self.array("data")

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.data.shape)  # type: ignore[return-value]

    @property
    def dtype(self) -> np.dtype:
        return self.data.dtype

    @property
    def spacing(self) -> tuple[float, float, float]:
        return self.geometry.spacing

    @property
    def content_key(self) -> str:
        return str(self.attrs["content_key"])

    def array(self, name: str) -> zarr.Array:
        """The named array; :class:`StoreError` if absent."""
        try:
            arr = self.group[name]
        except KeyError:
            raise StoreError(f"the store has no {name!r} array", self.path) from None
        if not isinstance(arr, zarr.Array):
            raise StoreError(f"{name!r} is not an array", self.path)
        return arr

    def has(self, name: str) -> bool:
        return (self.path / name / "zarr.json").is_file()

    def read_plane(self, k: int, name: str = "data") -> np.ndarray:
        """Plane ``k`` of an array (``(Y, X)`` or ``(Y, X, 3)`` for gradients)."""
        arr = self.data if name == "data" else self.array(name)
        if not 0 <= k < arr.shape[0]:
            raise StoreError(f"plane {k} is outside 0..{arr.shape[0] - 1}", self.path)
        return np.asarray(arr[k])

    def read_band(self, k: int, y0: int, y1: int, name: str = "data") -> np.ndarray:
        """Rows ``y0:y1`` of plane ``k``."""
        arr = self.data if name == "data" else self.array(name)
        if not 0 <= k < arr.shape[0]:
            raise StoreError(f"plane {k} is outside 0..{arr.shape[0] - 1}", self.path)
        if not 0 <= y0 < y1 <= arr.shape[1]:
            raise StoreError(f"rows {y0}:{y1} are not a band of 0..{arr.shape[1]}", self.path)
        return np.asarray(arr[k, y0:y1])

    def key_of(self, name: str) -> str | None:
        """The content key of an array (``data``: the content key of the store)."""
        if name == "data":
            return self.content_key
        if not self.has(name):
            return None
        return self.array(name).attrs.get("key")

    def status(self) -> list[ArrayStatus]:
        """Every array with whether it is current: a derived array records its inputs'
        keys (``inputs``) and is stale when any input's key has changed since, or when an
        input is itself stale."""
        names = [n for n in self.group.array_keys() if not n.startswith("_")]
        attrs = {n: dict(self.array(n).attrs) for n in names}
        verdict: dict[str, tuple[bool, str]] = {}

        def judge(name: str, seen: tuple[str, ...] = ()) -> tuple[bool, str]:
            if name in verdict:
                return verdict[name]
            if name not in attrs or name in seen:
                return False, f"{name} missing"
            a = attrs[name]
            result = (True, "") if a.get("complete", name == "data") else (False, "incomplete")
            for inp, key in a.get("inputs", {}).items():
                if self.key_of(inp) != key:
                    result = (False, f"stale: {inp} changed")
                elif not judge(inp, (*seen, name))[0]:
                    result = (False, f"stale: {inp} is stale")
            verdict[name] = result
            return result

        out = []
        for name in sorted(names, key=_array_order):
            arr = self.array(name)
            current, reason = judge(name)
            out.append(ArrayStatus(name, tuple(arr.shape), str(arr.dtype),
                                   attrs[name].get("key"), current, reason))
        return out


def _array_order(name: str) -> tuple[int, str]:
    order = ["data", "gradient", "opacity", "occupancy"]
    return (order.index(name) if name in order else len(order), name)


def _open_checked(path: Path | Location, kind: str, mode: str,
                  allow_incomplete: bool = False) -> zarr.Group:
    label = "volume store" if kind == "volume" else f"{kind} store"
    if not path.exists():
        if isinstance(path, Location):
            path.check_root()
        raise StoreError(f"no such {label}", path)
    if ".partial-" in path.name:
        raise StoreError(f"incomplete {label} (an interrupted write); run the stage again",
                         path)
    try:
        group = open_group(path, mode=mode)
    except Exception as exc:  # zarr raises several types for foreign folders
        raise StoreError(f"not a {label} (not a Zarr group: {type(exc).__name__})",
                         path) from None
    marker = group.attrs.get("holostream")
    expected = FORMAT if kind == "volume" else f"holostream-{kind}"
    if not isinstance(marker, dict) or marker.get("format") != expected:
        other = marker.get("format") if isinstance(marker, dict) else None
        if isinstance(other, str) and other.startswith("holostream-"):
            raise StoreError(f"not a {label}: it is a holostream "
                             f"{other.removeprefix('holostream-')} store", path)
        raise StoreError(f"not a {label} (a Zarr group holostream did not write)", path)
    if not marker.get("complete", False) and not allow_incomplete:
        raise StoreError(f"incomplete {label} (an interrupted write); run the stage again",
                         path)
    if int(marker.get("version", 0)) > FORMAT_VERSION:
        raise StoreError(f"{label} format version {marker.get('version')} is newer than "
                         f"this holostream ({FORMAT_VERSION})", path)
    return group


def open_volume(path: str | Path | Location, mode: str = "r") -> VolumeStore:
    """Open a complete volume store (``mode='r+'`` to add derived arrays)."""
    return VolumeStore(path, mode)
