"""The plate registry: which plate each journal exposed, per printer.

A journal records one job on one plate; the registry ties them together, so that a job
with another ``--journal`` or ``--mode`` cannot silently re-expose a plate that already
has exposures. It is a JSON-lines file beside the printer description
(``printer.toml`` → ``printer.plates.jsonl``; the built-in printer's lives in
``$XDG_STATE_HOME/holostream/default-printer.plates.jsonl``), one record per plate a
job started: ``{"plate", "journal", "plan_digest", "time"}``, appended whole and
``fsync``ed under an exclusive ``flock`` (the journal's own write rules).

Rules for a new journal (:meth:`PlateRegistry.claim`): a plate identifier already
registered to another journal is refused; without ``new_plate``, a new journal is
refused while the printer's last registered plate has exposures under its journal
(the operator may not have changed the plate); with ``new_plate`` (a fresh plate is in
the holder) the job goes on under the given or a generated identifier, which the job
prints (to be written on the plate's holder).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import secrets
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from holostream.errors import HolostreamError, ParameterError


class PlateError(HolostreamError):
    """A job refused for its plate (exit 2)."""


def registry_path(printer_toml: str | Path | None) -> Path:
    """Where a printer's plate registry lives: beside its description, or in the state
    folder for the built-in printer."""
    if printer_toml:
        p = Path(printer_toml).resolve()
        return p.with_name(p.stem + ".plates.jsonl")
    state = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
    return state / "holostream" / "default-printer.plates.jsonl"


def new_plate_id() -> str:
    """A short identifier to write on a plate's holder, e.g. ``P-3F9A-C21B``."""
    text = secrets.token_hex(4).upper()
    return f"P-{text[:4]}-{text[4:]}"


def check_plate_id(plate: str) -> str:
    plate = plate.strip()
    if not plate or len(plate) > 64 or any(c.isspace() for c in plate):
        raise ParameterError(f"--plate {plate!r}: give a short identifier without spaces")
    return plate


def exposures_in(journal: str | Path) -> int:
    """How many exposures a journal records as started (0 if it cannot be read)."""
    try:
        text = Path(journal).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return 0
    return sum(1 for line in text.splitlines() if line.startswith('{"event":"start"'))


class PlateRegistry:
    """The registry file at ``path`` (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    @contextlib.contextmanager
    def _locked(self) -> Iterator[int]:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o644)
        except OSError as exc:
            raise PlateError(f"cannot open the plate registry: {exc.strerror}",
                             self.path) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield fd
        finally:
            os.close(fd)

    def records(self) -> list[dict[str, Any]]:
        try:
            text = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return []
        out = []
        for line in text.splitlines():
            with contextlib.suppress(ValueError):
                record = json.loads(line)
                if isinstance(record, dict) and "plate" in record:
                    out.append(record)
        return out

    def claim(self, journal: str | Path, plan_digest: str, plate: str | None,
              new_plate: bool) -> str:
        """Register a new journal's plate and return its identifier, or refuse
        (:class:`PlateError`) a plate that may already have exposures."""
        from holostream.hw.journal import write_all

        journal = str(Path(journal).resolve())
        with self._locked() as fd:
            known = self.records()
            if plate is not None:
                plate = check_plate_id(plate)
                mine = [r for r in known if r["plate"] == plate and r["journal"] != journal]
                if mine:
                    n = exposures_in(mine[-1]["journal"])
                    raise PlateError(
                        f"plate {plate} already has a journal, {mine[-1]['journal']} ({n} "
                        "exposures): resume that journal, or give a fresh plate its own "
                        "--plate identifier", self.path)
            elif not new_plate and known:
                last = known[-1]
                n = exposures_in(last["journal"])
                if n and last["journal"] != journal:
                    raise PlateError(
                        f"the last plate on this printer, {last['plate']}, has {n} "
                        f"exposures under the journal {last['journal']}: resume that "
                        "journal (--resume), or, if a fresh plate is in the holder, say so "
                        "with --new-plate", self.path)
            plate = plate or new_plate_id()
            record = {"plate": plate, "journal": journal, "plan_digest": plan_digest,
                      "time": time.time()}
            data = (json.dumps(record, separators=(",", ":")) + "\n").encode()
            size = os.fstat(fd).st_size
            if size and os.pread(fd, 1, size - 1) != b"\n":
                data = b"\n" + data  # a torn last line stays a line of its own
            try:
                write_all(fd, data)
                os.fsync(fd)
            except OSError as exc:
                raise PlateError(f"cannot write the plate registry: {exc.strerror or exc}",
                                 self.path) from None
        return plate
