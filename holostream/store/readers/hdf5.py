"""HDF5 datasets (``scan.h5:/path/to/dataset`` or ``--dataset``) through h5py.

Plane k is ``dataset[k]``. For a chunked dataset whose chunks span several planes,
the chunk cache is sized to hold one slab of chunks (when that is modest), so reading
front to back decompresses each chunk once. Spacing comes from the dataset attribute
``spacing`` (mm, z y x) or ``element_size_um`` (µm, z y x; ilastik / Fiji).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from holostream.errors import InputError
from holostream.store.limits import WINDOW_PLANES, check_volume_size
from holostream.store.readers._common import (
    ReaderSource,
    leading_singletons,
    resolve_spacing,
    split_inner_path,
    store_dtype,
)
from holostream.store.readers.options import ReaderOptions
from holostream.store.source import Geometry

#: a chunk slab is cached whole if it is at most this big (or WINDOW_PLANES planes)
SLAB_CACHE_BYTES = 64 << 20


def _h5py() -> Any:
    import h5py

    return h5py


class Hdf5Source(ReaderSource):
    """Planes of one HDF5 dataset; the file stays open until :meth:`close`."""

    def __init__(self, file: Any, dataset: Any, extra: int) -> None:
        self._file = file
        self._ds = dataset
        self._extra = extra

    def read_plane(self, k: int) -> np.ndarray:
        k = self._check_index(k)
        with self._lock:
            try:
                arr = self._ds[(0,) * self._extra + (k,)]
            except (OSError, ValueError) as exc:
                raise InputError(f"cannot read plane {k} of {self._ds.name} ({exc})",
                                 self._file.filename) from None
        return np.asarray(arr, dtype=self.dtype)

    def close(self) -> None:
        with self._lock:
            if self._file is not None and self._file.id.valid:
                self._file.close()


def _open_file(path: str, **cache: int) -> Any:
    h5py = _h5py()
    try:
        return h5py.File(path, "r", **cache)
    except FileNotFoundError:
        raise InputError("no such file", path) from None
    except OSError as exc:
        raise InputError(f"not a readable HDF5 file ({str(exc).splitlines()[0]})", path) from None


def volume_datasets(group: Any) -> list[str]:
    """Paths of the datasets under ``group`` that can be read as 3-D volumes."""
    h5py = _h5py()
    found: list[str] = []

    def visit(name: str, obj: Any) -> None:
        if isinstance(obj, h5py.Dataset) and obj.ndim >= 3 and \
                all(n == 1 for n in obj.shape[:-3]) and obj.dtype.kind in "uifb":
            found.append(obj.name)

    group.visititems(visit)
    return found


def _choose(f: Any, inner: str | None, path: str) -> Any:
    h5py = _h5py()
    if inner:
        obj = f.get(inner)
        if obj is None:
            listing = ", ".join(volume_datasets(f)) or "none"
            raise InputError(f"no dataset {inner!r} in the file (3-D datasets: {listing})", path)
        if isinstance(obj, h5py.Dataset):
            return obj
        group, where = obj, f" in group {obj.name}"
    else:
        group, where = f, ""
    names = volume_datasets(group)
    if len(names) == 1:
        return f[names[0]]
    if not names:
        raise InputError(f"no 3-D dataset{where} in the file", path)
    raise InputError(f"{len(names)} 3-D datasets{where}: choose one with file.h5:/path or "
                     f"--dataset ({', '.join(names)})", path)


def _attr_spacing(ds: Any) -> tuple[tuple[float, ...] | None, str | None]:
    for key, scale in (("spacing", 1.0), ("element_size_um", 1e-3)):
        if key in ds.attrs:
            try:
                vals = tuple(float(v) * scale for v in np.ravel(ds.attrs[key]))
            except (TypeError, ValueError):
                continue
            if len(vals) >= 3:
                return vals[-3:], key
    return None, None


def open_hdf5(path: str, options: ReaderOptions) -> Hdf5Source:
    """Open one 3-D dataset of an HDF5 file as a plane source."""
    file_part, inner = split_inner_path(path)
    if inner and options.dataset and inner.strip("/") != options.dataset.strip("/"):
        raise InputError(f"dataset {inner!r} in the path disagrees with --dataset "
                         f"{options.dataset!r}", file_part)
    inner = inner or options.dataset
    f = _open_file(file_part)
    try:
        ds = _choose(f, inner, file_part)
        extra = leading_singletons(ds.shape, f"{file_part}:{ds.name}")
        shape = tuple(int(n) for n in ds.shape[extra:])
        notes: list[str] = []
        dtype = store_dtype(ds.dtype, f"{file_part}:{ds.name}", notes)
        check_volume_size(shape, ds.dtype, f"{file_part}:{ds.name}", options.out_dir)
        name = ds.name
        cache = _slab_cache(ds, shape)
        if cache:
            f.close()
            f = _open_file(file_part, **cache)
            ds = f[name]
        elif ds.chunks and ds.chunks[extra] > 1:
            notes.append(f"chunks {ds.chunks} span several planes and a slab of them is too "
                         "big to cache: each plane read decompresses whole chunks")
        file_spacing, key = _attr_spacing(ds)
        spacing = resolve_spacing(options, file_spacing, notes, "the dataset's attributes",
                                  field=f"attribute {key!r}" if key else None,
                                  where=f"{file_part}:{name}")
    except BaseException:
        f.close()
        raise
    src = Hdf5Source(f, ds, extra)
    src._setup(fmt="hdf5", shape=shape, dtype=dtype, geometry=Geometry(spacing=spacing),
               files=[file_part], notes=notes,
               params={"dataset": name, "spacing": list(spacing),
                       "chunks": None if ds.chunks is None else list(ds.chunks),
                       "compression": ds.compression},
               description=f"HDF5 {Path(file_part).name}:{name} "
                           f"({'x'.join(map(str, shape))} {np.dtype(ds.dtype).name})")
    return src


def _slab_cache(ds: Any, shape: tuple[int, ...]) -> dict[str, int]:
    """h5py chunk-cache settings holding one slab of chunks, or {} if not needed."""
    if ds.chunks is None:
        return {}
    cz, cy, cx = (int(c) for c in ds.chunks[-3:])
    if cz <= 1 and cy * cx * ds.dtype.itemsize <= (1 << 20):
        return {}
    nchunks = math.ceil(shape[1] / cy) * math.ceil(shape[2] / cx)
    slab = nchunks * cz * cy * cx * ds.dtype.itemsize
    plane = shape[1] * shape[2] * ds.dtype.itemsize
    budget = min(max(SLAB_CACHE_BYTES, WINDOW_PLANES * plane),
                 psutil.virtual_memory().available // 8)
    if slab > budget:
        return {}
    return {"rdcc_nbytes": int(slab + (1 << 20)), "rdcc_nslots": int(_prime_above(nchunks * 20)),
            "rdcc_w0": 1}


def _prime_above(n: int) -> int:
    n = max(int(n), 521)
    while any(n % d == 0 for d in range(2, int(n ** 0.5) + 1)):
        n += 1
    return n
