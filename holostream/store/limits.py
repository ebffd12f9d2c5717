"""Sanity checks made before allocating anything a header asks for."""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import numpy as np
import psutil

from holostream.errors import InputError

#: more planes than any scanner makes, more voxels per side than any display shows
MAX_EXTENT = 1 << 17
#: planes a streaming stage may hold at once (readers, sliding windows, write buffers)
WINDOW_PLANES = 8


def check_volume_size(shape: tuple[int, ...], dtype: np.dtype | str, where: str | Path,
                      out_dir: str | Path | None = None) -> None:
    """Refuse a declared volume whose planes would not fit in memory or whose whole
    would not fit on the output disk. Raises :class:`InputError` naming ``where``."""
    if len(shape) != 3 or any(int(n) <= 0 for n in shape):
        raise InputError(f"declared shape {tuple(shape)} is not a 3-D volume", where)
    if any(int(n) > MAX_EXTENT for n in shape):
        raise InputError(f"declared shape {tuple(shape)} exceeds {MAX_EXTENT} voxels a side", where)
    itemsize = np.dtype(dtype).itemsize
    plane = int(shape[1]) * int(shape[2]) * max(itemsize, 4)
    avail = psutil.virtual_memory().available
    if plane * WINDOW_PLANES > avail:
        raise InputError(
            f"declared plane of {shape[1]} x {shape[2]} needs {_size(plane * WINDOW_PLANES)} "
            f"for its working window, more than the {_size(avail)} of memory available", where)
    if out_dir is not None:
        total = math.prod(int(n) for n in shape) * itemsize
        free = disk_free(out_dir)
        if total > free:
            raise InputError(
                f"declared volume {tuple(shape)} of {np.dtype(dtype).name} is {_size(total)}, "
                f"more than the {_size(free)} free on the output disk", where)


def disk_free(path: str | Path) -> int:
    """Free bytes on the disk that holds ``path`` (or its nearest existing parent)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return shutil.disk_usage(p).free


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


def human_size(n: float) -> str:
    """``1536`` → ``'1.5 KiB'``."""
    return _size(n)


def parse_byte_size(text: str) -> int:
    """``'1GiB'``, ``'512MB'``, ``'200M'``, ``'1e9'`` → bytes."""
    t = text.strip().replace(" ", "")
    units = {"": 1, "B": 1, "K": 1 << 10, "KB": 10**3, "KIB": 1 << 10, "M": 1 << 20,
             "MB": 10**6, "MIB": 1 << 20, "G": 1 << 30, "GB": 10**9, "GIB": 1 << 30,
             "T": 1 << 40, "TB": 10**12, "TIB": 1 << 40}
    num = t.rstrip("BbKkMmGgTtIi")
    unit = t[len(num):].upper()
    try:
        value = float(num)
    except ValueError:
        value = -1
    if unit not in units or value <= 0:
        from holostream.errors import ParameterError
        raise ParameterError(f"cannot read {text!r} as a size (use e.g. 512MiB, 2GiB)")
    return int(value * units[unit])


def cpu_count() -> int:
    return os.cpu_count() or 1
