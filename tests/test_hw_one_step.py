"""One-step printing: the printer description with [hogels], the exposure plan over the
hogel grid, and hogel jobs on the simulators (real pseudo-terminals) with the
flat-format printer's journal, plate and fault guarantees."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from clitools import run_cli

from holostream.errors import ParameterError
from holostream.hw.expose import run_expose
from holostream.hw.journal import Journal
from holostream.hw.one_step_plan import hogel_order, make_hogel_plan
from holostream.hw.print_demo import SimulatedPrinter, synthetic_frames, synthetic_hogel_frames
from holostream.hw.printer import OneStepPrinter, load_calibration, load_printer, to_toml
from holostream.hw.separation import image_digest, separation_image
from holostream.hw.simulators.analysis import shutter_intervals
from holostream.params import HogelGeometry
from holostream.store.frames import FrameWriter

DOCS = Path(__file__).resolve().parent.parent / "docs"
GRID = HogelGeometry(columns=8, rows=6, pitch=2.0, directions=(16, 12),
                     field_of_view=(30.0, 30.0))
"""8 × 6 hogels: several rows in each direction of the serpentine, quick to expose."""
TIMING = 0.005
"""How much longer than planned an opening may last (s); see tests/test_hw_job.py."""


@pytest.fixture(scope="module")
def hogel_frames(tmp_path_factory):
    return synthetic_hogel_frames(tmp_path_factory.mktemp("hogels") / "frames.zarr", GRID)


def printer_doc(**tables) -> dict:
    """A one-step description of GRID on the default plate and stage (unmoved by the
    tests' changes unless they say so): 50 mm/s, 500 mm/s², 10 ms per hogel."""
    doc = {"hogels": GRID.to_dict(),
           "stage": {"x": {"rate": 50.0, "acceleration": 500.0},
                     "y": {"rate": 50.0, "acceleration": 500.0, "sign": -1, "origin": -127.0}},
           "devices": {"shutter": "sc10", "stage": "smc100", "display_size": [32, 24],
                       "display_latency": 0.01},
           "calibration": {"exposure": 0.01, "settle": 0.1}}
    for name, values in tables.items():
        doc[name] = {**doc.get(name, {}), **values} if values is not None else None
    return {k: v for k, v in doc.items() if v is not None}


def write_printer(tmp_path, doc, name="one-step.toml") -> Path:
    path = tmp_path / name
    path.write_text(to_toml(doc))
    return path


def trapezoid(d: float, v: float, a: float) -> float:
    """Rest-to-rest move time over d mm at rate v, acceleration a (by hand)."""
    return d / v + v / a if d >= v * v / a else 2 * math.sqrt(d / a)


# ---------------------------------------------------------------- the description


def test_the_shipped_example_is_a_64_by_64_one_step_printer(tmp_path, capsys):
    printer = load_printer(DOCS / "one-step.toml")
    assert isinstance(printer, OneStepPrinter)
    h = printer.hogels
    assert (h.columns, h.rows, h.directions) == (64, 64, (64, 64))
    assert printer.separation == "green"  # a 532 nm laser
    rc, out, _ = run_cli(capsys, "printer", "show", DOCS / "one-step.toml")
    assert rc == 0 and "64 columns × 64 rows = 4096 hogels" in out
    assert "needs -106.500 … -43.500" in out  # 75 ∓ 31.5 mm, sign −1
    rc, text, _ = run_cli(capsys, "printer", "show", DOCS / "one-step.toml", "--toml")
    assert rc == 0
    (tmp_path / "again.toml").write_text(text)
    assert load_printer(tmp_path / "again.toml").to_dict() == printer.to_dict()


def test_hogel_centres_and_stage_targets(tmp_path):
    printer = load_printer(write_printer(tmp_path, printer_doc()))
    xs, ys = printer.positions_on_plate()
    assert xs == [-7.0, -5.0, -3.0, -1.0, 1.0, 3.0, 5.0, 7.0]
    assert ys == [5.0, 3.0, 1.0, -1.0, -3.0, -5.0]  # row 0 at the top, y up
    # x: origin −160, sign +1; y: origin −127, sign −1 (the plate moves)
    assert printer.target(0, 0) == {"x": -167.0, "y": -132.0}
    assert printer.target(5, 7) == {"x": -153.0, "y": -122.0}


@pytest.mark.parametrize("change, words", [
    ({"hogels": {"spacing": 1.0}}, "[hogels] has unknown key(s): spacing"),
    ({"slits": {"width": 3}}, "unknown table(s) slits in a one-step printer"),
    ({"geometry": {"views": 4}}, "either [geometry] (flat format"),
    ({"plate": {"achromatic_height": 10.0}}, "unknown key(s) in [plate]: achromatic_height"),
    ({"calibration": {"view_scale": [1.0]}}, "unknown key(s) in [calibration]: view_scale"),
    ({"plate": {"width": 15.0}}, "8 × 6 hogels of 2 mm (16 × 12 mm) do not fit on a 15 × 254"),
    ({"hogels": {"columns": 200}}, "do not fit on a 320 × 254 mm plate"),
    ({"stage": {"x": {"min": -160.0}}}, "the hogel columns need stage x = -167.000..-153.000"
                                       " mm, outside the stage travel -160..0 mm"),
    ({"stage": {"y": {"max": -125.0}}}, "the hogel rows need stage y = -132.000..-122.000"),
    ({"optics": {"aperture": 2.5}}, "optics.aperture 2.5 mm is wider than the hogel pitch"),
    ({"optics": {"recording": "transmission", "reference_angle": 10.0}},
     "inside the object beam's cone (±15°"),
    ({"optics": {"recording": "hologram"}}, "optics.recording must be one of"),
    ({"devices": {"display_size": [12, 12]}}, "fewer pixels than the hogel image (16 × 12"),
    ({"calibration": {"exposure": {"red": 0.1}}}, "calibration.exposure must be a number"),
])
def test_bad_descriptions_are_refused_in_one_line_naming_the_file(tmp_path, change, words):
    doc = printer_doc()
    for table, values in change.items():
        if table == "stage":
            for axis, v in values.items():
                doc["stage"][axis] = {**doc["stage"][axis], **v}
        else:
            doc[table] = {**doc.get(table, {}), **values}
    path = write_printer(tmp_path, doc)
    with pytest.raises(ParameterError) as err:
        load_printer(path)
    text = str(err.value)
    assert text.startswith(f"{path}: ") and "\n" not in text
    assert words in text, text


def test_a_transmission_reference_outside_the_cone_is_accepted(tmp_path):
    path = write_printer(tmp_path, printer_doc(optics={"recording": "transmission",
                                                       "reference_angle": -40.0}))
    assert load_printer(path).optics.recording == "transmission"


# ---------------------------------------------------------------- the plan


def test_the_plan_is_serpentine_one_exposure_per_hogel(tmp_path, hogel_frames):
    printer = load_printer(write_printer(tmp_path, printer_doc()))
    plan = make_hogel_plan(hogel_frames, printer)
    assert len(plan) == 48
    order = [(e.row, e.column) for e in plan.exposures]
    assert order[:8] == [(0, c) for c in range(8)]
    assert order[8:16] == [(1, c) for c in range(7, -1, -1)]
    assert order[40:] == [(5, c) for c in range(7, -1, -1)]
    assert sorted(order) == [(r, c) for r in range(6) for c in range(8)]
    assert [e.hogel for e in plan.exposures] == [r * 8 + c for r, c in order]
    assert [e.frame for e in plan.exposures] == [e.hogel for e in plan.exposures]
    for e in plan.exposures:
        assert e.target == printer.target(e.row, e.column)
        assert e.separation == "green" and e.seconds == 0.01 and e.settle == 0.1
    # every move is one pitch along one axis
    steps = [(abs(b.target["x"] - a.target["x"]), abs(b.target["y"] - a.target["y"]))
             for a, b in zip(plan.exposures[:-1], plan.exposures[1:], strict=True)]
    assert Counter(steps) == {(2.0, 0.0): 42, (0.0, 2.0): 5}
    assert plan.path_length() == {"x": 84.0, "y": 10.0}
    # the estimate: 47 moves of 2 mm (2·√(2/500) s each: the rate is never reached),
    # a settle after each move and before the first, 10 ms per hogel, display latency
    est = plan.estimate()
    assert est.motion == pytest.approx(47 * 2 * math.sqrt(2 / 500))
    assert est.motion == pytest.approx(47 * trapezoid(2.0, 50.0, 500.0))
    assert est.settle == pytest.approx(48 * 0.1)
    assert est.exposure == pytest.approx(48 * 0.01)
    assert est.display == pytest.approx(48 * 0.01)
    assert plan.header_extra() == {"order": "serpentine", "grid": [6, 8]}


def test_raster_order_flies_back_and_takes_longer(tmp_path, hogel_frames):
    printer = load_printer(write_printer(tmp_path, printer_doc()))
    serpentine = make_hogel_plan(hogel_frames, printer)
    raster = make_hogel_plan(hogel_frames, printer, serpentine=False)
    assert [(e.row, e.column) for e in raster.exposures] == [
        (r, c) for r in range(6) for c in range(8)]
    assert hogel_order(2, 3, serpentine=False) == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1),
                                                   (1, 2)]
    assert raster.path_length() == {"x": 6 * 14.0 + 5 * 14.0, "y": 10.0}
    # 42 moves of 2 mm, 5 fly-backs of 14 mm in x (the 2 mm in y at the same time)
    flyback = trapezoid(14.0, 50.0, 500.0)
    assert flyback == pytest.approx(14 / 50 + 50 / 500)
    assert raster.estimate().motion == pytest.approx(42 * trapezoid(2.0, 50.0, 500.0)
                                                     + 5 * flyback)
    assert raster.estimate().motion > serpentine.estimate().motion
    assert raster.digest != serpentine.digest  # the order decides the plate


