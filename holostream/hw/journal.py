"""The exposure journal: an append-only JSON-lines file, fsync'd after every record.

One record per line, each a JSON object with ``event``, ``time`` (Unix seconds) and
``seq`` (its line number from 0). Events:

- ``plan`` (first line): ``plan_digest``, ``mode``, ``frames``, ``frames_key``,
  ``exposures`` (count), ``printer`` (the description), ``calibration``;
- ``session``: a run of the job starts (``session``, ``pid``, ``resume``);
- ``start``: exposure ``i`` is about to open the shutter (``band``, ``separation``,
  ``view``, ``target``, ``seconds``, ``digest`` of the image on the display); written
  and flushed *before* the shutter command is sent;
- ``done``: exposure ``i`` finished, the shutter closed (``seconds`` as timed by the
  controller); written and flushed right after;
- ``fault``: the job stopped (``i`` or null, ``during_exposure``, ``message``,
  ``shutter``: ``closed`` or ``unknown``, ``stage``: ``stopped`` or ``unknown``);
- ``decision``: the operator's verdict on an interrupted exposure ``i``:
  ``assume-exposed`` (counts as done) or ``redo`` (it will be exposed again);
- ``repair``: a torn last line was cut off (``dropped``; ``started``: the exposure it
  may have started, or null);
- ``complete``: every exposure is done.

The file is locked (``flock``, exclusive, non-blocking) for as long as it is open, by a
job, a resume, a dry run or a decision: a second job on the same journal is refused
(:class:`JournalLocked`) and writes nothing to it.

Every record is written whole (a short ``write`` is continued, see :func:`write_all`)
and ``fsync``ed before the action it announces; a write that fails raises
:class:`JournalWriteError` and the journal takes no further record (one after a torn
line would turn it into damage). Reading checks the story is consistent (each ``done``
follows its ``start``, exposures in plan order, none done twice). A torn last line
(the process died or the disk filled mid-write) is cut off and recorded (``repair``);
a torn ``start``, or a line too short to tell, counts as *started, not finished*
(:func:`torn_started`): what it announced may have begun, so it is never read as
"never happened". A ``start`` without ``done`` or ``decision`` is the state a resumed
job must not decide on its own.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from holostream.errors import HolostreamError

VERSION = 1


class JournalError(HolostreamError):
    """A journal that is missing, foreign, inconsistent or for another plan."""


class JournalWriteError(JournalError):
    """A record could not be written whole and flushed (disk full, file-size limit, I/O
    error); ``record`` is what was being written."""

    def __init__(self, message: str, path: str | Path, record: dict[str, Any],
                 written: int = 0) -> None:
        super().__init__(message, path)
        self.record = record
        self.written = written
        """How many bytes of the record reached the file (0: none; the file is as before)."""


def write_all(fd: int, data: bytes) -> None:
    """Write every byte of ``data`` to ``fd``: ``os.write`` may write fewer bytes than it
    was given without raising (a file-size limit, a nearly full disk); the rest is
    written in a loop, and a write that makes no progress raises ``OSError``."""
    view = memoryview(data)
    done = 0
    try:
        while done < len(data):
            n = os.write(fd, view[done:])
            if n <= 0:
                raise OSError(errno.ENOSPC, "no progress writing the journal")
            done += n
    except OSError as exc:
        exc.written = done  # type: ignore[attr-defined]
        raise


class JournalLocked(JournalError):
    """Another process holds the journal's lock (a job is running on this plate)."""


