"""Colour bands on the master plate H1 from the grating equations (SPEC §8).

Angles are in degrees from the plate normal, positive towards the top of the plates;
wavelengths in nm; spatial frequencies in lines per mm; distances in mm along H1 from
its centre, positive upwards.

1. Reconstruction, output on axis (``θ_out = 0``): ``sin θ_ill − sin θ_out = λ·f`` gives
   the frequency ``f_λ`` that sends wavelength ``λ`` to the viewer's eye on axis.
2. Transfer, reference at ``θ_ref``, laser ``λ_laser``: ``sin θ_obj − sin θ_ref =
   λ_laser·f`` gives the object-beam angle ``θ_obj,λ`` that records ``f_λ`` on H2.
3. Master and transfer plates a distance ``S`` apart at an angle ``α``: a point of H1 at
   distance ``d`` from its centre lies at height ``h = d·sin α`` and depth
   ``D' = S − d·cos α``, and ``tan θ_obj = h / D'``, so
   ``d = S·tan θ_obj / (sin α + tan θ_obj·cos α)``.

``d_500`` and ``d_590`` bound the green band. The spec writes its height as
``d_500 + d_590`` for transition points on opposite sides of the centre; here ``d`` is
signed, so the height is ``d_500 − d_590`` (the same number when they straddle the
centre, and still right when they do not). Red lies below the green band, blue above;
their outer edges are where the visible spectrum's ends (``spectrum``, default
430 and 650 nm) land on H1 by the same equations. Blue above red requires
``sin θ_ill > 0`` (a larger ``f`` for shorter waves must map higher on H1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from holostream.errors import ParameterError

BLUE_GREEN = 500.0
"""Wavelength (nm) of the blue/green transition."""
GREEN_RED = 590.0
"""Wavelength (nm) of the green/red transition."""
CHANNELS = {"red": 0, "green": 1, "blue": 2}
"""Separation name → index of the colour channel."""


def spatial_frequency(wavelength: float, illumination_angle: float,
                      output_angle: float = 0.0) -> float:
    """``f = (sin θ_ill − sin θ_out) / λ`` in lines per mm (``λ`` in nm)."""
    s = math.sin(math.radians(illumination_angle)) - math.sin(math.radians(output_angle))
    return s / (wavelength * 1e-6)


def object_angle(frequency: float, laser_wavelength: float, reference_angle: float) -> float:
    """``θ_obj = asin(sin θ_ref + λ_laser·f)`` in degrees; refused if it does not exist."""
    s = math.sin(math.radians(reference_angle)) + laser_wavelength * 1e-6 * frequency
    if abs(s) >= 1.0:
        raise ParameterError(
            f"no object-beam angle records {frequency:.1f} lines/mm with a "
            f"{laser_wavelength:g} nm laser and a {reference_angle:g}° reference "
            f"(sin θ_obj would be {s:.3f}); change the reference or illumination angle")
    return math.degrees(math.asin(s))


def h1_distance(theta_obj: float, plate_distance: float, plate_angle: float) -> float:
    """``d = S·tan θ_obj / (sin α + tan θ_obj·cos α)`` (mm along H1 from its centre)."""
    t = math.tan(math.radians(theta_obj))
    a = math.radians(plate_angle)
    denominator = math.sin(a) + t * math.cos(a)
    if denominator <= 1e-9:
        raise ParameterError(
            f"an object beam at {theta_obj:.2f}° never meets H1 at α = {plate_angle:g}°")
    return plate_distance * t / denominator


@dataclass(frozen=True)
class Band:
    """One horizontal band of slits on H1: ``low`` and ``high`` edges (mm, up positive)."""

    name: str
    channel: str
    low: float
    high: float

    @property
    def centre(self) -> float:
        return 0.5 * (self.low + self.high)

    @property
    def height(self) -> float:
        return self.high - self.low


@dataclass(frozen=True)
class Transition:
    """Where one wavelength lands: its frequency, object-beam angle and H1 distance."""

    wavelength: float
    frequency: float
    theta_obj: float
    d: float


@dataclass(frozen=True)
class BandGeometry:
    """The derived rainbow layout: transitions (500, 590 nm and the spectrum's ends)
    and the three bands, top (blue) to bottom (red)."""

    transitions: tuple[Transition, ...]
    bands: tuple[Band, ...]

    def at(self, wavelength: float) -> Transition:
        for t in self.transitions:
            if abs(t.wavelength - wavelength) < 1e-9:
                return t
        raise KeyError(wavelength)

    @property
    def f_500(self) -> float:
        return self.at(BLUE_GREEN).frequency

    @property
    def f_590(self) -> float:
        return self.at(GREEN_RED).frequency

    @property
    def d_500(self) -> float:
        return self.at(BLUE_GREEN).d

    @property
    def d_590(self) -> float:
        return self.at(GREEN_RED).d

    def band(self, name: str) -> Band:
        for b in self.bands:
            if b.name == name:
                return b
        raise KeyError(name)


def band_geometry(laser_wavelength: float, illumination_angle: float,
                  reference_angle: float, plate_distance: float, plate_angle: float,
                  spectrum: tuple[float, float] = (430.0, 650.0)) -> BandGeometry:
    """The transitions and bands of SPEC §8 for one set of optics."""
    if math.sin(math.radians(illumination_angle)) <= 0:
        raise ParameterError(
            f"illumination angle {illumination_angle:g}° must be positive (light from above "
            "the plate normal) so that blue lies above red on H1")
    short, long = spectrum
    if not short < BLUE_GREEN < GREEN_RED < long:
        raise ParameterError(f"spectrum {spectrum} must enclose 500 and 590 nm (short, long)")
    trans = []
    for wavelength in (short, BLUE_GREEN, GREEN_RED, long):
        f = spatial_frequency(wavelength, illumination_angle)
        theta = object_angle(f, laser_wavelength, reference_angle)
        trans.append(Transition(wavelength, f, theta, h1_distance(theta, plate_distance,
                                                                  plate_angle)))
    d_short, d_500, d_590, d_long = (t.d for t in trans)
    bands = (Band("blue", "blue", d_500, d_short), Band("green", "green", d_590, d_500),
             Band("red", "red", d_long, d_590))
    return BandGeometry(tuple(trans), bands)
