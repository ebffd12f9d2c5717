"""Output folders and files that appear only when complete.

An export writes into a hidden sibling (``.NAME.partial-XXXX``) and renames it into
place on success, so nothing half-written is ever left looking complete; on failure the
sibling is removed. An existing output is refused unless ``overwrite``, and even then a
folder is replaced only if holostream wrote it (it holds ``export.json``) or it is empty.

A partial is locked (``flock``) while it is written, so an export that was killed outright
(SIGKILL, a power cut) is recognisable: the next export to the same output removes such
unlocked ``.NAME.partial-*`` leftovers and keeps the partials of exports still running.
:func:`sigterm_as_interrupt` turns SIGTERM into :class:`Terminated` (a
``KeyboardInterrupt``), so a terminated export cleans up like a Ctrl-C.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
import signal
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

from holostream import __version__
from holostream.errors import StoreError

MANIFEST = "export.json"


def check_new(path: Path, overwrite: bool, folder: bool) -> None:
    """Refuse an existing output (unless allowed) or an output folder that is missing."""
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise StoreError("output exists (use --overwrite to replace it)", path)
        if folder:
            if not path.is_dir():
                raise StoreError("output exists and is not a folder; refusing to replace it",
                                 path)
            if not ((path / MANIFEST).exists() or not any(path.iterdir())):
                raise StoreError("output folder exists and is not a holostream export; "
                                 "refusing to replace it", path)
        elif path.is_dir():
            raise StoreError("output exists and is a folder; refusing to replace it", path)
    parent = path.absolute().parent
    if not parent.is_dir():
        existing = next(p for p in (parent, *parent.parents) if p.exists())
        if not existing.is_dir():
            raise StoreError("is a file, not a folder: the output cannot go inside it",
                             existing)
        raise StoreError("output folder does not exist", parent)
    if not os.access(parent, os.W_OK):
        raise StoreError("output folder is not writable", parent)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread so exports clean up as after Ctrl-C."""


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """While inside, the first SIGTERM raises :class:`Terminated`; later ones are ignored
    (the clean-up runs undisturbed). Outside the main thread this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired = []

    def handler(signum: int, frame: FrameType | None) -> None:
        if not fired:
            fired.append(signum)
            raise Terminated(f"terminated by signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _hidden(path: Path) -> Path:
    return path.parent / f".{path.name}.partial-{uuid.uuid4().hex[:8]}"


def _lock(path: Path) -> int | None:
    """An open descriptor of ``path`` holding an exclusive ``flock``; ``None`` if another
    process holds it (or ``path`` is gone)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def remove_stale_partials(final: Path, folder: bool) -> list[Path]:
    """Remove the unlocked partials of output ``final`` left by killed exports; return them.

    A folder's partials are ``.NAME.partial-XXXXXXXX``, a file's
    ``.STEM.partial-XXXXXXXX.SUFFIX``; partials locked by running exports are kept.
    """
    if folder:
        pattern = re.compile(rf"\.{re.escape(final.name)}\.partial-[0-9a-f]{{8}}")
    else:
        pattern = re.compile(rf"\.{re.escape(final.stem)}\.partial-[0-9a-f]{{8}}"
                             rf"{re.escape(final.suffix)}")
    removed = []
    try:
        candidates = [p for p in final.parent.iterdir() if pattern.fullmatch(p.name)]
    except OSError:
        return removed
    for path in candidates:
        fd = _lock(path)
        if fd is None:
            continue
        try:
            if path.is_dir() and not path.is_symlink():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
            removed.append(path)
        finally:
            os.close(fd)
    return removed


class OutputDir:
    """``with OutputDir(out, overwrite) as tmp:`` write into ``tmp``; published on success."""

    def __init__(self, path: str | Path, overwrite: bool = False) -> None:
        self.final = Path(path)
        check_new(self.final, overwrite, folder=True)
        self.tmp = _hidden(self.final)
        self.fd: int | None = None

    def __enter__(self) -> Path:
        remove_stale_partials(self.final, folder=True)
        try:
            self.tmp.mkdir()
        except OSError as exc:
            raise StoreError(f"cannot create output: {exc.strerror}", self.final) from None
        self.fd = _lock(self.tmp)
        return self.tmp

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        try:
            self._finish(exc_type is not None)
        finally:
            if self.fd is not None:
                os.close(self.fd)
                self.fd = None

    def _finish(self, failed: bool) -> None:
        if failed:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return
        trash = None
        if self.final.exists():
            trash = _hidden(self.final)
            self.final.rename(trash)
        self.tmp.rename(self.final)
        if trash is not None:
            shutil.rmtree(trash, ignore_errors=True)


class OutputFile:
    """``with OutputFile(out, overwrite) as tmp:`` write file ``tmp``; moved into place."""

    def __init__(self, path: str | Path, overwrite: bool = False) -> None:
        self.final = Path(path)
        check_new(self.final, overwrite, folder=False)
        self.tmp = self.final.parent / f".{self.final.stem}.partial-{uuid.uuid4().hex[:8]}" \
            f"{self.final.suffix}"
        self.fd: int | None = None

    def __enter__(self) -> Path:
        remove_stale_partials(self.final, folder=False)
        try:
            os.close(os.open(self.tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
        except OSError as exc:
            raise StoreError(f"cannot create output: {exc.strerror}", self.final) from None
        self.fd = _lock(self.tmp)  # writers reopen the path: same inode, lock kept
        return self.tmp

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        try:
            if exc_type is not None:
                self.tmp.unlink(missing_ok=True)
            else:
                os.replace(self.tmp, self.final)
        finally:
            if self.fd is not None:
                os.close(self.fd)
                self.fd = None


def manifest(kind: str, source: Any, **facts: Any) -> dict[str, Any]:
    """What an export records: its kind, source store, parameters and files."""
    attrs = getattr(source, "attrs", {}) or {}
    return {
        "holostream": {"format": "holostream-export", "kind": kind, "software": __version__},
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "source": {"path": str(getattr(source, "path", source)),
                   "render_key": attrs.get("render_key"),
                   "shape": list(getattr(source, "shape", ()))},
        **facts,
    }


def write_manifest(path: Path, record: dict[str, Any]) -> None:
    """Write ``record`` as JSON to ``path`` atomically (a partial file, then a rename)."""
    tmp = path.parent / f".{path.stem}.partial-{uuid.uuid4().hex[:8]}{path.suffix}"
    try:
        tmp.write_text(json.dumps(record, indent=2, default=str) + "\n")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