def _lock(fd: int, path: Path) -> None:
    """Take the exclusive lock on ``fd`` or raise :class:`JournalLocked` (closing ``fd``)."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = lock_holder(fd)
        os.close(fd)
        raise JournalLocked(f"another job holds this journal (pid {holder or 'unknown'})",
                            path) from None
    except OSError as exc:
        os.close(fd)
        raise JournalError(f"cannot lock the journal: {exc.strerror}", path) from None


def lock_holder(fd: int) -> int | None:
    """The pid holding a ``flock`` on the file of ``fd`` (Linux ``/proc/locks``), if known."""
    return lock_holder_of(os.fstat(fd))


def lock_holder_of(st: os.stat_result) -> int | None:
    """The pid holding a ``flock`` on the file ``st`` describes, if known."""
    want = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        text = Path("/proc/locks").read_text()
    except OSError:
        return None
    for line in text.splitlines():
        parts = line.split()
        if "FLOCK" in parts and len(parts) >= 6 and parts[5].lower() == want \
                and "->" not in parts:
            try:
                return int(parts[4])
            except ValueError:
                return None
    return None


@dataclass
class JournalState:
    """What the journal says about the plate."""

    plan_digest: str
    exposures: int
    done: list[int] = field(default_factory=list)
    pending: int | None = None
    complete: bool = False
    sessions: int = 0
    faults: list[dict[str, Any]] = field(default_factory=list)

    @property
    def next_index(self) -> int:
        """The first exposure not yet done (plan order)."""
        return len(self.done)


class Journal:
    """An open journal file (append only)."""

    def __init__(self, path: Path, records: list[dict[str, Any]], fd: int) -> None:
        self.path = path
        self.records = records
        self._fd = fd
        self.broken = False
        """A write failed: the file may end in a torn record; nothing more is appended."""
        self.torn_start: int | None = None
        """Left unrepaired (``repair=False``): the exposure a torn last record may have
        started (see :func:`torn_started`)."""

    @classmethod
    def create(cls, path: str | Path, header: dict[str, Any] | None = None) -> Journal:
        """Create and lock a new journal; write ``header`` as its plan record (or later,
        with :meth:`begin`; :meth:`discard` removes a journal that never got one)."""
        path = Path(path)
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        except FileExistsError:
            fd = -1
        except OSError as exc:
            raise JournalError(f"cannot create the journal: {exc.strerror}", path) from None
        if fd < 0:
            try:  # a running job's journal says so, rather than "resume it"
                probe = os.open(path, os.O_RDONLY)
            except OSError:
                probe = -1
            if probe >= 0:
                _lock(probe, path)
                os.close(probe)
            raise JournalError("a journal already exists for this plate: resume it with "
                               "--resume, or give another --journal to start a new plate",
                               path)
        _lock(fd, path)
        journal = cls(path, [], fd)
        if header is not None:
            journal.begin(header)
        return journal

    def begin(self, header: dict[str, Any]) -> None:
        """Write the plan record of a journal made by :meth:`create`."""
        if self.records:
            raise JournalError("the journal already has its plan record", self.path)
        self.append({"event": "plan", "v": VERSION, **header})
        _fsync_dir(self.path.parent)

    def discard(self) -> None:
        """Close and remove a journal that has no record yet (the job never started)."""
        if not self.records and self._fd >= 0:
            with contextlib.suppress(OSError):
                self.path.unlink()
        self.close()

    @classmethod
    def open(cls, path: str | Path, repair: bool = True) -> Journal:
        """Open and lock an existing journal; a torn last line is cut off (and the cut
        recorded) unless ``repair`` is off (then it is only left out of ``records``)."""
        path = Path(path)
        try:
            fd = os.open(path, os.O_RDWR | os.O_APPEND)
        except FileNotFoundError:
            raise JournalError("no journal to resume (start without --resume)", path) from None
        except OSError as exc:
            raise JournalError(f"cannot open the journal: {exc.strerror}", path) from None
        _lock(fd, path)
        try:
            return cls._read(path, fd, repair)
        except BaseException:
            os.close(fd)
            raise

    @classmethod
    def _read(cls, path: Path, fd: int, repair: bool) -> Journal:
        try:
            chunks = []
            while chunk := os.pread(fd, 1 << 20, sum(len(c) for c in chunks)):
                chunks.append(chunk)
            raw = b"".join(chunks)
        except OSError as exc:
            raise JournalError(f"cannot read the journal: {exc.strerror}", path) from None
        lines = raw.split(b"\n")
        records: list[dict[str, Any]] = []
        torn = b""
        for n, line in enumerate(lines):
            if not line:
                continue
            last = n == len(lines) - 1  # no newline after it
            try:
                record = json.loads(line)
                if not isinstance(record, dict):
                    raise ValueError
            except ValueError:
                if last:
                    torn = line
                    break
                raise JournalError(f"line {n + 1} is damaged; inspect the file by hand",
                                   path) from None
            if last:  # complete JSON but no newline: the write was cut short
                torn = line
                break
            records.append(record)
        if not records or records[0].get("event") != "plan":
            raise JournalError("not an exposure journal (no plan record)", path)
        journal = cls(path, records, fd)
        started = torn_started(torn, journal.state()) if torn else None
        if torn and repair:
            try:
                os.ftruncate(fd, len(raw) - len(torn))
                os.fsync(fd)
            except OSError as exc:
                raise JournalError(f"cannot repair the journal: {exc.strerror}",
                                   path) from None
            journal.append({"event": "repair", "dropped": torn.decode("utf-8", "replace"),
                            "started": started})
        elif torn:
            journal.torn_start = started
        journal.state()  # validate
        return journal

    def append(self, record: dict[str, Any]) -> dict[str, Any]:
        """Append one record and flush it to disk before returning: the whole line is
        written (a short write is continued until every byte is out) and ``fsync``ed.
        Any failure raises :class:`JournalWriteError`; the file may then end in a torn
        line, which :meth:`open` reads as the start of that record's action (never as
        "it never happened")."""
        record = {**record, "seq": len(self.records), "time": time.time()}
        if self.broken:
            raise JournalWriteError("the journal failed an earlier write; nothing more is "
                                    "written to it", self.path, record)
        data = (json.dumps(record, separators=(",", ":")) + "\n").encode("utf-8")
        try:
            write_all(self._fd, data)
            os.fsync(self._fd)
        except OSError as exc:
            self.broken = True  # a record after a torn one would hide it as damage
            raise JournalWriteError(
                f"cannot write the journal ({record['event']} record): "
                f"{exc.strerror or exc}", self.path, record,
                getattr(exc, "written", len(data))) from None
        self.records.append(record)
        return record

    def close(self) -> None:
        """Release the lock and the file."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # an unclosed journal must not keep its lock
        if getattr(self, "_fd", -1) >= 0:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = -1

    @property
    def header(self) -> dict[str, Any]:
        return self.records[0]

    def state(self) -> JournalState:
        """Replay the records; raise :class:`JournalError` if they are inconsistent."""
        head = self.header
        st = JournalState(head.get("plan_digest", ""), int(head.get("exposures", 0)))
        for r in self.records[1:]:
            event, i = r.get("event"), r.get("i")
            where = f"record {r.get('seq')} ({event} {i})"
            if event == "session":
                st.sessions += 1
            elif event == "start":
                if st.pending is not None:
                    self._bad(f"{where}: exposure {st.pending} was started and never closed")
                if i != st.next_index:
                    self._bad(f"{where}: expected exposure {st.next_index} next")
                st.pending = i
            elif event == "done":
                if st.pending != i:
                    self._bad(f"{where}: done without its start")
                st.done.append(i)
                st.pending = None
            elif event == "decision":
                if st.pending != i:
                    self._bad(f"{where}: a decision on an exposure that is not pending")
                if r.get("decision") == "assume-exposed":
                    st.done.append(i)
                elif r.get("decision") != "redo":
                    self._bad(f"{where}: unknown decision {r.get('decision')!r}")
                st.pending = None
            elif event == "fault":
                st.faults.append(r)
            elif event == "complete":
                if st.next_index != st.exposures or st.pending is not None:
                    self._bad(f"{where}: complete with exposures left")
                st.complete = True
            elif event == "repair":
                started = r.get("started")
                if started is not None and st.pending is None and started == st.next_index:
                    st.pending = started
            else:
                self._bad(f"{where}: unknown event")
        if len(set(st.done)) != len(st.done):
            self._bad("an exposure is recorded done twice")
        if self.torn_start is not None and st.pending is None \
                and self.torn_start == st.next_index:
            st.pending = self.torn_start
        return st

    def _bad(self, message: str) -> None:
        raise JournalError(f"inconsistent journal: {message}; inspect it by hand", self.path)


def torn_started(torn: bytes, before: JournalState) -> int | None:
    """The exposure a torn last record may have started: a record cut short was being
    written when the process stopped, and the action it announced may have begun (the
    job only acts after a record is whole, but a record can reach the disk whole and
    its process die before ``fsync`` returns). A torn ``start`` of exposure ``i`` (or a
    record too short to tell what it was, while no exposure is pending) counts as
    "exposure ``i`` started, not finished", so the operator decides; a torn ``done``
    leaves its exposure pending anyway; other torn records announced nothing."""
    text = torn.decode("utf-8", "replace")
    kind = re.match(r'\{"event":"(\w+)"', text)
    if before.pending is not None or before.complete:
        return None
    if kind is None or kind.group(1) == "start":
        return before.next_index
    return None


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
