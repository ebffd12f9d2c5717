"""Output folders and files that appear only when complete.

An export writes into a hidden sibling (``.NAME.partial-XXXX``) and renames it into
place on success, so nothing half-written is ever left looking complete; on failure the
sibling is removed. An existing output is refused unless ``overwrite``, and even then a
folder is replaced only if holostream wrote it (it holds ``export.json``) or it is empty.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import uuid
from pathlib import Path
from types import TracebackType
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
        raise StoreError("output folder does not exist", parent)
    if not os.access(parent, os.W_OK):
        raise StoreError("output folder is not writable", parent)


def _hidden(path: Path) -> Path:
    return path.parent / f".{path.name}.partial-{uuid.uuid4().hex[:8]}"


class OutputDir:
    """``with OutputDir(out, overwrite) as tmp:`` write into ``tmp``; published on success."""

    def __init__(self, path: str | Path, overwrite: bool = False) -> None:
        self.final = Path(path)
        check_new(self.final, overwrite, folder=True)
        self.tmp = _hidden(self.final)

    def __enter__(self) -> Path:
        try:
            self.tmp.mkdir()
        except OSError as exc:
            raise StoreError(f"cannot create output: {exc.strerror}", self.final) from None
        return self.tmp

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is not None:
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

    def __enter__(self) -> Path:
        return self.tmp

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is not None:
            self.tmp.unlink(missing_ok=True)
            return
        os.replace(self.tmp, self.final)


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
    path.write_text(json.dumps(record, indent=2, default=str) + "\n")
