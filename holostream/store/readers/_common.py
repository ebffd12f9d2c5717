"""Helpers shared by the readers: a base source with lazy provenance, dtype and
spacing rules, directory digests, natural sorting."""

from __future__ import annotations

import hashlib
import logging
import math
import re
import threading
import warnings
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from holostream.errors import InputError, ParameterError
from holostream.store.readers.options import ReaderOptions
from holostream.store.source import Geometry, PlaneSource, Provenance, Vec3, file_digest

log = logging.getLogger("holostream.readers")

#: the spacing used when neither the file nor the user gives one
DEFAULT_SPACING: Vec3 = (1.0, 1.0, 1.0)


class ReaderSource(PlaneSource):
    """Base of the readers here: common attributes, a lock, bounds checks and a
    provenance whose file digests are computed on first use (hashing a large scan
    costs a full read, so opening a file to inspect it stays cheap)."""

    #: the values' units (:mod:`holostream.store.units`; ``None``: raw or unknown)
    units: str | None = None
    #: whether the volume is a label map
    labels: bool = False

    def _setup(self, *, fmt: str, shape: Sequence[int], dtype: np.dtype | str,
               geometry: Geometry, files: Iterable[str | Path], params: dict[str, Any],
               notes: list[str], description: str, modality: str | None = None,
               dirs: Iterable[str | Path] = ()) -> None:
        self.shape = tuple(int(n) for n in shape)  # type: ignore[assignment]
        self.dtype = np.dtype(dtype)
        self.geometry = geometry
        self.modality = modality
        self.description = description
        self._lock = threading.RLock()
        self._prov_args = (fmt, [Path(f) for f in files], [Path(d) for d in dirs],
                           params, notes)
        self._provenance: Provenance | None = None

    @property  # type: ignore[override]
    def provenance(self) -> Provenance:
        if self._provenance is None:
            fmt, files, dirs, params, notes = self._prov_args
            digests = [file_digest(f) for f in files] + [dir_digest(d) for d in dirs]
            self._provenance = Provenance(format=fmt, files=digests, params=params,
                                          notes=list(notes))
        return self._provenance

    @provenance.setter
    def provenance(self, value: Provenance) -> None:
        self._provenance = value

    @property
    def notes(self) -> list[str]:
        """The provenance notes, without computing digests."""
        return self._prov_args[4]

    def _check_index(self, k: int) -> int:
        k = int(k)
        if not 0 <= k < self.shape[0]:
            raise IndexError(f"plane {k} out of range 0..{self.shape[0] - 1}")
        return k


class _Collect(logging.Handler):
    def __init__(self, into: list[str]) -> None:
        super().__init__(logging.NOTSET)
        self.into = into

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.into.append(record.getMessage())
        except Exception:  # a library's malformed log call must not stop a read
            self.into.append(str(record.msg))


@contextmanager
def library_messages(label: str, loggers: Sequence[str] = (),
                     notes: list[str] | None = None) -> Iterator[list[str]]:
    """Collect what a library says while the block runs (Python warnings and the
    records of its ``loggers``) instead of letting it reach stderr.

    The yielded list holds the messages, one line each, in order. When the block
    ends each distinct message is logged at debug level and, if ``notes`` is given,
    added to it once as ``"LABEL: message"``. Import the library before the block:
    handlers it adds on import would be kept. Blocks of different threads run one at a
    time (the loggers and warning filters they swap are global)."""
    with _LIBRARY_LOCK, _collecting(label, loggers, notes) as caught:
        yield caught


#: held while a block collects library messages: loggers' handlers and Python's warning
#: filters are process-wide, so two threads must not swap them at once
_LIBRARY_LOCK = threading.RLock()


