"""Readers for the scan formats medical users have, each producing a
:class:`~holostream.store.source.PlaneSource` that streams plane by plane.

``open_scan(path, options)`` detects the format (overridable with
``options.format``) and opens the right reader. Each reader module holds one format.
"""

from __future__ import annotations

from pathlib import Path

from holostream.errors import InputError
from holostream.store.readers.formats import SCAN_FORMATS
from holostream.store.readers.options import ReaderOptions
from holostream.store.source import PlaneSource


def detect_format(path: str) -> str:
    """The format name of ``path`` (a file, folder or ``file.h5:/dataset``)."""
    from holostream.store.readers.detect import detect

    return detect(path)


def open_scan(path: str | Path, options: ReaderOptions | None = None) -> PlaneSource:
    """Open ``path`` as a plane source; raises :class:`InputError` naming the file."""
    import importlib

    opts = options or ReaderOptions()
    path = str(path)
    fmt = opts.format or detect_format(path)
    if fmt not in SCAN_FORMATS:
        raise InputError(f"unknown format {fmt!r} (known: {', '.join(SCAN_FORMATS)})", path)
    module, func = SCAN_FORMATS[fmt].split(":")
    opener = getattr(importlib.import_module(module), func)
    return opener(path, opts)


def exists(path: str) -> bool:
    """True if ``path`` (or the file part of ``file.h5:/dataset``) exists."""
    return Path(path).exists() or Path(path.split(":", 1)[0]).exists()
