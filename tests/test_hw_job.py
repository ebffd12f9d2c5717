"""Exposure jobs end to end against the simulators (each in its own process, on a pty)."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator

import pytest

from holostream.hw.expose import run_expose
from holostream.hw.exposure_plan import make_plan
from holostream.hw.journal import Journal
from holostream.hw.print_demo import SimulatedPrinter, synthetic_frames
from holostream.hw.printer import load_printer
from holostream.hw.separation import image_digest, separation_image
from holostream.hw.simulators.analysis import shutter_intervals

TIMING = 0.005
"""How much longer than planned an exposure may last (s). Device-timed events are
stamped with the simulator's own timer (``tm``, exact to the microsecond), so only the
delivery of a batch of lines over the pty can lengthen one: a read split by a loaded
machine's scheduler (a few ms at worst). An exposure is never shorter than planned."""


@pytest.fixture(scope="module")
def frames100(tmp_path_factory):
    return synthetic_frames(tmp_path_factory.mktemp("f100") / "frames.zarr", views=100)


@pytest.fixture(scope="module")
def frames4(tmp_path_factory):
    return synthetic_frames(tmp_path_factory.mktemp("f4") / "frames.zarr", views=4)


def _key(target) -> tuple[float, float]:
    return round(target["x"], 3), round(target["y"], 3)


def assert_plate_exposed_once(sp: SimulatedPrinter, frames) -> None:
    """Every planned slit got exactly one opening, at rest, and the shutter is closed."""
    plan = make_plan(frames, load_printer(sp.printer_path))
    physical = sp.physical_exposures()
    seen = Counter(_key(p.position) for p in physical)
    assert set(seen) == {_key(e.target) for e in plan.exposures}
    assert max(seen.values()) == 1, [k for k, n in seen.items() if n > 1]
    assert all(p.closed is not None and not p.moved for p in physical)
    assert shutter_intervals(sp.sims[sp.shutter].events())[-1][1] is not None


