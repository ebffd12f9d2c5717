"""Cameras: printer geometry (SPEC §6) and the per-view ray arrays of both camera kinds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from holostream.errors import ParameterError
from holostream.params import PrinterGeometry
from holostream.raycast.camera import MAX_TURNTABLE_ANGLE, Camera


def test_thesis_geometry() -> None:
    geo = PrinterGeometry()
    assert geo.views == 100
    assert geo.eyepoint_spacing == pytest.approx(3.9)
    assert geo.view_zone_width == pytest.approx(390.0)
    assert geo.h1_width == pytest.approx(300.0)
    assert geo.field_of_view == pytest.approx(28.5, abs=0.01)
    e = geo.eyepoints()
    assert e[0] == pytest.approx(-49.5 * 3.9) and e[-1] == pytest.approx(49.5 * 3.9)
    assert np.all(np.diff(e) > 0)
    np.testing.assert_allclose(geo.shears(), e / 500.0)


def test_geometry_from_dict_and_validation() -> None:
    geo = PrinterGeometry.from_dict({"views": 50, "slit_width": 2.0, "viewing_distance": 400})
    assert (geo.views, geo.slit_width, geo.viewing_distance) == (50, 2.0, 400.0)
    assert PrinterGeometry.from_dict(geo.to_dict()) == geo
    with pytest.raises(ParameterError, match="unknown"):
        PrinterGeometry.from_dict({"view": 3})
    for bad in ({"views": 0}, {"views": 2.5}, {"slit_width": -1}, {"h2_width": math.inf},
                {"magnification": "big"}):
        with pytest.raises(ParameterError):
            PrinterGeometry.from_dict(bad)


def test_stereogram_columns_and_width() -> None:
    shape, spacing = (40, 30, 50), (1.5, 0.8, 0.7)
    cam = Camera.stereogram(PrinterGeometry(), shape, spacing)
    assert cam.width == 318  # round(254 / 0.8 = 317.5), halves up
    assert cam.height == 30 and cam.views == 100
    assert Camera.stereogram(PrinterGeometry(), shape, (1, 1.0, 1)).width == 254
    x_c = 49 * 0.7 / 2
    assert cam.x_c == pytest.approx(x_c) and cam.z_c == pytest.approx(39 * 1.5 / 2)
    # image centred on the volume, square pixels of the row spacing
    centre = cam.x0 + (cam.width - 1) / 2 * cam.dx
    np.testing.assert_allclose(centre, x_c)
    np.testing.assert_allclose(cam.dx, 0.8)
    # x(z) = u − (z − z_c)·s_i; V points to the eye, view 0 leftmost
    s = PrinterGeometry().shears()
    np.testing.assert_allclose(cam.dxdz, -s)
    np.testing.assert_allclose(cam.shear, s)
    assert cam.to_eye[0, 0] < 0 < cam.to_eye[-1, 0]
    np.testing.assert_allclose(np.linalg.norm(cam.to_eye, axis=1), 1.0)
    np.testing.assert_allclose(cam.to_eye[:, 0] / -cam.to_eye[:, 2], s)
    np.testing.assert_allclose(cam.path, np.sqrt(1 + s * s))
    assert Camera.stereogram(PrinterGeometry(), shape, spacing, width=64, z_c=3.0).z_c == 3.0
    with pytest.raises(ParameterError):
        Camera.stereogram(PrinterGeometry(), shape, spacing, width=0)
    with pytest.raises(ParameterError):
        Camera.stereogram(PrinterGeometry(), shape, (1, 0, 1))


def test_stereogram_eye_distance() -> None:
    """The eye of view i sits on the track D in front of z_c, offset e_i from the pixel."""
    geo = PrinterGeometry(views=7)
    cam = Camera.stereogram(geo, (9, 4, 9), (1.0, 1.0, 1.0), width=9)
    for v, e in enumerate(geo.eyepoints()):
        col, z = 3, 7.0
        x = cam.x0[v] + col * cam.dx[v] + (z - cam.z_c) * cam.dxdz[v]
        u = cam.x0[v] + col * cam.dx[v]
        eye = np.array([u + e, cam.z_c - geo.viewing_distance])
        want = np.hypot(*(np.array([x, z]) - eye))
        d0, gx, gz = cam.eye_plane[v]
        assert d0 + gx * (x - cam.x_c) + gz * (z - cam.z_c) == pytest.approx(want)
        # the direction to that eye is V
        np.testing.assert_allclose((eye - [x, z]) / want, cam.to_eye[v, [0, 2]])


def test_turntable_is_a_rotated_orthographic_camera() -> None:
    shape, spacing = (20, 6, 30), (1.2, 0.9, 1.0)
    angles = [-60.0, -30.0, 0.0, 12.5, 45.0, 60.0]
    cam = Camera.turntable(angles, shape, spacing, width=41)
    th = np.radians(angles)
    np.testing.assert_allclose(cam.dxdz, -np.tan(th))
    np.testing.assert_allclose(cam.dx, 0.9 / np.cos(th))
    np.testing.assert_allclose(cam.path, 1 / np.cos(th))
    np.testing.assert_allclose(cam.to_eye, np.stack([np.sin(th), 0 * th, -np.cos(th)], 1))
    np.testing.assert_allclose(cam.angle, angles)
    # a point projects onto the column given by its coordinate along the rotated image axis
    rng = np.random.default_rng(3)
    axis = np.array([cam.x_c, cam.z_c])
    for v, t in enumerate(th):
        right, fwd = np.array([math.cos(t), math.sin(t)]), np.array([-math.sin(t), math.cos(t)])
        for _ in range(5):
            p = axis + rng.uniform(-8, 8, 2)
            col = (p - axis) @ right / 0.9 + (41 - 1) / 2
            x = cam.x0[v] + col * cam.dx[v] + (p[1] - cam.z_c) * cam.dxdz[v]
            assert x == pytest.approx(p[0])
            d0, gx, gz = cam.eye_plane[v]
            d = d0 + gx * (p[0] - cam.x_c) + gz * (p[1] - cam.z_c)
            assert d == pytest.approx(500.0 + (p - axis) @ fwd)
    # θ = 0 is the centre view of a stereogram
    flat = Camera.turntable(0.0, shape, spacing, width=41)
    centre = Camera.stereogram(PrinterGeometry(views=1), shape, spacing, width=41)
    for name in ("x0", "dx", "dxdz", "to_eye", "path", "eye_plane"):
        np.testing.assert_allclose(getattr(flat, name), getattr(centre, name), atol=1e-12)


def test_turntable_default_width_and_limits() -> None:
    shape, spacing = (21, 5, 31), (1.0, 1.0, 1.0)
    cam = Camera.turntable([0.0, 40.0], shape, spacing)
    foot = 30 * math.cos(math.radians(40)) + 20 * math.sin(math.radians(40))
    assert (cam.width - 1) * 1.0 >= foot
    assert Camera.turntable(0.0, shape, spacing).width == 31
    Camera.turntable([MAX_TURNTABLE_ANGLE, -MAX_TURNTABLE_ANGLE], shape, spacing)
    with pytest.raises(ParameterError, match="60"):
        Camera.turntable([10.0, 61.0], shape, spacing)
    with pytest.raises(ParameterError):
        Camera.turntable([math.nan], shape, spacing)


def test_select_views() -> None:
    cam = Camera.stereogram(PrinterGeometry(views=10), (5, 3, 5), (1, 1, 1), width=8)
    sub = cam.select([9, 0, 4])
    assert sub.views == 3 and sub.width == 8
    np.testing.assert_array_equal(sub.dxdz, cam.dxdz[[9, 0, 4]])
    np.testing.assert_array_equal(sub.to_eye, cam.to_eye[[9, 0, 4]])
    with pytest.raises(ParameterError):
        cam.select([10])
    d = sub.to_dict()
    assert d["kind"] == "stereogram" and d["width"] == 8 and len(d["shear"]) == 3
    assert d["shear"][0] == pytest.approx(4.5 * 3.9 / 500)