def test_exposure_times_are_rounded_to_the_shutter_and_separation_chosen(tmp_path,
                                                                         hogel_frames):
    doc = printer_doc(devices={"shutter": "grbl", "stage": "grbl", "grbl_dwell_step": 0.05},
                      calibration={"exposure": 0.07}, optics={"laser_wavelength": 632.8})
    plan = make_hogel_plan(hogel_frames, load_printer(write_printer(tmp_path, doc)))
    assert {e.seconds for e in plan.exposures} == {0.1}
    assert {e.separation for e in plan.exposures} == {"red"}
    assert any("48 exposure time(s) rounded up to the shutter's 50 ms" in n for n in plan.notes)
    blue = make_hogel_plan(hogel_frames, load_printer(write_printer(tmp_path, doc)),
                           separation="blue")
    assert {e.separation for e in blue.exposures} == {"blue"} and blue.digest != plan.digest


def test_a_calibration_file_is_merged_over_the_one_step_printers(tmp_path, hogel_frames,
                                                                  capsys):
    printer = write_printer(tmp_path, printer_doc())
    cal = tmp_path / "cal.toml"
    cal.write_text("[calibration]\nexposure = 0.02\n")
    merged = load_calibration(cal, load_printer(printer).calibration)
    assert (merged.exposure, merged.settle) == (0.02, 0.1)  # settle kept
    assert run_expose(hogel_frames.path, printer, calibration=cal, dry_run=True) == 0
    assert "the green separation, 0.02 s" in capsys.readouterr().out
    cal.write_text("[calibration]\nexposure = {red = 0.02}\n")  # a flat-format table
    assert run_expose(hogel_frames.path, printer, calibration=cal, dry_run=True) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(cal) in err and "calibration.exposure must be a" in err


