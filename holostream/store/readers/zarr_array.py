"""Zarr arrays (v2 or v3): an array, a group plus ``--dataset`` (or ``store.zarr:/path``),
an OME-Zarr image (level 0), or a holostream volume store (its ``data`` array, with
spacing, origin and axes from the group's attributes).

Plane k is ``array[k]``. When chunks span several planes, the reader keeps the current
slab of chunk-aligned planes (if it is small) so that front-to-back reading
decompresses each chunk once.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from holostream.errors import InputError
from holostream.store.limits import WINDOW_PLANES, check_volume_size
from holostream.store.readers._common import (
    ReaderSource,
    leading_singletons,
    resolve_spacing,
    split_inner_path,
    store_dtype,
)
from holostream.store.readers.omezarr import open_level, parse_multiscales
from holostream.store.readers.options import ReaderOptions
from holostream.store.source import Geometry

#: a slab of chunk-aligned planes is cached if at most this big (or WINDOW_PLANES planes)
SLAB_CACHE_BYTES = 64 << 20


def _zarr() -> Any:
    import zarr

    return zarr


class ZarrSource(ReaderSource):
    """Planes of a Zarr array, with a one-slab cache for chunks deeper than a plane."""

    def __init__(self, array: Any, extra: int, slab: int, where: str) -> None:
        self._array = array
        self._extra = extra
        self._slab = slab  # planes per cached slab (1 = no cache)
        self._cached: tuple[int, np.ndarray] | None = None
        self._where = where

    def _read(self, sel: slice | int) -> np.ndarray:
        try:
            return np.asarray(self._array[(0,) * self._extra + (sel,)])
        except Exception as exc:  # missing codec, corrupt or missing chunk file ...
            raise InputError(f"cannot read planes {sel} ({exc})", self._where) from None

    def read_plane(self, k: int) -> np.ndarray:
        k = self._check_index(k)
        if self._slab <= 1:
            return np.array(self._read(k), dtype=self.dtype)
        start = k - k % self._slab
        with self._lock:
            if self._cached is None or self._cached[0] != start:
                self._cached = None
                self._cached = (start, self._read(slice(start, start + self._slab)))
            block = self._cached[1]
        return np.array(block[k - start], dtype=self.dtype)

    def close(self) -> None:
        self._cached = None


def _open_node(path: str) -> Any:
    zarr = _zarr()
    try:
        return zarr.open(store=path, mode="r")
    except FileNotFoundError:
        if Path(path).exists():
            raise InputError("not a Zarr array or group (no zarr.json / .zarray / .zgroup)",
                             path) from None
        raise InputError("no such file or folder", path) from None
    except Exception as exc:
        raise InputError(f"not a readable Zarr array or group ({exc})", path) from None


def _volume_arrays(group: Any) -> list[str]:
    zarr = _zarr()
    return sorted(name for name, node in group.members(max_depth=None)
                  if isinstance(node, zarr.Array) and len(node.shape) >= 3
                  and all(n == 1 for n in node.shape[:-3]))


def open_zarr(path: str, options: ReaderOptions) -> ZarrSource:
    """Open a Zarr array (or the right array of a group) as a plane source."""
    zarr = _zarr()
    store_path, inner = split_inner_path(path)
    inner = (inner or options.dataset or "").strip("/") or None
    node = _open_node(store_path)
    notes: list[str] = []
    file_spacing: tuple[float, ...] | None = None
    file_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    geometry: Geometry | None = None
    modality: str | None = None
    kind = "Zarr array"
    ome = None
    if isinstance(node, zarr.Group):
        group, attrs = node, dict(node.attrs)
        if inner is not None:
            try:
                node = group[inner]
            except KeyError:
                listing = ", ".join(_volume_arrays(group)) or "none"
                raise InputError(f"no array {inner!r} in the group (3-D arrays: {listing})",
                                 store_path) from None
            if isinstance(node, zarr.Group):
                group, attrs = node, dict(node.attrs)
        if isinstance(node, zarr.Group):
            ome = parse_multiscales(attrs, store_path)
            ours = "data" in group and isinstance(group["data"], zarr.Array) \
                and "spacing" in attrs
            if ome is not None and (options.level is not None or not ours):  # a level
                node, kind, file_spacing, file_origin, geometry = open_level(
                    group, ome, options.level, store_path, attrs if ours else None, notes)
                modality = attrs.get("modality") if ours else None
            elif ours:
                node, kind = group["data"], "holostream volume store"
                try:
                    geometry = Geometry.from_attrs(attrs)
                except (KeyError, TypeError, ValueError) as exc:
                    raise InputError(f"volume store attributes are malformed ({exc})",
                                     store_path) from None
                modality = attrs.get("modality")
            else:
                names = _volume_arrays(group)
                if len(names) != 1:
                    what = f"{len(names)} 3-D arrays ({', '.join(names)})" if names \
                        else "no 3-D array"
                    raise InputError(f"group holds {what}: choose one with --dataset or "
                                     "store.zarr:/path", store_path)
                node = group[names[0]]
    if options.level is not None and ome is None:
        raise InputError("--level needs an OME-Zarr image (a group with 'multiscales')",
                         store_path)
    array = node
    where = f"{store_path}:{array.path}" if array.path else store_path
    extra = leading_singletons(array.shape, where)
    shape = tuple(int(n) for n in array.shape[extra:])
    disk = np.dtype(array.dtype)
    dtype = store_dtype(disk, where, notes)
    check_volume_size(shape, disk, where, options.out_dir)
    if file_spacing is None and geometry is None and "spacing" in array.attrs:
        try:
            file_spacing = tuple(float(v) for v in array.attrs["spacing"])[-3:]
        except (TypeError, ValueError):
            notes.append("array attribute 'spacing' is not numbers; ignored")
    if geometry is not None:
        spacing = resolve_spacing(options, geometry.spacing, notes, "the store attributes",
                                  field="spacing", where=where)
        geometry = geometry.with_(spacing=spacing)
    else:
        spacing = resolve_spacing(options, file_spacing, notes, "the Zarr attributes",
                                  field="spacing", where=where)
        geometry = Geometry(spacing=spacing, origin=file_origin)
    cz = int(array.chunks[extra])
    plane = shape[1] * shape[2] * disk.itemsize
    slab = 1
    if cz > 1:
        if cz * plane <= max(SLAB_CACHE_BYTES, WINDOW_PLANES * plane):
            slab = cz
        else:
            notes.append(f"chunks {tuple(array.chunks)} span {cz} planes, too many to cache: "
                         "each plane read decompresses whole chunks")
    root = Path(store_path)
    array_dir = root / array.path if array.path else root
    meta = [root / n for n in ("zarr.json", ".zgroup", ".zattrs")
            if array.path and (root / n).is_file()]  # the group's attributes, if used
    src = ZarrSource(array, extra, slab, where)
    src._setup(fmt="zarr", shape=shape, dtype=dtype, geometry=geometry, notes=notes,
               modality=modality if isinstance(modality, str) else None,
               files=meta if array_dir.is_dir() else [*meta, array_dir],
               dirs=[array_dir] if array_dir.is_dir() else [],
               params={"array": array.path or "/", "spacing": list(spacing),
                       **({"level": options.level} if options.level is not None else {}),
                       "zarr_format": int(array.metadata.zarr_format),
                       "chunks": list(array.chunks)},
               description=f"{kind} {root.name}{'/' + array.path if array.path else ''} "
                           f"({'x'.join(map(str, shape))} {disk.name})")
    return src