@contextmanager
def _collecting(label: str, loggers: Sequence[str], notes: list[str] | None
                ) -> Iterator[list[str]]:
    caught: list[str] = []
    handler = _Collect(caught)
    saved = []
    for name in loggers:
        lg = logging.getLogger(name)
        saved.append((lg, lg.handlers[:], lg.propagate, lg.level))
        lg.handlers = [handler]
        lg.propagate = False
        lg.setLevel(logging.INFO)  # what the library reports, whatever our verbosity
    try:
        with warnings.catch_warnings(record=True) as warned:
            warnings.simplefilter("always")
            try:
                yield caught
            finally:
                caught.extend(str(w.message) for w in warned)
    finally:
        for lg, handlers, propagate, level in saved:
            lg.handlers = handlers
            lg.propagate = propagate
            lg.setLevel(level)
        lines = [" ".join(m.split()) for m in caught]
        caught[:] = [m for m in dict.fromkeys(lines) if m]
        for m in caught:
            log.debug("%s: %s", label, m)
            if notes is not None and f"{label}: {m}" not in notes:
                notes.append(f"{label}: {m}")


def dir_digest(path: str | Path) -> dict[str, Any]:
    """One digest over every file below ``path`` (relative names and contents, sorted),
    for directory formats such as Zarr: ``{"path", "bytes", "sha256", "files"}``."""
    root = Path(path)
    h = hashlib.sha256()
    total = count = 0
    for p in sorted(q for q in root.rglob("*") if q.is_file()):
        d = file_digest(p)
        h.update(f"{p.relative_to(root).as_posix()}\0{d['sha256']}\n".encode())
        total += d["bytes"]
        count += 1
    return {"path": str(root), "bytes": total, "sha256": h.hexdigest(), "files": count}


def store_dtype(dtype: np.dtype | str, where: str | Path, notes: list[str] | None = None
                ) -> np.dtype:
    """The native-byte-order dtype planes are returned in; refuses non-numeric data.

    Booleans become uint8 (noted)."""
    dt = np.dtype(dtype)
    if dt.kind == "b":
        if notes is not None:
            notes.append("boolean data read as uint8 0/1")
        return np.dtype(np.uint8)
    if dt.kind not in "uif" or dt.fields is not None or dt.subdtype is not None:
        raise InputError(f"data type {dt} is not a single-channel numeric type "
                         "(holostream reads integer and float scalars)", where)
    return dt.newbyteorder("=")


def parse_dtype(name: str | None, where: str | Path, option: str = "--dtype") -> np.dtype:
    """A numpy dtype from a user's name (``uint16``, ``<i2``, ``float32``)."""
    if name is None:
        raise InputError(f"the data type is not in the file: give it with {option} "
                         "(e.g. uint8, uint16, int16, float32)", where)
    try:
        dt = np.dtype(name)
    except TypeError as exc:
        raise ParameterError(f"{option} {name!r} is not a numpy data type ({exc})") from None
    if dt.kind not in "uifb" or dt.fields is not None or dt.subdtype is not None:
        raise ParameterError(f"{option} {name!r} is not a numeric scalar type")
    return dt


def with_byte_order(dt: np.dtype, byte_order: str) -> np.dtype:
    """``dt`` in ``"little"``/``"big"``/``"native"`` order (one-byte types unchanged)."""
    order = {"little": "<", "big": ">", "native": "=", "<": "<", ">": ">", "=": "="}.get(
        str(byte_order).lower())
    if order is None:
        raise ParameterError(f"byte order {byte_order!r} must be 'little' or 'big'")
    return dt if dt.itemsize == 1 else dt.newbyteorder(order)


#: the option that gives a reader the voxel spacing (``--spacing`` is the resampling target)
SPACING_OPTION = "--input-spacing"


def check_spacing(spacing: Sequence[float], option: str = SPACING_OPTION) -> Vec3:
    """Three positive finite floats, else :class:`ParameterError` naming ``option``."""
    try:
        s = tuple(float(v) for v in spacing)
    except (TypeError, ValueError):
        raise ParameterError(f"{option} {spacing!r} is not three numbers (SZ,SY,SX mm)"
                             ) from None
    if len(s) != 3 or not all(math.isfinite(v) and v > 0 for v in s):
        shown = ",".join(f"{v:g}" for v in s)
        raise ParameterError(f"{option} {shown} must be three positive numbers (SZ,SY,SX mm)")
    return s  # type: ignore[return-value]