def wait_until(ready: Callable[[], bool], what: str, timeout: float = 30.0,
               poll: float = 0.005) -> None:
    """Poll ``ready()`` until true; fail the test, naming ``what``, after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not ready():
        if time.monotonic() >= deadline:
            pytest.fail(f"{what} within {timeout:g} s")
        time.sleep(poll)


@contextlib.contextmanager
def expose_process(frames, sp: SimulatedPrinter, journal,
                   stderr: int = subprocess.DEVNULL) -> Iterator[subprocess.Popen]:
    """``holostream -q expose`` of ``frames`` on ``sp`` in its own process (to signal it),
    killed on the way out if it still runs."""
    job = subprocess.Popen(
        [sys.executable, "-m", "holostream.cli", "-q", "expose", str(frames.path),
         "--printer", str(sp.printer_path), "--journal", str(journal)],
        stdout=subprocess.DEVNULL, stderr=stderr)
    try:
        yield job
    finally:
        if job.poll() is None:
            job.kill()
        job.wait(10)


def shutter_open_in(sp: SimulatedPrinter, exposure: int) -> Callable[[], bool]:
    """Whether the GRBL shutter is open for the ``exposure``-th time (1-based)."""
    def ready() -> bool:
        opened = shutter_intervals(sp.sims["grbl"].events())
        return len(opened) >= exposure and opened[-1][1] is None
    return ready


def test_full_rainbow_job(tmp_path, frames100):
    journal = tmp_path / "plate.jsonl"
    with SimulatedPrinter(tmp_path / "sim", exposure=(0.005, 0.005, 0.01)) as sp:
        assert run_expose(frames100.path, sp.printer_path, journal=journal,
                          progress=False) == 0
        physical = sp.physical_exposures()
        shutter = sp.sims["grbl"].events("shutter")
    plan = make_plan(frames100, load_printer(sp.printer_path))
    assert len(plan) == 300 and len(physical) == 300
    digests = {}
    for e, p in zip(plan.exposures, physical, strict=True):
        assert e.seconds - 1e-6 <= p.duration <= e.seconds + TIMING, (e.index, p.duration)
        assert p.position["x"] == pytest.approx(e.target["x"], abs=1e-6)
        assert p.position["y"] == pytest.approx(e.target["y"], abs=1e-6)
        assert not p.moved
        key = (e.view, e.separation)
        if key not in digests:
            digests[key] = image_digest(separation_image(frames100, e.view, e.separation,
                                                         plan.display_size))
        assert p.digest == digests[key]
    assert len({_key(p.position) for p in physical}) == 300  # one per slit per band
    assert shutter[-1]["open"] is False
    records = [json.loads(x) for x in journal.read_text().splitlines()]
    starts = [r for r in records if r["event"] == "start"]
    assert [r["i"] for r in starts] == list(range(300))
    assert [r["digest"] for r in starts] == [p.digest for p in physical]
    assert records[-1]["event"] == "complete"
    # resuming a complete plate exposes nothing
    assert run_expose(frames100.path, sp.printer_path, journal=journal, resume=True,
                      progress=False) == 0


# (simulator, fault, stage, shutter, fault hits an exposure in progress): every fault
# kind on every device (a garbled or lost *query* is asked again, so those faults hit
# commands or the never-repeated SMC100 TE); a fault in the SC10's set-up (open=,
# open?, ens?) comes before the shutter could open: an ordinary fault, no decision
FAULTS = {
    "grbl-noreply": ("grbl", "noreply@^M8$#4", "grbl", "grbl", True),
    "grbl-delay": ("grbl", "delay:0.6@G53 G0#5", "grbl", "grbl", False),
    "grbl-garble": ("grbl", "garble@^M9$#3", "grbl", "grbl", True),
    "grbl-alarm": ("grbl", r"alarm@^G4 P\d*\.\d#5", "grbl", "grbl", True),
    "grbl-disconnect": ("grbl", r"disconnect:0.2@^G4 P\d*\.\d#4", "grbl", "grbl", True),
    "sc10-error": ("sc10", "error@^ens$#2", "smc100", "sc10", True),
    "sc10-disconnect": ("sc10", "disconnect:0.2@^ens$#2", "smc100", "sc10", True),
    "sc10-setup-disconnect": ("sc10", r"disconnect:0.2@^open\?$#2", "smc100", "sc10", False),
    "smc100-alarm": ("smc100", "alarm@^1PA#4", "smc100", "sc10", False),
    "smc100-delay": ("smc100", r"delay:0.6@^2TE$#3", "smc100", "sc10", False),
    "grbl-error": ("grbl", "error@G53 G0#3", "grbl", "grbl", False),
    "sc10-noreply": ("sc10", "noreply@^ens$#2", "smc100", "sc10", True),
    "sc10-delay": ("sc10", "delay:0.6@^open=#2", "smc100", "sc10", False),  # set-up
    "sc10-setup-noreply": ("sc10", "noreply@^open=#2", "smc100", "sc10", False),
    "sc10-garble": ("sc10", "garble@^ens$#2", "smc100", "sc10", True),
    "sc10-alarm": ("sc10", "alarm:0.3@^ens$#3", "smc100", "sc10", True),
    "smc100-noreply": ("smc100", "noreply@^1PA#3", "smc100", "sc10", False),
    "smc100-garble": ("smc100", "garble@^2TE$#4", "smc100", "sc10", False),
    "smc100-error": ("smc100", "error:G@^2PA#2", "smc100", "sc10", False),
    "smc100-disconnect": ("smc100", "disconnect:0.2@^1PA#3", "smc100", "sc10", False),
}


@pytest.mark.parametrize("case", list(FAULTS))
def test_fault_stops_safely_and_resume_completes(tmp_path, frames4, case):
    sim, fault, stage, shutter, during = FAULTS[case]
    journal = tmp_path / "plate.jsonl"
    with SimulatedPrinter(tmp_path / "sim", stage=stage, shutter=shutter, views=4,
                          faults={sim: [fault]}) as sp:
        assert run_expose(frames4.path, sp.printer_path, journal=journal,
                          progress=False) == 3
        assert any(e["event"] == "fault" for e in sp.sims[sim].events())
        # safe: shutter closed in the device, journal consistent, the fault recorded
        assert all(c is not None for _, c in shutter_intervals(sp.sims[shutter].events()))
        j = Journal.open(journal)
        st, last = j.state(), j.records[-1]
        j.close()
        assert last["event"] == "fault" and last["shutter"] == "closed"
        assert last["during_exposure"] is during
        assert (st.pending is not None) is during
        sp.start(sim, faults=[])  # the device is healthy again
        decision = {}
        if during:
            assert run_expose(frames4.path, sp.printer_path, journal=journal, resume=True,
                              progress=False) == 4
            # the operator looks: did the shutter open for the interrupted exposure?
            opened = len(sp.physical_exposures()) > len(st.done)
            decision = {"assume_exposed": True} if opened else {"redo_last": True}
        assert run_expose(frames4.path, sp.printer_path, journal=journal, resume=True,
                          progress=False, **decision) == 0
        assert_plate_exposed_once(sp, frames4)
        if sim == stage:  # restarted = power-cycled: the resumed job referenced it again
            events = sp.sims[sim].events()
            ready = max(i for i, e in enumerate(events) if e["event"] == "ready")
            kinds = [e["event"] for e in events[ready:] if e["event"] in ("home", "move")]
            assert kinds and kinds[0] == "home", kinds
    assert Journal.open(journal).state().complete


def test_sigkill_mid_exposure_needs_an_explicit_decision(tmp_path, frames4, capsys):
    journal = tmp_path / "plate.jsonl"
    with SimulatedPrinter(tmp_path / "sim", views=4, exposure=(0.1, 0.1, 0.1)) as sp:
        def exposing_3() -> bool:
            lines = journal.read_text().splitlines() if journal.exists() else []
            last = json.loads(lines[-1]) if lines else {}
            return last.get("event") == "start" and last["i"] == 2 \
                and shutter_open_in(sp, 1)()
        with expose_process(frames4, sp, journal) as job:
            wait_until(exposing_3, "the job did not reach exposure 3")
            os.kill(job.pid, signal.SIGKILL)
        time.sleep(0.3)  # the controller finishes the dwell it was given and closes
        assert shutter_intervals(sp.sims["grbl"].events())[-1][1] is not None
        capsys.readouterr()
        assert run_expose(frames4.path, sp.printer_path, journal=journal, resume=True,
                          progress=False) == 4
        err = capsys.readouterr().err
        assert "exposure 3/12 (red band, view 2) was started but not recorded as " \
               "finished" in err and "--assume-exposed" in err and "--redo-last" in err
        assert run_expose(frames4.path, sp.printer_path, journal=journal, resume=True,
                          assume_exposed=True, progress=False) == 0
        assert_plate_exposed_once(sp, frames4)


def test_sigterm_closes_the_shutter_and_records_the_fault(tmp_path, frames4):
    journal = tmp_path / "plate.jsonl"
    with SimulatedPrinter(tmp_path / "sim", views=4, exposure=(0.2, 0.2, 0.2)) as sp:
        with expose_process(frames4, sp, journal, stderr=subprocess.PIPE) as job:
            wait_until(shutter_open_in(sp, 2), "the job did not reach exposure 2")
            job.send_signal(signal.SIGTERM)
            _, err = job.communicate(timeout=20)
        assert job.returncode == 3
        assert b"terminated by a signal" in err and b"--assume-exposed" in err
        opened = shutter_intervals(sp.sims["grbl"].events())
        assert opened[-1][1] is not None and opened[-1][1] - opened[-1][0] < 0.2
        j = Journal.open(journal)
        assert j.records[-1]["event"] == "fault" and j.records[-1]["shutter"] == "closed"
        assert j.state().pending == 1
        j.close()


def test_plan_beyond_travel_is_refused_before_any_motion(tmp_path, frames4, capsys):
    journal = tmp_path / "plate.jsonl"
    with SimulatedPrinter(tmp_path / "sim", views=4,
                          stage_override={"y": {"origin": -240.0}}) as sp:
        assert run_expose(frames4.path, sp.printer_path, journal=journal,
                          progress=False) == 2
        assert "outside the stage travel" in capsys.readouterr().err
        assert not journal.exists()
        events = [e["event"] for e in sp.sims["grbl"].events()]
        assert events == ["port", "ready"]  # never even spoken to
    # wider printer limits than the controller reports: refused after connecting, unmoved
    with SimulatedPrinter(tmp_path / "sim2", views=4,
                          stage_override={"x": {"min": -500.0, "origin": -400.0}}) as sp:
        assert run_expose(frames4.path, sp.printer_path, journal=tmp_path / "j2.jsonl",
                          progress=False) == 2
        assert "as reported by the stage controller" in capsys.readouterr().err
        assert not sp.sims["grbl"].events("move")
        assert not sp.sims["grbl"].events("shutter")


def test_unreachable_shutter_is_reported_as_unknown(tmp_path, frames4, capsys, caplog):
    caplog.set_level(logging.DEBUG, logger="holostream.hw")  # the details are debug records
    journal = tmp_path / "plate.jsonl"
    with SimulatedPrinter(tmp_path / "sim", views=4,
                          faults={"grbl": [r"disconnect:-1@^G4 P\d*\.\d#2"]}) as sp:
        assert run_expose(frames4.path, sp.printer_path, journal=journal,
                          progress=False) == 3
        err = capsys.readouterr().err
        assert "shutter unknown (CHECK THE SHUTTER BY HAND)" in err
        assert "GRBL: could not confirm the shutter closed" in caplog.text
        assert "GRBL: GRBL:" not in err + caplog.text
        # the controller is still holding the output on: nobody could reach it
        assert shutter_intervals(sp.sims["grbl"].events())[-1][1] is None
    j = Journal.open(journal)
    last = j.records[-1]
    assert last["event"] == "fault" and last["shutter"] == "unknown"
    assert last["during_exposure"] and j.state().pending == 1
    j.close()


def _offline_printer(tmp_path, **kw) -> SimulatedPrinter:
    """A printer description wired to simulator ports that do not exist (none started)."""
    sp = SimulatedPrinter(tmp_path / "offline", views=4, **kw)
    sp.workdir.mkdir(parents=True, exist_ok=True)
    sp.write_printer()
    return sp


def test_a_second_job_on_a_held_journal_is_refused_and_writes_nothing(tmp_path, frames4,
                                                                      capsys):
    from holostream.hw.job import plan_header

    sp = _offline_printer(tmp_path)
    journal = tmp_path / "plate.jsonl"
    plan = make_plan(frames4, load_printer(sp.printer_path))
    held = Journal.create(journal, plan_header(plan))  # "the other job"
    held.append({"event": "session", "session": 1, "pid": os.getpid(), "resume": False})
    held.append({"event": "start", "i": 0})
    before = journal.read_bytes()
    try:
        for kw in ({}, {"resume": True}, {"resume": True, "assume_exposed": True},
                   {"resume": True, "redo_last": True}, {"dry_run": True}):
            capsys.readouterr()
            assert run_expose(frames4.path, sp.printer_path, journal=journal,
                              progress=False, **kw) == 2, kw
            err = capsys.readouterr().err
            assert err.count("\n") == 1, err
            assert f"another job holds this journal (pid {os.getpid()})" in err, (kw, err)
            assert journal.read_bytes() == before
    finally:
        held.close()
    # released: the resume now gets as far as the decision it needs
    assert run_expose(frames4.path, sp.printer_path, journal=journal, resume=True,
                      progress=False) == 4


def test_a_wrong_port_fails_fast_and_leaves_no_journal(tmp_path, frames4, capsys):
    sp = _offline_printer(tmp_path)
    journal = tmp_path / "plate.jsonl"
    not_a_tty = tmp_path / "regular-file"
    not_a_tty.write_text("")
    for port, why in ((tmp_path / "no-such-port", "does not exist"),
                      (not_a_tty, "is not a serial port")):
        t0 = time.monotonic()
        assert run_expose(frames4.path, sp.printer_path, [f"grbl={port}"], journal=journal,
                          progress=False) == 2
        assert time.monotonic() - t0 < 2.0
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and why in err and str(port) in err, err
        assert "CHECK THE SHUTTER" not in err
        assert not journal.exists()


def test_two_quick_ctrl_c_still_close_the_shutter_and_record_the_fault(tmp_path, frames4):
    journal = tmp_path / "plate.jsonl"
    with SimulatedPrinter(tmp_path / "sim", views=4, exposure=(0.3, 0.3, 0.3)) as sp:
        with expose_process(frames4, sp, journal, stderr=subprocess.PIPE) as job:
            wait_until(shutter_open_in(sp, 2), "the job did not reach exposure 2")
            job.send_signal(signal.SIGINT)
            time.sleep(0.003)  # the second lands while the shutter is being closed
            job.send_signal(signal.SIGINT)
            _, err = job.communicate(timeout=20)
        assert job.returncode == 3, err
        assert b"interrupted (Ctrl-C)" in err and b"before the job started" not in err
        assert b"shutter closed" in err
        opened = shutter_intervals(sp.sims["grbl"].events())
        assert opened[-1][1] is not None and opened[-1][1] - opened[-1][0] < 0.25
        with Journal.open(journal) as j:
            last = j.records[-1]
            assert last["event"] == "fault" and last["shutter"] == "closed"
            assert last["during_exposure"] and j.state().pending == 1


@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM"])
def test_simulators_do_not_outlive_a_killed_print_demo(tmp_path, frames4, how):
    out = tmp_path / "out"
    sim = out / "printer-sim"
    demo = subprocess.Popen(
        [sys.executable, "-c", "import sys; from holostream.hw.print_demo import run_print_demo; "
         f"sys.exit(run_print_demo({str(out)!r}, {str(frames4.path)!r}, progress=False))"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    logs = [sim / "grbl.events.jsonl", sim / "display.events.jsonl"]

    def events(path):
        return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []

    def all_logged(event: str) -> bool:
        return all(any(e["event"] == event for e in events(p)) for p in logs)

    def started() -> bool:
        assert demo.poll() is None, "the demo ended before it could be killed"
        return all_logged("ready")
    try:
        wait_until(started, "the simulators did not start")
        demo.send_signal(getattr(signal, how))
        demo.wait(20)
        wait_until(lambda: all_logged("exit"), "the simulators did not exit", timeout=10,
                   poll=0.02)
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait(10)
    if how == "SIGKILL":
        assert all(events(p)[-2]["event"] == "orphaned" for p in logs)
    else:
        assert demo.returncode in (3, 143)  # stopped in the job, or before it


def test_the_documented_by_hand_recipe_works(tmp_path):
    """docs/hardware.md "Running a job by hand", followed step by step (its ``$`` lines
    and its printer.toml), with ``/tmp/hs`` moved into a scratch folder."""
    import re
    import shlex
    from pathlib import Path

    doc = (Path(__file__).resolve().parent.parent / "docs" / "hardware.md").read_text()
    section = doc.split("## Running a job by hand", 1)[1].split("\n## ", 1)[0]
    root = str(tmp_path / "hs")
    os.makedirs(root)
    section = section.replace("/tmp/hs", root)
    toml = re.search(r"```toml\n(.*?)```", section, re.S).group(1)
    (tmp_path / "hs" / "printer.toml").write_text(
        "\n".join(line[3:] if line.startswith("   ") else line for line in toml.splitlines()))
    commands = [line.strip()[2:] for line in section.splitlines()
                if line.strip().startswith("$ ")]
    assert len(commands) == 7
    background: list[subprocess.Popen] = []
    outputs = []
    try:
        for command in commands:
            words = shlex.split(command)
            detached = words[-1] == "&"
            words = [w for w in words if w != "&"]
            if words[0] == "python":
                words[0] = sys.executable
            elif words[0] == "holostream":
                words[:1] = [sys.executable, "-m", "holostream.cli"]
            if detached:
                background.append(subprocess.Popen(words, stdout=subprocess.DEVNULL,
                                                   stderr=subprocess.DEVNULL))
                log = Path(words[words.index("--log") + 1])
                wait_until(lambda log=log: '"ready"' in (log.read_text() if log.exists() else ""),
                           f"{command} did not log ready", timeout=20, poll=0.01)
                continue
            done = subprocess.run(words, capture_output=True, text=True, timeout=60)
            assert done.returncode == 0, (command, done.stderr)
            outputs.append(done.stdout)
    finally:
        for process in background:
            process.terminate()
            process.wait(10)
    assert "plan: rainbow, 12 exposures" in outputs[1]
    assert "exposed 12 of 12" in outputs[2]
    assert outputs[3].count('"shutter"') == 24  # 12 openings, 12 closings
    assert outputs[4].strip() == "12 openings"
    with Journal.open(tmp_path / "hs" / "plate.jsonl") as j:
        assert j.state().complete


def test_a_plate_with_exposures_is_not_exposed_again_under_another_journal(tmp_path, frames4,
                                                                          capsys):
    first, second = tmp_path / "plate.jsonl", tmp_path / "again.jsonl"
    with SimulatedPrinter(tmp_path / "sim", views=4) as sp:
        assert run_expose(frames4.path, sp.printer_path, journal=first, progress=False) == 0
        plate = Journal.open(first).header["plate"]
        assert plate.startswith("P-") and plate in capsys.readouterr().out
        opened = len(sp.physical_exposures())
        # another journal (or mode) on the same printer: the plate may still be in it
        for kw in ({}, {"mode": "achromatic"}, {"plate": plate, "new_plate": True}):
            assert run_expose(frames4.path, sp.printer_path, journal=second, progress=False,
                              **kw) == 2, kw
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and plate in err, err
            assert ("--new-plate" in err) if "plate" not in kw else ("already has" in err)
            assert not second.exists()
        assert len(sp.physical_exposures()) == opened  # nothing was exposed again
        # the operator loaded a fresh plate and says so
        assert run_expose(frames4.path, sp.printer_path, journal=second, progress=False,
                          new_plate=True, plate="H1-0002") == 0
        assert Journal.open(second).header["plate"] == "H1-0002"
        registry = (sp.printer_path.parent / "printer.plates.jsonl").read_text()
        assert [json.loads(x)["plate"] for x in registry.splitlines()] == [plate, "H1-0002"]


def test_a_port_held_by_another_program_is_refused_with_exit_2(tmp_path, frames4, capsys):
    """As the docs say (bad input, exit 2), naming who holds it; nothing is sent."""
    import serial

    journal = tmp_path / "plate.jsonl"
    with SimulatedPrinter(tmp_path / "sim", views=4) as sp:
        other = serial.Serial(str(sp.sims["grbl"].link), 115200, exclusive=True)
        try:
            assert run_expose(frames4.path, sp.printer_path, journal=journal,
                              progress=False) == 2
        finally:
            other.close()
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "is held by another program" in err, err
        assert f"(pid {os.getpid()})" in err, err
        assert not journal.exists()
        assert [e["event"] for e in sp.sims["grbl"].events()] == ["port", "ready"]