@pytest.mark.parametrize("other, words", [
    ({"pitch": 1.0}, "pitch 1 (printer: 2)"),
    ({"directions": (12, 16)}, "directions 12 × 16 (printer: 16 × 12)"),
    ({"columns": 6, "rows": 8}, "columns 6 (printer: 8), rows 8 (printer: 6)"),
    ({"field_of_view": (40.0, 30.0)}, "field_of_view 40 × 30 (printer: 30 × 30)"),
])
def test_frames_for_another_hogel_grid_are_refused(tmp_path, other, words, capsys):
    grid = HogelGeometry(**{**GRID.to_dict(), **other})
    frames = synthetic_hogel_frames(tmp_path / "other.zarr", grid)
    printer = write_printer(tmp_path, printer_doc())
    assert run_expose(frames.path, printer, dry_run=True) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(frames.path) in err, err
    assert "rendered for another hogel grid than the printer's" in err and words in err, err


def test_other_frames_are_refused(tmp_path, hogel_frames, capsys):
    printer = write_printer(tmp_path, printer_doc())
    views = synthetic_frames(tmp_path / "views.zarr", views=48, height=12, width=16)
    cases = [
        (views.path, printer, "the frames are a stereogram sequence, not hogel images"),
        (synthetic_hogel_frames(tmp_path / "grid.zarr", GRID, attrs={"grid": [8, 6]}).path,
         printer, "the frames' grid [8, 6] is not the printer's [6, 8]"),
        (synthetic_hogel_frames(tmp_path / "nohogels.zarr", GRID,
                                attrs={"hogels": None}).path,
         printer, "do not record their hogel grid"),
        (hogel_frames.path, None, "the frames are a hogel sequence, not stereogram views"),
    ]
    for frames, p, words in cases:
        assert run_expose(frames, p, dry_run=True, mode="achromatic" if p is None
                          else None) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and words in err, err
    # an unfinished hogel render is never exposed
    final = tmp_path / "partial.zarr"
    writer = FrameWriter(final, 48, 12, 16, band=12, attrs={"render_key": "k",
                                                            "camera": {"kind": "hogel"}})
    writer.write(slice(0, 1), slice(0, 12), np.zeros((1, 12, 16, 3), np.float32),
                 np.zeros((1, 12, 16), np.float32))
    assert run_expose(final, printer, dry_run=True) == 2
    assert "the render is incomplete" in capsys.readouterr().err


