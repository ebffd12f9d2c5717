"""NumPy ``.npy`` files, memory-mapped read-only (``np.load(mmap_mode='r')``); plane k is
copied out of ``array[k]``. The header is checked before mapping anything."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from holostream.errors import InputError
from holostream.store.limits import check_volume_size
from holostream.store.readers._common import (
    ReaderSource,
    leading_singletons,
    resolve_spacing,
    store_dtype,
)
from holostream.store.readers.options import ReaderOptions
from holostream.store.source import Geometry


class NpySource(ReaderSource):
    """Planes of a memory-mapped ``.npy`` array."""

    def __init__(self, array: np.ndarray, extra: int) -> None:
        self._array = array
        self._extra = extra

    def read_plane(self, k: int) -> np.ndarray:
        k = self._check_index(k)
        return np.array(self._array[(0,) * self._extra + (k,)], dtype=self.dtype, order="C")

    def close(self) -> None:
        """Drop the map (it closes when the last view of it goes)."""
        self._array = None  # type: ignore[assignment]


def read_npy_header(path: Path) -> tuple[tuple[int, ...], np.dtype, bool, int]:
    """``(shape, dtype, fortran_order, data_offset)`` of a ``.npy`` file."""
    fmt = np.lib.format
    try:
        with path.open("rb") as f:
            version = fmt.read_magic(f)
            if version == (1, 0):
                shape, fortran, dtype = fmt.read_array_header_1_0(f)
            elif version == (2, 0):
                shape, fortran, dtype = fmt.read_array_header_2_0(f)
            else:  # version 3 (utf-8 field names): only the private reader handles it
                shape, fortran, dtype = fmt._read_array_header(f, version)
            offset = f.tell()
    except FileNotFoundError:
        raise InputError("no such file", path) from None
    except (ValueError, OSError, SyntaxError, TypeError) as exc:
        raise InputError(f"not a readable .npy file ({exc})", path) from None
    return tuple(int(n) for n in shape), np.dtype(dtype), bool(fortran), offset


def open_npy(path: str, options: ReaderOptions) -> NpySource:
    """Open a 3-D ``.npy`` array as a plane source."""
    p = Path(path)
    full_shape, disk, fortran, offset = read_npy_header(p)
    extra = leading_singletons(full_shape, p)
    shape = full_shape[extra:]
    notes: list[str] = []
    if disk.hasobject:
        raise InputError("array holds Python objects, not numbers", p)
    dtype = store_dtype(disk, p, notes)
    check_volume_size(shape, disk, p, options.out_dir)
    need = offset + int(np.prod(full_shape, dtype=np.int64)) * disk.itemsize
    size = p.stat().st_size
    if size < need:
        raise InputError(f"truncated: expected {need} bytes, file has {size}", p)
    if fortran:
        notes.append("Fortran-ordered array: each plane read touches the whole file "
                     "(re-save in C order for speed)")
    try:
        array = np.load(p, mmap_mode="r", allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise InputError(f"cannot map the array ({exc})", p) from None
    spacing = resolve_spacing(options, None, notes, "a .npy file")
    src = NpySource(array, extra)
    src._setup(fmt="npy", shape=shape, dtype=dtype, geometry=Geometry(spacing=spacing),
               files=[p], notes=notes, params={"spacing": list(spacing)},
               description=f"NumPy array {p.name} ({'x'.join(map(str, shape))} {disk.name})")
    return src