def resolve_spacing(options: ReaderOptions, from_file: Sequence[float] | None,
                    notes: list[str], what: str = "the file", field: str | None = None,
                    where: str | Path | None = None) -> Vec3:
    """``options.spacing`` if given, else the file's spacing, else 1 mm (noted).

    ``from_file`` is ``(sz, sy, sx)`` as the header gives it (``field`` names the
    header field, in the file's own order); a value that is not a positive finite
    number (NaN, 0, negative) is refused with :class:`InputError` naming ``field`` and
    ``where``, rather than silently replaced: the user gives ``--input-spacing``."""
    if options.spacing is not None:
        s = check_spacing(options.spacing)
        if from_file is not None and not np.allclose(s, from_file, equal_nan=True):
            notes.append(f"spacing {list(s)} mm given by the user overrides "
                         f"{[float(v) for v in from_file]} mm from {what}")
        return s
    if from_file is not None:
        try:
            vals = [float(v) for v in from_file]
        except (TypeError, ValueError):
            vals = []
        if len(vals) == 3 and all(math.isfinite(v) and v > 0 for v in vals):
            return tuple(vals)  # type: ignore[return-value]
        shown = " ".join(f"{v:g}" for v in vals) if vals else repr(list(from_file))
        name = field or "the spacing"
        raise InputError(f"{name} ({shown}) in {what} is not a positive voxel spacing in mm; "
                         f"give the spacing with {SPACING_OPTION} SZ,SY,SX", where)
    notes.append(f"voxel spacing not in {what}; assumed 1 mm (give it with {SPACING_OPTION})")
    return DEFAULT_SPACING


def leading_singletons(shape: Sequence[int], where: str | Path) -> int:
    """How many leading size-1 axes a stored array has beyond 3-D; refuses other shapes."""
    shape = tuple(int(n) for n in shape)
    extra = len(shape) - 3
    if extra < 0 or any(n != 1 for n in shape[:extra]):
        raise InputError(f"array of shape {shape} is not a 3-D volume", where)
    return extra


_DIGITS = re.compile(r"(\d+)")


def natural_key(name: str) -> list[Any]:
    """Sort key that orders embedded numbers numerically (``a2`` before ``a10``)."""
    return [(0, int(t), t) if t.isdigit() else (1, 0, t.lower()) for t in _DIGITS.split(name)]


def unit_to_mm(unit: str | None) -> float | None:
    """Millimetres per ``unit`` (``'um'``, ``'micron'``, ``'cm'``, ``'inch'`` ...), or None."""
    if unit is None:
        return None
    u = str(unit).strip().lower().replace("\\u00b5", "u").replace("µ", "u").replace("μ", "u")
    table = {"mm": 1.0, "millimeter": 1.0, "millimetre": 1.0, "um": 1e-3, "micron": 1e-3,
             "microns": 1e-3, "micrometer": 1e-3, "micrometre": 1e-3, "nm": 1e-6,
             "nanometer": 1e-6, "nanometre": 1e-6, "cm": 10.0, "centimeter": 10.0,
             "centimetre": 10.0, "m": 1000.0, "meter": 1000.0, "metre": 1000.0,
             "inch": 25.4, "in": 25.4}
    return table.get(u)


def split_inner_path(path: str) -> tuple[str, str | None]:
    """``"scan.h5:/group/ds"`` → ``("scan.h5", "/group/ds")``; a path that exists as it
    is (or has no ``:`` after an existing file) → ``(path, None)``."""
    if Path(path).exists():
        return path, None
    for i, ch in enumerate(path):
        if ch == ":" and i > 1 and Path(path[:i]).exists():
            return path[:i], (path[i + 1:] or None)
    return path, None
