"""Exposure plans, separations and the dry run (no hardware)."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from holostream.errors import ParameterError, StoreError
from holostream.hw.expose import run_expose
from holostream.hw.exposure_plan import make_plan
from holostream.hw.print_demo import synthetic_frames
from holostream.hw.printer import Calibration, Printer, default_printer, to_toml
from holostream.hw.separation import image_digest, separation_image
from holostream.params import PrinterGeometry
from holostream.store.frames import FrameStore, FrameWriter


@pytest.fixture(scope="module")
def frames100(tmp_path_factory) -> FrameStore:
    return synthetic_frames(tmp_path_factory.mktemp("f") / "frames.zarr", views=100)


def test_rainbow_plan_has_one_exposure_per_slit_per_band(frames100):
    printer = default_printer()
    plan = make_plan(frames100, printer)
    assert len(plan) == 300
    assert Counter(e.band for e in plan.exposures) == {"red": 100, "green": 100, "blue": 100}
    for band in ("red", "green", "blue"):
        views = [e.view for e in plan.exposures if e.band == band]
        assert sorted(views) == list(range(100))
        assert all(e.separation == band for e in plan.exposures if e.band == band)
    # serpentine: red left to right, green back, blue left to right again
    assert [e.view for e in plan.exposures[:3]] == [0, 1, 2]
    assert [e.view for e in plan.exposures[100:103]] == [99, 98, 97]
    slits = printer.slit_positions()
    layout = printer.bands
    for e in plan.exposures:
        assert e.slit == pytest.approx(slits[e.view])
        assert e.height == pytest.approx(layout.band(e.band).centre)
        assert e.target["x"] == pytest.approx(-160.0 + slits[e.view], abs=0.002)
        assert e.target["y"] == pytest.approx(-127.0 + e.height, abs=0.002)
        assert e.target["x"] * 250 == pytest.approx(round(e.target["x"] * 250))  # whole steps
        assert e.seconds == 1.0
    assert len({(e.target["x"], e.target["y"]) for e in plan.exposures}) == 300


def test_achromatic_plan_is_one_band_of_one_separation(frames100):
    plan = make_plan(frames100, default_printer(), mode="achromatic", separation="green")
    assert len(plan) == 100
    assert {e.band for e in plan.exposures} == {"achromatic"}
    assert {e.separation for e in plan.exposures} == {"green"}
    assert {e.height for e in plan.exposures} == {0.0}


def test_exposure_times_scale_and_round_to_the_shutter(frames100):
    scale = tuple(1.0 + 0.01 * v for v in range(100))
    cal = Calibration(exposure={"red": 0.5, "green": 0.7, "blue": 0.9}, settle=0.2,
                      view_scale=scale)
    plan = make_plan(frames100, default_printer(), cal)  # GRBL: 50 ms dwell steps
    for e in plan.exposures:
        asked = {"red": 0.5, "green": 0.7, "blue": 0.9}[e.band] * scale[e.view]
        assert asked - 1e-9 <= e.seconds < asked + 0.05
        assert round(e.seconds / 0.05, 6) == round(e.seconds / 0.05)
        assert e.settle == 0.2
    assert any("rounded up" in n for n in plan.notes)
    est = plan.estimate()
    assert est.exposure == pytest.approx(sum(e.seconds for e in plan.exposures))
    assert est.settle == pytest.approx(0.2 * 300)
    assert est.motion > 0 and est.total > est.exposure


def test_plan_digest_names_what_lands_on_the_plate(frames100):
    p = default_printer()
    a = make_plan(frames100, p)
    assert make_plan(frames100, p).digest == a.digest
    assert make_plan(frames100, p, Calibration(settle=3.0)).digest == a.digest  # settle only
    assert make_plan(frames100, p, Calibration(exposure={"red": 2, "green": 1, "blue": 1})
                     ).digest != a.digest
    assert make_plan(frames100, p, mode="achromatic").digest != a.digest


def test_plan_outside_stage_travel_is_refused(frames100):
    doc = default_printer().to_dict()
    doc["stage"]["x"]["origin"] = -120.0
    plan = make_plan(frames100, Printer.from_dict(doc))
    with pytest.raises(ParameterError, match=r"exposure 91 \(red band, view 90\) needs x = "
                                             r"1.500 mm.*30 of 300.*refused before any motion"):
        plan.check_travel()


def test_frames_must_match_the_printer(tmp_path, frames100):
    with pytest.raises(ParameterError, match="100 views but the printer exposes 50"):
        make_plan(frames100, Printer(geometry=PrinterGeometry(views=50)))
    w = FrameWriter(tmp_path / "f.zarr", 100, 4, 4, 4,
                    attrs={"render_key": "k", "background": [0, 0, 0],
                           "printer": PrinterGeometry(slit_width=2.0).to_dict()})
    w.write(slice(0, 100), slice(0, 4), np.zeros((100, 4, 4, 3), np.float32),
            np.zeros((100, 4, 4), np.float32))
    with pytest.raises(ParameterError, match="another camera track"):
        make_plan(w.publish(), default_printer())
    t = FrameWriter(tmp_path / "t.zarr", 100, 4, 4, 4,
                    attrs={"render_key": "t", "camera": {"kind": "turntable"}})
    t.write(slice(0, 100), slice(0, 4), np.zeros((100, 4, 4, 3), np.float32),
            np.zeros((100, 4, 4), np.float32))
    with pytest.raises(ParameterError, match="turntable sequence"):
        make_plan(t.publish(), default_printer())
    partial = FrameWriter(tmp_path / "p.zarr", 100, 4, 4, 4, attrs={"render_key": "k"})
    with pytest.raises(StoreError, match="not complete"):
        make_plan(FrameStore(partial.tmp, allow_partial=True), default_printer())


def test_separation_image_flattens_pads_and_resizes(tmp_path):
    bg = (0.2, 0.4, 0.6)
    w = FrameWriter(tmp_path / "s.zarr", 2, 4, 8, 4, attrs={"render_key": "s",
                                                           "background": list(bg)})
    color = np.zeros((2, 4, 8, 3), np.float32)
    cov = np.zeros((2, 4, 8), np.float32)
    color[1, :, :4] = (0.5, 0.25, 1.0)  # premultiplied, fully covered left half
    cov[1, :, :4] = 1.0
    w.write(slice(0, 2), slice(0, 4), color, cov)
    store = w.publish()
    red = separation_image(store, 1, "red")
    assert red.dtype == np.uint8 and red.shape == (4, 8)
    assert red[0, 0] == round(0.5 * 255) and red[0, 7] == round(0.2 * 255)
    blue = separation_image(store, 0, "blue")
    assert np.all(blue == round(0.6 * 255))  # empty view: the background
    shown = separation_image(store, 1, "green", display_size=(16, 12))
    assert shown.shape == (12, 16)
    # padded to 4:3 with the background: top and bottom rows are background
    assert shown[0, 8] == round(0.4 * 255) and shown[-1, 8] == round(0.4 * 255)
    assert image_digest(shown) == image_digest(shown.copy())
    assert image_digest(shown) != image_digest(red)
    with pytest.raises(ParameterError):
        separation_image(store, 0, "alpha")


def test_dry_run_prints_plan_and_touches_nothing(tmp_path, frames100, capsys):
    code = run_expose(frames100.path, None, dry_run=True, journal=tmp_path / "j.jsonl")
    out = capsys.readouterr().out
    assert code == 0
    assert "300 exposures" in out and "estimate:" in out and "no device was touched" in out
    assert not (tmp_path / "j.jsonl").exists()
    doc = default_printer().to_dict()
    doc["stage"]["y"]["max"] = -100.0
    path = tmp_path / "small.toml"
    path.write_text(to_toml(doc))
    code = run_expose(frames100.path, path, dry_run=True)
    err = capsys.readouterr().err
    assert code == 2 and "outside the stage travel" in err


def test_cli_hook_registers_printer_show_and_expose(frames100, capsys):
    import argparse

    from holostream.cli.hardware import add_cli

    parser = argparse.ArgumentParser(prog="holostream")
    add_cli(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["printer", "show"])
    assert args.func(args) == 0
    assert "green band" in capsys.readouterr().out
    args = parser.parse_args(["printer", "show", "--toml"])
    assert args.func(args) == 0
    assert "[stage.x]" in capsys.readouterr().out
    args = parser.parse_args(["expose", str(frames100.path), "--port", "grbl=/dev/null",
                              "--mode", "achromatic", "--dry-run"])
    assert args.port == ["grbl=/dev/null"] and args.mode == "achromatic"
    assert args.func(args) == 0
    assert "plan: achromatic, 100 exposures" in capsys.readouterr().out


def test_resume_refuses_a_journal_of_another_plan(tmp_path, frames100, capsys):
    from holostream.hw.journal import Journal

    journal = tmp_path / "j.jsonl"
    Journal.create(journal, {"plan_digest": "sha256:other", "exposures": 300}).close()
    port = ["grbl=/nonexistent/tty"]  # never opened: the refusal comes first
    assert run_expose(frames100.path, None, port, journal=journal, resume=True) == 2
    assert "belongs to another plan" in capsys.readouterr().err
    assert run_expose(frames100.path, None, port, journal=tmp_path / "new.jsonl",
                      assume_exposed=True) == 2
    assert "only apply with --resume" in capsys.readouterr().err
    assert not (tmp_path / "new.jsonl").exists()
    assert run_expose(frames100.path, None, (), journal=tmp_path / "new.jsonl") == 2
    assert "no serial port for grbl" in capsys.readouterr().err


def test_shutter_limits_are_checked_when_planning(tmp_path, frames100, capsys):
    doc = default_printer().to_dict()
    doc["devices"].update(stage="smc100", shutter="sc10")
    doc["calibration"]["exposure"]["green"] = 1000.0  # the SC10 opens for 999.999 s at most
    path = tmp_path / "sc10.toml"
    path.write_text(to_toml(doc))
    from holostream.hw.printer import load_printer

    with pytest.raises(ParameterError, match=r"exposure 101 \(green band, view 99\) is "
                       r"1000 s, outside what the sc10 shutter can time \(0.001..999.999 s\)"):
        make_plan(frames100, load_printer(path))
    assert run_expose(frames100.path, path, dry_run=True) == 2
    assert "outside what the sc10 shutter can time" in capsys.readouterr().err


def test_a_calibration_file_is_merged_over_the_printers(tmp_path, frames100, capsys):
    doc = default_printer().to_dict()
    doc["calibration"] = {"exposure": {"red": 0.5, "green": 0.6, "blue": 0.7},
                          "settle": 0.25, "view_scale": [2.0] * 100}
    printer = tmp_path / "p.toml"
    printer.write_text(to_toml(doc))
    cal = tmp_path / "cal.toml"
    cal.write_text("[calibration]\nexposure = {green = 0.8}\n")
    from holostream.hw.printer import load_calibration, load_printer

    merged = load_calibration(cal, load_printer(printer).calibration)
    assert merged.exposure == {"red": 0.5, "green": 0.8, "blue": 0.7}
    assert merged.settle == 0.25 and merged.view_scale == (2.0,) * 100
    assert run_expose(frames100.path, printer, calibration=cal, dry_run=True) == 0
    out = capsys.readouterr().out
    assert "1.6 s" in out and "1 s" in out and "1.4 s" in out  # × view_scale 2


def test_separation_is_refused_in_rainbow_mode(frames100, capsys):
    assert run_expose(frames100.path, None, dry_run=True, separation="green") == 2
    assert "--separation only applies to --mode achromatic" in capsys.readouterr().err
    assert run_expose(frames100.path, None, dry_run=True, mode="achromatic",
                      separation="green") == 0


def test_an_interrupted_render_is_named_incomplete(tmp_path, capsys):
    from holostream.store.frames import partial_frames_path

    final = tmp_path / "frames.zarr"
    tasks = [{"name": f"t{v}", "v0": v, "v1": v + 1, "y0": 0, "y1": 8} for v in range(4)]
    writer = FrameWriter(final, 4, 8, 8, band=8, attrs={"render_key": "k", "tasks": tasks})
    colour = np.zeros((1, 8, 8, 3), np.float32)
    for v in (0, 2):
        writer.write(slice(v, v + 1), slice(0, 8), colour, colour[..., 0])
    writer.mark_done(["t0", "t2"])
    assert not final.exists() and partial_frames_path(final).exists()
    assert run_expose(final, None, dry_run=True) == 2
    err = capsys.readouterr().err
    assert "the render is incomplete: views 1, 3 (2 of 4) are missing" in err, err
    assert "no such" not in err


@pytest.mark.parametrize("devices, why", [
    ({"timeout": 1e9}, "devices.timeout = 1e+09 s is outside 0.05..30 s"),
    ({"grbl_dwell_step": 0.0001}, "outside 0.001..0.255 s"),
    ({"grbl_dwell_step": 0.0505}, "whole number of milliseconds"),
    ({"reconnect": 1e6}, "devices.reconnect"),
])
def test_device_bounds_are_what_the_devices_can_do(devices, why):
    import re

    from holostream.hw.printer import Printer

    with pytest.raises(ParameterError, match=re.escape(why)):
        Printer.from_dict({"devices": devices})