def test_dry_run_prints_count_travel_and_time_and_touches_nothing(tmp_path, hogel_frames,
                                                                  capsys):
    printer = write_printer(tmp_path, printer_doc())
    journal = tmp_path / "plate.jsonl"
    rc, out, err = run_cli(capsys, "expose", hogel_frames.path, "--printer", printer,
                           "--port", f"smc100={tmp_path / 'no-such-port'}", "--port",
                           f"sc10={tmp_path / 'no-such-port'}", "--journal", journal,
                           "--dry-run")
    assert rc == 0, err
    assert "plan: one-step, 48 hogel exposures of" in out
    assert "8 columns × 6 rows, pitch 2 mm (16 × 12 mm), 16 × 12 directions" in out
    assert "order: serpentine" in out and "travel: 47 moves, x 84.0 mm, y 10.0 mm" in out
    total = 47 * trapezoid(2.0, 50.0, 500.0) + 48 * (0.1 + 0.01 + 0.01)
    assert f"estimate: {total:.1f} s" in out, out
    assert "no device was touched" in out
    assert not journal.exists()
    rc, _, err = run_cli(capsys, "expose", hogel_frames.path, "--printer", printer,
                         "--mode", "rainbow", "--dry-run")
    assert rc == 2 and err.count("\n") == 1
    assert "--mode rainbow is for flat-format printers" in err


# ---------------------------------------------------------------- on the simulators


def sim_printer(workdir, **kw) -> SimulatedPrinter:
    return SimulatedPrinter(workdir, hogels=GRID.to_dict(), exposure=(0.005, 0.005, 0.005),
                            **kw)


def _key(target) -> tuple[float, float]:
    return round(target["x"], 3), round(target["y"], 3)


def assert_each_hogel_exposed_once(sp: SimulatedPrinter, frames) -> None:
    """From the simulators' own logs: one opening per hogel at its target, at rest, the
    hogel's own frame on the display, and the shutter closed at the end."""
    plan = make_hogel_plan(frames, load_printer(sp.printer_path))
    physical = sp.physical_exposures()
    seen = Counter(_key(p.position) for p in physical)
    assert set(seen) == {_key(e.target) for e in plan.exposures}
    assert max(seen.values()) == 1, [k for k, n in seen.items() if n > 1]
    assert all(p.closed is not None and not p.moved for p in physical)
    want = {_key(e.target): image_digest(separation_image(frames, e.frame, e.separation,
                                                          plan.display_size))
            for e in plan.exposures}
    assert all(p.digest == want[_key(p.position)] for p in physical)
    assert shutter_intervals(sp.sims[sp.shutter].events())[-1][1] is not None


