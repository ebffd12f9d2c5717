"""The exposure job: runs a plan on the devices, journalled, resumable, safe on faults.

The journal is locked for the whole job; the serial ports are opened before its first
record is written (a port that cannot be opened leaves no journal behind). For each
exposure, in plan order: move the stage to the target (the driver waits until it has
stopped there), show the separation and wait for the display's confirmation, set the
shutter up for the exposure time (``prepare``), wait out the settle time, record
``start`` (flushed) immediately before the shutter opens, let the shutter controller
time the exposure, record ``done`` (flushed).

On any fault (a device error, a timeout, a lost port, Ctrl-C or SIGTERM, a journal
that cannot be written): close the shutter first, then stop motion, then record a
``fault`` and raise :class:`JobFault`, whose message says what happened and how to
resume. While the job runs (in the main thread) it handles SIGINT and SIGTERM itself:
the first stops the job, any later one is deferred until the shutter is closed, motion
stopped and the fault recorded, so a second Ctrl-C cannot cut the safety path short.
A resumed job continues after the last completed exposure; an exposure
recorded as started but not finished stops it with :class:`DecisionRequired` until
the operator says ``assume_exposed`` or ``redo_last``: it is never repeated silently.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from holostream.errors import HolostreamError, ParameterError
from holostream.hw.devices import Display, HardwareError, Shutter, Stage
from holostream.hw.exposure_plan import Exposure, ExposurePlan
from holostream.hw.journal import Journal, JournalError, JournalState, JournalWriteError
from holostream.hw.plates import PlateError, PlateRegistry
from holostream.hw.separation import separation_image
from holostream.progress import Progress
from holostream.store.frames import FrameStore

log = logging.getLogger("holostream.hw")


class JobFault(HardwareError):
    """The job stopped on a fault: the message is one line saying what happened;
    ``commands`` are the exact command lines to go on (one, or the two decisions)."""

    def __init__(self, message: str, commands: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.commands = list(commands)


class DecisionRequired(JobFault):
    """An exposure was started but not recorded as finished: the operator must decide."""

    exit_code = 4


class ExposureInterrupted(BaseException):
    """Raised from a signal handler (SIGTERM) to stop the job safely."""


@dataclass
class Rig:
    """The connected devices of a printer (``stage`` and ``shutter`` may be one object)."""

    stage: Stage
    shutter: Shutter
    display: Display
    extra: Sequence[Any] = field(default_factory=tuple)

    def devices(self) -> list[Any]:
        """The distinct devices (stage, shutter, display)."""
        return list({id(d): d for d in (self.stage, self.shutter, self.display)}.values())

    def open(self) -> None:
        """Open the devices' ports (nothing is sent yet), so a wrong port fails at once."""
        for device in self.devices():
            opener = getattr(device, "open", None)
            if opener is not None:
                opener()

    def is_open(self, device: Any) -> bool:
        """Whether ``device``'s port was ever opened (a device without a port: True)."""
        link = getattr(device, "link", None)
        return link is None or bool(getattr(link, "was_opened", True))

    def connect(self) -> None:
        self.stage.connect()
        if self.shutter is not self.stage:
            self.shutter.connect()
        self.display.connect()

    def close(self) -> None:
        for device in self.devices():
            try:
                device.close()
            except Exception as exc:  # noqa: BLE001 - closing must not mask the real error
                log.debug("closing %s: %s", type(device).__name__, exc)


@dataclass
class JobResult:
    exposed: int
    remaining: int
    complete: bool
    journal: Path
    plate: str | None = None


def plan_header(plan: ExposurePlan) -> dict[str, Any]:
    """The journal's first record: the plan's digest and everything it was made from."""
    return {"plan_digest": plan.digest, "mode": plan.mode, "frames": plan.frames,
            "frames_key": plan.frames_key, "exposures": len(plan),
            "printer": plan.printer.to_dict(), "calibration": plan.calibration_record(),
            **plan.header_extra()}


