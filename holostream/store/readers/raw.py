"""Headerless binary volumes: one file holding every plane (``raw``), or a numbered
series of files holding one plane each (``raw-slices``, e.g. ``quarter.1 … quarter.93``).

Nothing in such files says their shape or type: the user gives ``--shape`` and
``--dtype`` (and optionally byte order, header bytes, spacing). Planes are read with
seek + readinto, one at a time.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import BinaryIO

import numpy as np

from holostream.errors import InputError, ParameterError
from holostream.store.limits import check_volume_size
from holostream.store.positions import check_positions
from holostream.store.readers._common import (
    ReaderSource,
    parse_dtype,
    resolve_spacing,
    store_dtype,
    with_byte_order,
)
from holostream.store.readers.options import ReaderOptions
from holostream.store.source import Geometry

#: plane k → (file, byte offset of the plane in it)
Locator = Callable[[int], tuple[Path, int]]


class RawPlaneSource(ReaderSource):
    """Planes stored uncompressed at known offsets in one or several files.

    ``disk_dtype`` carries the byte order on disk; planes come back in native order.
    Also used by the MetaImage reader."""

    def __init__(self, disk_dtype: np.dtype, locate: Locator) -> None:
        self._disk_dtype = np.dtype(disk_dtype)
        self._locate = locate
        self._fh: BinaryIO | None = None
        self._fh_path: Path | None = None

    def read_plane(self, k: int) -> np.ndarray:
        k = self._check_index(k)
        path, offset = self._locate(k)
        out = np.empty(self.shape[1:], dtype=self._disk_dtype)
        with self._lock:
            if self._fh_path != path:
                self.close()
                try:
                    self._fh = open(path, "rb")  # noqa: SIM115 - kept open across reads
                except OSError as exc:
                    raise InputError(f"cannot open ({exc.strerror})", path) from None
                self._fh_path = path
            assert self._fh is not None
            self._fh.seek(offset)
            got = self._fh.readinto(memoryview(out).cast("B"))
        if got != out.nbytes:
            raise InputError(f"truncated: plane {k} needs {out.nbytes} bytes at offset "
                             f"{offset}, file has {got}", path)
        if out.dtype != self.dtype:
            out = out.astype(self.dtype)
        return out

    def close(self) -> None:
        with self._lock:
            if self._fh is not None:
                self._fh.close()
            self._fh = None
            self._fh_path = None


def _shape_option(shape: Sequence[int] | None, n: int | tuple[int, ...], path: str,
                  form: str) -> tuple[int, ...]:
    ns = (n,) if isinstance(n, int) else n
    if shape is None:
        raise InputError(f"the volume shape is not in the file: give it with --shape {form}",
                         path)
    try:
        s = tuple(int(v) for v in shape)
    except (TypeError, ValueError):
        raise ParameterError(f"--shape {shape!r} is not a list of integers") from None
    if len(s) not in ns or any(v <= 0 for v in s):
        raise ParameterError(f"--shape {list(s)} must be {form} (positive integers)")
    return s


def _file_size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError as exc:
        raise InputError(f"cannot read ({exc.strerror})", path) from None


def open_raw(path: str, options: ReaderOptions) -> RawPlaneSource:
    """One headerless file of ``Z × Y × X`` values (``--shape Z,Y,X --dtype …``)."""
    p = Path(path)
    if not p.is_file():
        raise InputError("no such file", path)
    shape = _shape_option(options.shape, 3, path, "Z,Y,X")
    disk = with_byte_order(parse_dtype(options.dtype, path), options.byte_order)
    header = int(options.header_bytes or 0)
    if header < 0:
        raise ParameterError(f"--header-bytes {header} must be >= 0")
    notes: list[str] = []
    dtype = store_dtype(disk, path, notes)
    check_volume_size(shape, disk, path, options.out_dir)
    plane = shape[1] * shape[2] * disk.itemsize
    need = header + shape[0] * plane
    size = _file_size(p)
    if size < need:
        raise InputError(f"truncated: expected {need} bytes, file has {size} ({header} "
                         f"header + {'x'.join(map(str, shape))} {disk.name})", path)
    if size > need:
        notes.append(f"{size - need} bytes after the declared volume ignored")
    spacing = resolve_spacing(options, None, notes, "a raw file")
    src = RawPlaneSource(disk, lambda k: (p, header + k * plane))
    src._setup(fmt="raw", shape=shape, dtype=dtype, geometry=Geometry(spacing=spacing),
               files=[p], notes=notes,
               params={"shape": list(shape), "dtype": disk.name, "byte_order": _order(disk),
                       "header_bytes": header, "spacing": list(spacing)},
               description=f"raw file {p.name} ({'x'.join(map(str, shape))} {disk.name})")
    return src


def _order(dt: np.dtype) -> str:
    big = dt.byteorder == ">" or (dt.byteorder == "=" and not np.little_endian)
    return "big" if big else "little"


# ------------------------------------------------------------------- numbered series

class RepeatedNumbers(InputError):
    """A numbered slice series in which one number names two files (``a.1``, ``a.01``)."""


_NUMBERED = re.compile(r"^(?P<stem>.*?)(?P<num>\d+)(?P<ext>\.[A-Za-z][A-Za-z0-9]*)?$")


def numbered_series(path: str) -> tuple[Path, str, str, dict[int, Path]]:
    """Find the numbered files meant by ``path`` (a folder, a prefix such as
    ``…/quarter`` or one member ``…/quarter.1``): ``(folder, stem, ext, {n: file})``.

    Raises :class:`InputError` if there is none or the choice is ambiguous."""
    p = Path(path)
    if p.is_dir():
        folder, want_stem, want_ext = p, None, None
    elif p.is_file():
        m = _NUMBERED.match(p.name)
        if m is None:
            raise InputError("file name does not end in a slice number", path)
        folder, want_stem, want_ext = p.parent, m["stem"], m["ext"] or ""
    else:
        folder, want_stem, want_ext = p.parent, p.name, None
        if not folder.is_dir():
            raise InputError("no such file or folder", path)
    groups: dict[tuple[str, str], dict[int, list[Path]]] = {}
    for f in folder.iterdir():
        m = _NUMBERED.match(f.name)
        if m is None or not f.is_file():
            continue
        stem, ext = m["stem"], m["ext"] or ""
        if want_ext is not None and ext != want_ext:
            continue
        # a prefix "…/quarter" matches "quarter1", "quarter.1", "quarter_1", "quarter-1"
        prefix_ok = want_ext is None and stem[:-1] == want_stem and stem[-1:] in "._-"
        if want_stem is not None and stem != want_stem and not prefix_ok:
            continue
        groups.setdefault((stem, ext), {}).setdefault(int(m["num"]), []).append(f)
    if not groups:
        raise InputError("no numbered slice files found (e.g. name.1, name.2, …)", path)
    ranked = sorted(groups.items(), key=lambda kv: -len(kv[1]))
    if len(ranked) > 1 and len(ranked[0][1]) == len(ranked[1][1]):
        names = ", ".join(f"{s}N{e}" for (s, e), _ in ranked[:4])
        raise InputError(f"several numbered series of equal length ({names}); "
                         "give the prefix of one", path)
    (stem, ext), members = ranked[0]
    repeated = sorted((n, files) for n, files in members.items() if len(files) > 1)
    if repeated:
        shown = "; ".join(f"{n} ({', '.join(sorted(f.name for f in files))})"
                          for n, files in repeated[:3])
        more = f"; and {len(repeated) - 3} more" if len(repeated) > 3 else ""
        what = "number repeats" if len(repeated) == 1 else "numbers repeat"
        raise RepeatedNumbers(f"numbered slice files {stem}N{ext}: slice {what} "
                              f"(e.g. a zero-padded and a plain name): {shown}{more}", folder)
    return folder, stem, ext, {n: files[0] for n, files in members.items()}


def open_raw_slices(path: str, options: ReaderOptions) -> RawPlaneSource:
    """A numbered series of headerless files, one plane each, ordered by number."""
    folder, stem, ext, members = numbered_series(path)
    numbers = sorted(members)
    first, last = numbers[0], numbers[-1]
    missing = sorted(set(range(first, last + 1)) - set(numbers))
    if missing and not options.allow_gaps:
        shown = ", ".join(f"{stem}{n}{ext}" for n in missing[:5])
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        raise InputError(f"series {stem}{first}{ext} … {stem}{last}{ext} is missing "
                         f"slice {missing[0]} ({shown}{more}); allow gaps (--allow-gaps) "
                         "to resample across them", folder)
    files = [members[n] for n in numbers]
    size0 = _file_size(files[0])
    shape_opt = _shape_option(options.shape, (2, 3), str(files[0]),
                              f"Y,X (each file is {size0} bytes)")
    if len(shape_opt) == 3 and shape_opt[0] != len(files):
        raise InputError(f"--shape asks for {shape_opt[0]} planes but the series has "
                         f"{len(files)} files ({files[0].name} … {files[-1].name})", folder)
    shape = (len(files), *shape_opt[-2:])
    disk = with_byte_order(parse_dtype(options.dtype, files[0]), options.byte_order)
    header = int(options.header_bytes or 0)
    if header < 0:
        raise ParameterError(f"--header-bytes {header} must be >= 0")
    notes: list[str] = []
    dtype = store_dtype(disk, files[0], notes)
    check_volume_size(shape, disk, folder, options.out_dir)
    need = header + shape[1] * shape[2] * disk.itemsize
    for f in files:
        size = _file_size(f)
        if size != need:
            what = "truncated" if size < need else "wrong size"
            raise InputError(f"{what}: expected {need} bytes, file has {size} ({header} "
                             f"header + {shape[1]}x{shape[2]} {disk.name})", f)
    spacing = resolve_spacing(options, None, notes, "raw slice files")
    positions: tuple[float, ...] | None = None
    if missing:  # allowed: plane k lies at (its number - the first) × the slice spacing
        positions = tuple(float((n - first) * spacing[0]) for n in numbers)
        gap_note = check_positions(positions, folder, True, [f.name for f in files])
        if gap_note:
            notes.append(gap_note)
    src = RawPlaneSource(disk, lambda k: (files[k], header))
    src._setup(fmt="raw-slices", shape=shape, dtype=dtype,
               geometry=Geometry(spacing=spacing, positions=positions),
               files=files, notes=notes,
               params={"shape": list(shape), "dtype": disk.name, "byte_order": _order(disk),
                       "header_bytes": header, "spacing": list(spacing),
                       "series": f"{stem}{{{first}..{last}}}{ext}",
                       **({"missing": missing} if missing else {})},
               description=f"{len(files)} raw slices {stem}{first}{ext} … {stem}{last}{ext} "
                           f"({shape[1]}x{shape[2]} {disk.name})")
    return src
