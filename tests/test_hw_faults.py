"""The fault matrix: every fault kind at every phase of an exposure, on GRBL and on
SC10 + SMC100, each resumed as the job's message says, then checked from the
simulators' own event logs: every slit exposed exactly once, at its planned machine
position, at rest, and the shutter never left open while the job reported it closed.

The simulators run fast (short moves, 30 ms exposures, a fast SC10 line) but speak
their real protocols over real pseudo-terminals. A fault is injected by the simulator
on the command line that starts the phase (``--fault KIND@PATTERN#N``), by a signal it
sends to the job at that moment (``signal:…``), or, for the journal, by the disk
(``os.write`` tearing or refusing the record of that phase). Combinations that cannot
happen are counted as such, with the reason. ``pytest -s`` prints the counts.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import io
import os
import re
import shlex
import subprocess
import sys
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

from holostream.cli.hardware import add_cli
from holostream.hw.expose import run_expose
from holostream.hw.exposure_plan import make_plan
from holostream.hw.journal import Journal
from holostream.hw.print_demo import SimulatedPrinter, synthetic_frames
from holostream.hw.printer import load_printer
from holostream.hw.simulators.analysis import shutter_intervals

PHASES = ("before the move", "during the move", "before the shutter opens", "while open",
          "while closing", "before the done record")
KINDS = ("SIGKILL", "SIGTERM", "two Ctrl-C", "port lost and back", "port lost for good",
         "controller alarm", "reply lost", "reply garbled", "shutter does not confirm",
         "journal write torn", "disk full", "timer ends mid-command")
DEVICES = ("grbl", "sc10+smc100")
EXPOSURE = {"grbl": 0.03, "sc10+smc100": 0.08}
"""Exposure time (s): the SC10's is long enough for a ``closed?`` to reach it while
open (the driver confirms the opening only then) even on a loaded machine."""

# (simulator, pattern of the line that starts the phase) per device and phase; the
# SC10's "while open" / "while closing" / "before done" lines are those of exposure 1
# (its queries are counted from the connect: closed? is asked at connect, by the job's
# first check, in the set-up, right after ens, then at the end), the others hit
# exposure 2
LINES = {
    "grbl": {
        "before the move": ("grbl", "G53 G0#2"),
        "during the move": ("grbl", r"^G4 P0$#2"),
        "before the shutter opens": ("grbl", r"^M8$#2"),
        "while open": ("grbl", r"^G4 P0\.\d*[1-9]#2"),
        "while closing": ("grbl", r"^M9$#2"),
    },
    "sc10+smc100": {
        "before the move": ("smc100", r"^1PA#2"),
        "during the move": ("smc100", r"^2PA#2"),
        "before the shutter opens": ("sc10", r"^ens$#2"),
        "while open": ("sc10", r"^closed\?$#4"),
        "while closing": ("sc10", r"^closed\?$#5"),
        "before the done record": ("sc10", r"^interlock\?$#2"),
    },
}
SIGNALS = {"SIGKILL": "KILL", "SIGTERM": "TERM", "two Ctrl-C": "INT,INT"}
LINE_FAULTS = {"port lost and back": "disconnect:0.2", "port lost for good": "disconnect:-1",
               "controller alarm": "alarm", "reply lost": "noreply",
               "reply garbled": "garble"}


@dataclass
class Trial:
    device: str
    kind: str
    phase: str
    faults: dict[str, list[str]]
    journal_fault: tuple[str, str] | None = None  # (record event, "torn" | "full")
    subprocess: bool = False


def trial(device: str, kind: str, phase: str) -> Trial | str:
    """The trial for one combination, or why it cannot happen."""
    lines = LINES[device]
    if kind in ("journal write torn", "disk full"):
        record = {"before the shutter opens": "start", "before the done record": "done"}
        if phase not in record:
            return "the journal is written only before the shutter opens and before done"
        return Trial(device, kind, phase, {},
                     (record[phase], "torn" if kind == "journal write torn" else "full"))
    if kind == "timer ends mid-command":
        if phase not in ("while open", "while closing"):
            return "no controller timer runs in this phase"
        # a stop request that reaches the controller when its timer has less than a
        # round trip left ("while open"), or just as it ends ("while closing")
        sim, pattern = ("grbl", r"^G4 P0\.\d*[1-9]#2") if device == "grbl" else (
            "sc10", r"^ens$#2")
        delay = EXPOSURE[device] - 0.002 if phase == "while open" else EXPOSURE[device]
        return Trial(device, kind, phase, {sim: [f"signal:TERM+{delay:g}@{pattern}"]},
                     subprocess=True)
    if kind == "shutter does not confirm":
        ok = {"grbl": ("before the shutter opens", "while open", "while closing"),
              "sc10+smc100": ("before the shutter opens", "while open")}[device]
        if phase not in ok:  # (SC10 before it opens: the blade sticks closed, no opening)
            return "the shutter is not commanded to move in this phase"
        sim, pattern = lines[phase]
        return Trial(device, kind, phase, {sim: [f"stuck:0.4@{pattern}"]})
    if kind in SIGNALS:
        if phase == "before the done record" and device == "grbl":
            sim, pattern = "grbl", r"^M9$#2"  # as M9's ok leaves: the job confirms, records
            spec = f"signal:{SIGNALS[kind]}+0.001@{pattern}"
        else:
            sim, pattern = lines[phase]
            spec = f"signal:{SIGNALS[kind]}@{pattern}"
        return Trial(device, kind, phase, {sim: [spec]}, subprocess=True)
    if phase not in lines:
        return ("GRBL gets no command line between its output's confirmation and the "
                "done record (only status queries)")
    sim, pattern = lines[phase]
    return Trial(device, kind, phase, {sim: [f"{LINE_FAULTS[kind]}@{pattern}"]})


@pytest.fixture(scope="module")
def frames3(tmp_path_factory):
    return synthetic_frames(tmp_path_factory.mktemp("f3") / "frames.zarr", views=3)


def _printer(workdir, device: str, faults) -> SimulatedPrinter:
    stage, shutter = ("grbl", "grbl") if device == "grbl" else ("smc100", "sc10")
    # moves of 3 mm take ~0.1 s, so a line sent right after a move's start finds it
    # moving; the GRBL is set up as a stock controller may be: a G54 work offset, a G20
    # startup line, work positions ($10=0) in inches ($13=1) in its reports
    return SimulatedPrinter(workdir, stage=stage, shutter=shutter, views=3,
                            exposure=(EXPOSURE[device],) * 3, timeout=0.3, faults=faults,
                            sim_args={"grbl": ["--set", "110=18000", "--set", "111=18000",
                                               "--set", "120=1000", "--set", "121=1000",
                                               "--offset", "G54=-40,-30,0", "--startup",
                                               "G20", "--set", "10=0", "--set", "13=1"],
                                      "smc100": ["--velocity", "30", "--accel", "1000"],
                                      "sc10": ["--byte-time", "0.0002"]})


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="holostream")
    add_cli(parser.add_subparsers())
    return parser


def _run_command(command: str) -> tuple[int, str]:
    """Run a ``holostream expose …`` line as printed, in this process; (code, stderr)."""
    words = shlex.split(command)
    assert words[:2] == ["holostream", "expose"], command
    args = _parser().parse_args(words[1:])
    args.quiet = True
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = args.func(args)
    return code, err.getvalue()


@contextlib.contextmanager
def _disk(event: str, how: str, index: int = 1):
    """``os.write`` of the journal's ``event`` record of exposure ``index`` tears (a
    part is written, then the file-size limit) or fails (the disk is full)."""
    real = os.write
    journal_fd: list[int] = []

    def write(fd, data):
        raw = bytes(data)
        if fd in journal_fd:  # the limit is reached: the rest of it, and all after
            raise OSError(errno.EFBIG if how == "torn" else errno.ENOSPC, "disk")
        if raw.startswith(f'{{"event":"{event}","i":{index},'.encode()):
            journal_fd.append(fd)
            if how == "torn":
                return real(fd, raw[:30])  # a short count, no error (RLIMIT_FSIZE)
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, data)
    os.write = write  # type: ignore[assignment]
    try:
        yield
    finally:
        os.write = real  # type: ignore[assignment]


def _first_run(t: Trial, sp: SimulatedPrinter, frames, journal) -> tuple[int, str]:
    if t.subprocess:
        job = subprocess.run(
            [sys.executable, "-m", "holostream.cli", "-q", "expose", str(frames.path),
             "--printer", str(sp.printer_path), "--journal", str(journal), "--mode",
             "achromatic"], capture_output=True, text=True, timeout=60)
        return job.returncode, job.stderr
    err = io.StringIO()
    with contextlib.redirect_stderr(err), (
            _disk(*t.journal_fault) if t.journal_fault else contextlib.nullcontext()):
        code = run_expose(frames.path, sp.printer_path, journal=journal, mode="achromatic",
                          progress=False)
    return code, err.getvalue()


def _commands(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("holostream expose ")]


def _opened(sp: SimulatedPrinter) -> int:
    return len(sp.physical_exposures())


def run_trial(t: Trial, workdir, frames) -> None:
    """One fault, then resumes as told, then the checks (raises AssertionError)."""
    journal = workdir / "plate.jsonl"
    with _printer(workdir / "sim", t.device, t.faults) as sp:
        code, err = _first_run(t, sp, frames, journal)
        if code in (3, 4):  # one line saying what happened, then the command(s) alone
            lines = err.splitlines()
            assert len(lines) in (2, 3) and lines[0].startswith("holostream: error: "), err
            assert all(c.startswith("holostream expose ") for c in lines[1:]), err
        if t.journal_fault and t.journal_fault[0] == "done":  # the slit was exposed
            assert code == 3 and "a decision is needed" in err, err
        shutter_log = sp.sims[sp.shutter]
        if re.search(r"; shutter closed[,;]", err):  # as reported: the device must agree
            assert all(c is not None for _, c in shutter_intervals(shutter_log.events())), err
        for name in t.faults:  # power-cycle the faulted controller (the fault gone)
            sp.start(name, faults=[])
        base = (f"holostream expose {shlex.quote(str(frames.path))} --printer "
                f"{shlex.quote(str(sp.printer_path))} --mode achromatic --journal "
                f"{shlex.quote(str(journal))} --resume")
        runs = 0
        while code != 0:
            runs += 1
            assert runs <= 4, (code, err)
            assert code in (3, 4, -9, 137, 143, 130) or err.count("\n") >= 1, (code, err)
            commands = _commands(err) or [base]
            if len(commands) > 1:  # a decision: the operator looks at the plate
                with Journal.open(journal, repair=False) as j:
                    done = len(j.state().done)
                opened = _opened(sp) > done
                commands = [c for c in commands
                            if c.endswith("--assume-exposed" if opened else "--redo-last")]
            code, err = _run_command(commands[0])
        plan = make_plan(frames, load_printer(sp.printer_path), mode="achromatic")
        physical = sp.physical_exposures()
        where = Counter((round(p.position["x"], 3), round(p.position["y"], 3))
                        for p in physical)
        planned = {(round(e.target["x"], 3), round(e.target["y"], 3)) for e in plan.exposures}
        assert set(where) == planned, (where, planned)
        assert max(where.values()) == 1, where
        assert all(p.closed is not None and not p.moved for p in physical)


def _trial_in_worker(combo: tuple[str, str, str], workdir: str, frames: str) -> str | None:
    """One trial in a worker process (its jobs handle signals in its main thread, and
    trials overlap their waits): None if it held, else what failed."""
    from holostream.store.frames import FrameStore

    t = trial(*combo)
    assert isinstance(t, Trial)
    try:
        run_trial(t, Path(workdir), FrameStore(frames))
    except Exception as exc:  # noqa: BLE001 - reported with the combination
        return f"{' / '.join(combo)}: {type(exc).__name__}: {str(exc)[:400]}"
    return None


def run_matrix(workdir: Path, frames, workers: int = 4) -> tuple[int, int, int, list[str]]:
    """Every combination: (held, tried, meaningless, failures)."""
    import multiprocessing

    combos = [(d, k, p) for d in DEVICES for k in KINDS for p in PHASES]
    trials = [c for c in combos if isinstance(trial(*c), Trial)]
    meaningless = len(combos) - len(trials)
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        results = list(pool.map(_trial_in_worker, trials,
                                [str(workdir / f"{n:03d}") for n in range(len(trials))],
                                [str(frames.path)] * len(trials)))
    failures = [r for r in results if r is not None]
    return len(trials) - len(failures), len(trials), meaningless, failures


def test_fault_matrix(tmp_path, frames3, capsys):
    workers = int(os.environ.get("HOLOSTREAM_FAULT_WORKERS", "4"))
    held, tried, meaningless, failures = run_matrix(tmp_path, frames3, workers)
    with capsys.disabled():
        print(f"\nfault matrix: {len(KINDS)} faults × {len(PHASES)} phases × "
              f"{len(DEVICES)} devices = {len(KINDS) * len(PHASES) * len(DEVICES)}: "
              f"{held} held / {tried} tried, {meaningless} physically meaningless")
        for f in failures:
            print("  FAILED", f)
    assert not failures


if __name__ == "__main__":  # one trial by hand: DEVICE KIND PHASE WORKDIR FRAMES
    failure = _trial_in_worker(tuple(sys.argv[1:4]), sys.argv[4], sys.argv[5])
    print(failure or "held")
    sys.exit(1 if failure else 0)