class ExposureJob:
    """Run ``plan`` with ``rig`` (connected lazily), journalled in ``journal_path``."""

    def __init__(self, plan: ExposurePlan, frames: FrameStore, journal_path: str | Path,
                 rig_factory: Callable[[], Rig], *, resume: bool = False,
                 assume_exposed: bool = False, redo_last: bool = False,
                 progress: bool = True, resume_command: str | None = None,
                 plate: str | None = None, new_plate: bool = False,
                 registry: PlateRegistry | None = None,
                 announce: Callable[[str, bool], None] | None = None) -> None:
        if assume_exposed and redo_last:
            raise ParameterError("choose one of --assume-exposed and --redo-last")
        self.plate, self.new_plate, self.registry = plate, new_plate, registry
        self.announce = announce
        """Called with the plate's identifier once the job has it (before any motion),
        and whether the plate is new (its identifier just registered)."""
        self.plan, self.frames = plan, frames
        self.journal_path = Path(journal_path)
        self.rig_factory = rig_factory
        self.resume, self.assume_exposed, self.redo_last = resume, assume_exposed, redo_last
        self.progress = progress
        self.resume_command = resume_command or "holostream expose … --resume"
        self.rig: Rig | None = None
        self.journal: Journal | None = None
        self.current: Exposure | None = None
        self.in_exposure = False
        self.touched = False
        """True once a command was sent to a device (the safety path applies)."""
        self.stopping = False
        self.deferred: list[str] = []
        """Signals that arrived while the job was stopping (handled after it stopped)."""
        self.faulted = False

    # ------------------------------------------------------------ journal

    def _open_journal(self) -> tuple[Journal, JournalState | None]:
        """The locked journal and its state (``None``: a new journal, no record yet)."""
        if self.resume:
            journal = Journal.open(self.journal_path)
            st = journal.state()
            if st.plan_digest != self.plan.digest:
                journal.close()
                raise JournalError(
                    "the journal belongs to another plan (different frames, printer, "
                    "calibration, mode or display size): resume with exactly the same "
                    "inputs, or start a new plate with another --journal", self.journal_path)
            recorded = journal.header.get("plate")
            if self.plate is not None and recorded is not None and self.plate != recorded:
                journal.close()
                raise PlateError(f"this journal is for plate {recorded}, not {self.plate}",
                                 self.journal_path)
            self.plate = recorded or self.plate
            return journal, st
        if self.assume_exposed or self.redo_last:
            raise ParameterError("--assume-exposed and --redo-last only apply with --resume")
        return Journal.create(self.journal_path), None

    def _decide(self, journal: Journal, st: JournalState) -> JournalState:
        if st.pending is None:
            if self.assume_exposed or self.redo_last:
                raise ParameterError("no exposure is waiting for a decision; resume without "
                                     "--assume-exposed/--redo-last")
            return st
        e = self.plan.exposures[st.pending]
        if not (self.assume_exposed or self.redo_last):
            raise DecisionRequired(
                f"{self.journal_path}: exposure {e.index + 1}/{len(self.plan)} ({e.label()}) "
                "was started but not recorded as finished: the plate may or may not have "
                "received it; decide: --assume-exposed counts it as done, --redo-last "
                "exposes it again", self._decisions())
        decision = "assume-exposed" if self.assume_exposed else "redo"
        journal.append({"event": "decision", "i": st.pending, "decision": decision})
        log.info("exposure %d (%s): operator decision %s", e.index + 1, e.label(), decision)
        return journal.state()

    def _decisions(self) -> list[str]:
        return [f"{self.resume_command} --assume-exposed",
                f"{self.resume_command} --redo-last"]

    # ------------------------------------------------------------ run

    def run(self) -> JobResult:
        self.plan.check_travel()
        previous = self._handle_signals()
        try:
            return self._run()
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)
            if self.deferred:
                log.debug("deferred until the job had stopped safely: %s",
                            ", ".join(self.deferred))

    def _handle_signals(self) -> dict[int, Any]:
        """SIGINT / SIGTERM: the first stops the job, later ones wait for the safety path."""
        if threading.current_thread() is not threading.main_thread():
            return {}

        def handler(signum: int, frame: Any) -> None:
            name = signal.Signals(signum).name
            if self.stopping:
                self.deferred.append(name)
                return
            self.stopping = True
            raise KeyboardInterrupt if signum == signal.SIGINT else ExposureInterrupted()
        return {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}

    def _run(self) -> JobResult:
        journal, st = self._open_journal()
        self.journal = journal
        try:
            if st is not None and st.complete:
                log.info("the journal records the plate as complete; nothing to do")
                return JobResult(0, 0, True, self.journal_path, self.plate)
            if st is not None:
                st = self._decide(journal, st)
            try:
                self.rig = self.rig_factory()
                self.rig.open()
            except BaseException:
                if st is None:
                    journal.discard()
                raise
            if st is None:
                if self.registry is not None:
                    try:
                        self.plate = self.registry.claim(self.journal_path, self.plan.digest,
                                                         self.plate, self.new_plate)
                    except BaseException:
                        journal.discard()  # refused: no journal is left behind
                        raise
                journal.begin({**plan_header(self.plan), "plate": self.plate})
                st = journal.state()
            if self.plate and self.announce is not None:
                self.announce(self.plate, st.sessions == 0)
            journal.append({"event": "session", "session": st.sessions + 1,
                            "pid": os.getpid(), "resume": self.resume})
            start = st.next_index
            exposed = self._run_from(start)
            journal.append({"event": "complete"})
            return JobResult(exposed, 0, True, self.journal_path, self.plate)
        except BaseException as exc:
            if self.touched and not self.faulted:
                raise self._fault(exc) from exc
            raise
        finally:
            if self.rig is not None:
                self.rig.close()
            journal.close()

    def _run_from(self, start: int) -> int:
        plan = self.plan
        assert self.rig is not None
        self.touched = True
        self.rig.connect()
        self._check_device_travel()
        if not self.rig.shutter.is_closed():
            self.rig.shutter.close_shutter()
        remaining = plan.exposures[start:]
        exposed = 0
        with Progress("expose", total=len(remaining), unit="exposures",
                      enabled=self.progress) as bar:
            for e in remaining:
                self._expose(e)
                exposed += 1
                bar.update(1)
        self.current = None
        if not self.rig.shutter.is_closed():
            self.rig.shutter.close_shutter()
        return exposed

    def _check_device_travel(self) -> None:
        assert self.rig is not None
        limits = self.rig.stage.travel()
        if limits:
            self.plan.check_travel({a: v for a, v in limits.items() if a in ("x", "y")},
                                   source="as reported by the stage controller")

    def _expose(self, e: Exposure) -> None:
        assert self.rig is not None and self.journal is not None
        self.current = e
        rig = self.rig
        rig.stage.move_to(e.target)
        moved = time.monotonic()
        image = separation_image(self.frames, e.frame, e.separation, self.plan.display_size)
        digest = rig.display.show(image, {"i": e.index, **e.record()})
        prepare = getattr(rig.shutter, "prepare", None)
        if prepare is not None:  # set-up faults happen before the shutter could open
            prepare(e.seconds)
        rest = e.settle - (time.monotonic() - moved)
        if rest > 0:
            time.sleep(rest)
        self.journal.append({"event": "start", "i": e.index, **e.record(),
                             "target": dict(e.target), "seconds": e.seconds,
                             "digest": digest})
        self.in_exposure = True
        timed = rig.shutter.expose(e.seconds)
        self.in_exposure = False
        self.journal.append({"event": "done", "i": e.index, "seconds": timed})
        if abs(timed - e.seconds) > 1e-6:
            log.warning("exposure %d: the shutter timed %.4f s for a planned %.4f s (check "
                        "grbl_dwell_step)", e.index + 1, timed, e.seconds)

    # ------------------------------------------------------------ faults

    def _fault(self, exc: BaseException) -> HardwareError:
        """Close the shutter, stop motion, record, and build the message. Signals that
        arrive meanwhile are deferred (see :meth:`_handle_signals`)."""
        self.stopping = self.faulted = True
        shutter = stage = "unknown"
        rig = self.rig
        if rig is not None:
            shutter = _make_safe(rig, rig.shutter, rig.shutter.close_shutter, "closed",
                                 lambda err: str(err) if "shutter" in str(err)
                                 else f"could not confirm the shutter closed: {err}")
            stage = _make_safe(rig, rig.stage, rig.stage.stop, "stopped",
                               lambda err: f"could not stop the stage: {err}")
        if not isinstance(exc, HolostreamError | KeyboardInterrupt | ExposureInterrupted):
            log.error("unexpected error in the exposure job", exc_info=exc)
        e = self.current
        what = _describe(exc)
        if isinstance(exc, KeyboardInterrupt | ExposureInterrupted) and isinstance(
                exc.__context__, Exception) and not isinstance(
                exc.__context__, KeyboardInterrupt):
            what = f"{_describe(exc.__context__)}, then {what}"
        during = self.in_exposure
        failed = exc if isinstance(exc, JournalWriteError) else None
        record = {"event": "fault", "i": e.index if e else None, "during_exposure": during,
                  "message": what, "shutter": shutter, "stage": stage}
        if self.deferred:
            record["deferred"] = list(self.deferred)
        if self.journal is not None and not self.journal.broken:
            try:
                self.journal.append(record)
            except JournalError as err:
                log.debug("%s", err)
                failed = failed or (err if isinstance(err, JournalWriteError) else None)
        where = (f"at exposure {e.index + 1}/{len(self.plan)} ({e.label()})" if e
                 else "before the first exposure of this session")
        safety = (f"shutter {shutter}" + ("" if shutter in ("closed", "not opened")
                                          else " (CHECK THE SHUTTER BY HAND)")
                  + f", stage {stage}")
        if self.deferred:
            safety += f" ({' and '.join(self.deferred)} deferred until it was closed)"
        commands = [self.resume_command]
        advice = "resume with"
        if during:
            advice = ("it may be partial: count it as done (--assume-exposed) or expose it "
                      "again (--redo-last)")
            commands = self._decisions()
        elif failed is not None and failed.record.get("event") == "done":
            advice = ("it ran to its end but its done record was not written: a decision "
                      "is needed, it was exposed (--assume-exposed)")
            commands = self._decisions()
        elif failed is not None and failed.record.get("event") == "start" and failed.written:
            advice = ("its start record was cut short, the shutter was never opened: a "
                      "decision is needed (--redo-last)")
            commands = [f"{self.resume_command} --redo-last"]
        message = f"stopped {where}: {what}; {safety}; {advice}"
        if isinstance(exc, HolostreamError) and not isinstance(exc, HardwareError):
            err: HardwareError = JobFault(message, commands)
            err.exit_code = 3 if isinstance(exc, JournalWriteError) else exc.exit_code
            return err
        return JobFault(message, commands)


def _make_safe(rig: Rig, device: Any, action: Callable[[], None], done: str,
               failure: Callable[[Exception], str]) -> str:
    """What became of ``device`` after ``action`` (close the shutter, stop the stage):
    ``done``; ``"not opened"`` if its port never was; ``"unknown"`` if ``action`` failed
    (logged as ``failure(err)``; a fault carries on making the other device safe)."""
    if not rig.is_open(device):
        return "not opened"
    try:
        action()
    except Exception as err:  # noqa: BLE001 - report, keep going to the other device
        log.debug("%s", failure(err))
        return "unknown"
    return done


def _describe(exc: BaseException) -> str:
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted (Ctrl-C)"
    if isinstance(exc, ExposureInterrupted):
        return "interrupted (terminated by a signal)"
    if isinstance(exc, HolostreamError):
        return str(exc)
    return f"unexpected {type(exc).__name__}: {exc}"