def records(journal: Path) -> list[dict]:
    return [json.loads(x) for x in journal.read_text().splitlines()]


def test_a_full_hogel_job_and_its_journal(tmp_path, hogel_frames, capsys):
    journal = tmp_path / "plate.jsonl"
    with sim_printer(tmp_path / "sim") as sp:
        assert run_expose(hogel_frames.path, sp.printer_path, journal=journal,
                          progress=False) == 0
        physical = sp.physical_exposures()
        plan = make_hogel_plan(hogel_frames, load_printer(sp.printer_path))
        assert len(physical) == 48
        for e, p in zip(plan.exposures, physical, strict=True):  # in plan order
            assert p.position["x"] == pytest.approx(e.target["x"], abs=1e-6)
            assert p.position["y"] == pytest.approx(e.target["y"], abs=1e-6)
            assert e.seconds - 1e-6 <= p.duration <= e.seconds + TIMING, (e.index, p.duration)
        assert_each_hogel_exposed_once(sp, hogel_frames)
        rec = records(journal)
        head = rec[0]
        assert head["event"] == "plan" and head["mode"] == "one-step"
        assert head["plan_digest"] == plan.digest and head["exposures"] == 48
        assert head["order"] == "serpentine" and head["grid"] == [6, 8]
        assert head["printer"]["hogels"] == GRID.to_dict()
        assert head["calibration"] == {"exposure": 0.005, "settle": 0.0}
        starts = [r for r in rec if r["event"] == "start"]
        assert [(r["i"], r["hogel"], r["row"], r["column"]) for r in starts] == [
            (e.index, e.hogel, e.row, e.column) for e in plan.exposures]
        assert [r["digest"] for r in starts] == [p.digest for p in physical]
        assert [r["i"] for r in rec if r["event"] == "done"] == list(range(48))
        assert rec[-1]["event"] == "complete"
        plate = head["plate"]
        # a complete plate is not exposed again: resumed, nothing to do ...
        assert run_expose(hogel_frames.path, sp.printer_path, journal=journal, resume=True,
                          progress=False) == 0
        # ... and under another journal the used plate is refused
        capsys.readouterr()
        again = tmp_path / "again.jsonl"
        assert run_expose(hogel_frames.path, sp.printer_path, journal=again,
                          progress=False) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and plate in err and "--new-plate" in err, err
        assert not again.exists()
        assert len(sp.physical_exposures()) == 48


def test_a_hogel_job_on_an_smc100_stage_and_an_sc10_shutter(tmp_path, hogel_frames):
    """The same plan on the other pair of controllers (SMC100 axes 1 and 2, SC10 timing
    each opening in whole ms)."""
    journal = tmp_path / "plate.jsonl"
    with sim_printer(tmp_path / "sim", stage="smc100", shutter="sc10") as sp:
        assert run_expose(hogel_frames.path, sp.printer_path, journal=journal,
                          progress=False) == 0
        assert len(sp.physical_exposures()) == 48
        assert_each_hogel_exposed_once(sp, hogel_frames)
    with Journal.open(journal) as j:
        assert j.state().complete and j.header["mode"] == "one-step"


