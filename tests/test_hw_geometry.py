"""Printer description and the SPEC §8 band geometry (no hardware)."""

from __future__ import annotations

import math
import tomllib

import pytest

from holostream.errors import ParameterError
from holostream.hw.bands import band_geometry, h1_distance, object_angle, spatial_frequency
from holostream.hw.expose import printer_show
from holostream.hw.printer import Printer, default_printer, load_printer, to_toml
from holostream.params import PrinterGeometry
from holostream.raycast.camera import Camera

# Hand computation of SPEC §8 (sin θ_ill = λ f; sin θ_obj = sin θ_ref + λ_laser f;
# d = S tan θ / (sin α + tan θ cos α)), done with a calculator for two sets of optics:
#   set 1: θ_ill 45°, θ_ref −55°, λ_laser 632.8 nm, S 500 mm, α 90°
#   set 2: θ_ill 50°, θ_ref −60°, λ_laser 514.5 nm, S 400 mm, α 60°
HAND = [
    ((45.0, -55.0, 632.8, 500.0, 90.0),
     {500: (1414.214, 4.3450, 37.990), 590: (1198.486, -3.4829, -30.431)}),
    ((50.0, -60.0, 514.5, 400.0, 60.0),
     {500: (1532.089, -4.4601, -37.727), 590: (1298.380, -11.4205, -105.622)}),
]


@pytest.mark.parametrize(("optics", "expected"), HAND)
def test_bands_match_hand_computation(optics, expected):
    ill, ref, laser, s, alpha = optics
    geo = band_geometry(laser, ill, ref, s, alpha, spectrum=(400.0, 700.0))
    for wavelength, (f, theta, d) in expected.items():
        t = geo.at(float(wavelength))
        assert t.frequency == pytest.approx(f, abs=1e-3)
        assert t.theta_obj == pytest.approx(theta, abs=1e-4)
        assert t.d == pytest.approx(d, abs=1e-3)
        # the point found lies on the object ray: tan θ_obj = h / D', h = d sin α,
        # D' = S − d cos α
        h = t.d * math.sin(math.radians(alpha))
        depth = s - t.d * math.cos(math.radians(alpha))
        assert math.tan(math.radians(t.theta_obj)) == pytest.approx(h / depth, rel=1e-9)
    green = geo.band("green")
    assert green.low == pytest.approx(expected[590][2], abs=1e-3)
    assert green.high == pytest.approx(expected[500][2], abs=1e-3)
    assert green.height == pytest.approx(expected[500][2] - expected[590][2], abs=1e-3)
    red, blue = geo.band("red"), geo.band("blue")
    assert red.high == green.low and blue.low == green.high  # abutting: red below, blue above
    assert red.low < red.high < blue.low < blue.high


def test_spec_height_formula_when_transitions_straddle_the_centre():
    geo = band_geometry(632.8, 45.0, -55.0, 500.0, 90.0)
    assert geo.d_590 < 0 < geo.d_500
    assert geo.band("green").height == pytest.approx(abs(geo.d_500) + abs(geo.d_590))


def test_grating_functions_refuse_impossible_optics():
    with pytest.raises(ParameterError, match="no object-beam angle"):
        object_angle(spatial_frequency(500.0, 60.0), 632.8, 40.0)
    with pytest.raises(ParameterError, match="never meets H1"):
        h1_distance(-80.0, 500.0, 10.0)
    with pytest.raises(ParameterError, match="blue lies above red"):
        band_geometry(632.8, -45.0, 55.0, 500.0, 90.0)


def test_default_printer_is_the_thesis_flat_format():
    p = default_printer()
    g = p.geometry
    assert isinstance(g, PrinterGeometry)
    assert (g.views, g.slit_width, g.magnification, g.viewing_distance, g.h2_width) == \
        (100, 3.0, 1.3, 500.0, 254.0)
    assert g.h1_width == 300.0 and g.eyepoint_spacing == pytest.approx(3.9)
    slits = p.slit_positions()
    assert slits[0] == pytest.approx(-148.5) and slits[-1] == pytest.approx(148.5)
    assert slits[1] - slits[0] == pytest.approx(3.0)
    # the same object builds the renderer's cameras: eyepoints are the slits × magnification
    cam = Camera.stereogram(g, (8, 8, 8), (1.0, 1.0, 1.0))
    assert cam.shear == pytest.approx(slits * g.magnification / g.viewing_distance)


def test_printer_toml_round_trip_and_camera_track_from_file(tmp_path):
    doc = default_printer().to_dict()
    doc["geometry"]["views"] = 50
    doc["optics"]["plate_angle"] = 70.0
    path = tmp_path / "p.toml"
    path.write_text(to_toml(doc))
    p = load_printer(path)
    assert p.geometry == PrinterGeometry(views=50)
    assert p.optics.plate_angle == 70.0
    assert Printer.from_dict(tomllib.loads(to_toml(p.to_dict()))).to_dict() == p.to_dict()


@pytest.mark.parametrize(("patch", "message"), [
    ({"plate": {"width": 200.0}}, "do not fit"),
    ({"plate": {"height": 100.0}}, "does not fit on a 100 mm high plate"),
    ({"optics": {"colour": 1}}, "unknown key"),
    ({"stage": {"z": {}}}, "unknown stage axis"),
    ({"stage": {"x": {"min": 5.0, "max": 1.0}}}, "below max"),
    ({"devices": {"stage": "lego"}}, "devices.stage"),
    ({"calibration": {"exposure": {"uv": 1.0}}}, "unknown separation"),
    ({"lasers": {}}, "unknown table"),
])
def test_bad_descriptions_are_refused(tmp_path, patch, message):
    doc = default_printer().to_dict()
    for table, values in patch.items():
        if table in doc and isinstance(values, dict):
            for k, v in values.items():
                if isinstance(v, dict) and isinstance(doc[table].get(k), dict):
                    doc[table][k].update(v)
                else:
                    doc[table][k] = v
        else:
            doc[table] = values
    path = tmp_path / "bad.toml"
    path.write_text(to_toml(doc))
    with pytest.raises(ParameterError, match=message):
        load_printer(path)


def test_printer_show_table(tmp_path):
    text = printer_show(None)
    for needle in ("views N", "100", "eyepoint spacing p", "3.9 mm", "field of view",
                   "28.5°", "f_500", "1414.2 lines/mm", "d_590", "-30.43 mm", "green band",
                   "height 68.42", "(fits)"):
        assert needle in text
    doc = default_printer().to_dict()
    doc["stage"]["x"]["origin"] = -100.0
    path = tmp_path / "p.toml"
    path.write_text(to_toml(doc))
    assert "OUT OF TRAVEL" in printer_show(path)