def _expose_in_process(frames, sp, journal) -> subprocess.CompletedProcess:
    """``holostream -q expose`` in its own process (the simulator signals it)."""
    return subprocess.run(
        [sys.executable, "-m", "holostream.cli", "-q", "expose", str(frames.path),
         "--printer", str(sp.printer_path), "--journal", str(journal)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, timeout=120)


@pytest.mark.parametrize("line, during", [(r"^M8$#20", True), (r"G53 G0#30", False)])
def test_ctrl_c_then_resume_exposes_every_hogel_once(tmp_path, hogel_frames, line, during):
    """Ctrl-C while hogel 20 is being exposed (or while moving to hogel 30): the shutter
    closes, the journal says where; the resume (with the operator's decision when the
    interrupted hogel may be partial) finishes the plate, each hogel exposed once."""
    journal = tmp_path / "plate.jsonl"
    with sim_printer(tmp_path / "sim", faults={"grbl": [f"signal:INT@{line}"]}) as sp:
        job = _expose_in_process(hogel_frames, sp, journal)
        assert job.returncode == 3, job.stderr
        lines = job.stderr.splitlines()
        assert "interrupted (Ctrl-C)" in lines[0] and "shutter closed" in lines[0]
        assert all(c is not None for _, c in shutter_intervals(sp.sims["grbl"].events()))
        with Journal.open(journal) as j:
            st, last = j.state(), j.records[-1]
        assert last["event"] == "fault" and last["shutter"] == "closed"
        assert last["during_exposure"] is during
        assert len(st.done) == (19 if during else 29)
        decision = {}
        if during:
            assert lines[1].endswith("--resume --assume-exposed")
            assert lines[2].endswith("--resume --redo-last")
            assert run_expose(hogel_frames.path, sp.printer_path, journal=journal,
                              resume=True, progress=False) == 4
            opened = len(sp.physical_exposures()) > len(st.done)
            decision = {"assume_exposed": True} if opened else {"redo_last": True}
        else:
            assert lines[1].endswith("--resume") and "--mode" not in lines[1]
        sp.start("grbl", faults=[])
        assert run_expose(hogel_frames.path, sp.printer_path, journal=journal, resume=True,
                          progress=False, **decision) == 0
        assert_each_hogel_exposed_once(sp, hogel_frames)
    rec = records(journal)
    done = [r["i"] for r in rec if r["event"] == "done"]
    decided = [r["i"] for r in rec if r["event"] == "decision"
               and r["decision"] == "assume-exposed"]
    assert sorted(done + decided) == list(range(48))
    # the resume that stopped for a decision started no session
    assert [r["session"] for r in rec if r["event"] == "session"] == [1, 2]


# a stage alarm on a move, a shutter that does not confirm closing (the reply to M9
# lost: the controller's reply times out), the controller unplugged mid-exposure
FAULTS = {
    "stage-alarm": ("alarm@G53 G0#12", False),
    "shutter-timeout": ("noreply@^M9$#12", True),
    "unplugged": (r"disconnect:0.2@^G4 P\d*\.\d#12", True),
}


@pytest.mark.parametrize("case", list(FAULTS))
def test_a_fault_mid_job_stops_safely_and_the_resume_completes(tmp_path, hogel_frames, case):
    fault, during = FAULTS[case]
    journal = tmp_path / "plate.jsonl"
    with sim_printer(tmp_path / "sim", faults={"grbl": [fault]}) as sp:
        assert run_expose(hogel_frames.path, sp.printer_path, journal=journal,
                          progress=False) == 3
        assert any(e["event"] == "fault" for e in sp.sims["grbl"].events())
        assert all(c is not None for _, c in shutter_intervals(sp.sims["grbl"].events()))
        with Journal.open(journal) as j:
            st, last = j.state(), j.records[-1]
        assert last["event"] == "fault" and last["shutter"] == "closed"
        assert last["during_exposure"] is during and (st.pending is not None) is during
        assert len(st.done) == 11
        sp.start("grbl", faults=[])  # power-cycled, healthy again
        decision = {}
        if during:
            assert run_expose(hogel_frames.path, sp.printer_path, journal=journal,
                              resume=True, progress=False) == 4
            opened = len(sp.physical_exposures()) > len(st.done)
            decision = {"assume_exposed": True} if opened else {"redo_last": True}
        assert run_expose(hogel_frames.path, sp.printer_path, journal=journal, resume=True,
                          progress=False, **decision) == 0
        assert_each_hogel_exposed_once(sp, hogel_frames)
    with Journal.open(journal) as j:
        assert j.state().complete


def test_a_resume_with_another_order_is_refused(tmp_path, hogel_frames, capsys):
    journal = tmp_path / "plate.jsonl"
    with sim_printer(tmp_path / "sim", faults={"grbl": ["alarm@G53 G0#5"]}) as sp:
        assert run_expose(hogel_frames.path, sp.printer_path, journal=journal,
                          progress=False) == 3
        capsys.readouterr()
        assert run_expose(hogel_frames.path, sp.printer_path, journal=journal, resume=True,
                          serpentine=False, progress=False) == 2
        err = capsys.readouterr().err
        assert re.search(r"the journal belongs to another plan", err), err
