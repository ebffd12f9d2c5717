"""The printer description: one TOML file for the camera track, the plates, the optics,
the stage and the devices, so the renderer and the exposure plan cannot disagree.

The camera track is a :class:`~holostream.raycast.camera.PrinterGeometry` (the very
object the renderer builds its cameras from). Everything here is validated on load;
unknown keys are refused. Lengths in mm, angles in degrees, wavelengths in nm, times
in seconds. Tables::

    [geometry]      views, slit_width, magnification, viewing_distance, h2_width
    [plate]         width, height, achromatic_height      (the master plate H1)
    [optics]        laser_wavelength, illumination_angle, reference_angle,
                    plate_distance (S), plate_angle (α), spectrum = [short, long]
    [stage.x]       min, max, origin, sign, steps_per_mm, rate, acceleration
    [stage.y]       (the same; x places the slit, y the band)
    [devices]       stage, shutter, display, ports, grbl_*, smc100_addresses, display_*
    [calibration]   exposure = {red, green, blue, achromatic}, settle, view_scale

With no file, :func:`default_printer` is the thesis's flat-format layout: 100 views
through 3 mm slits (SPEC §6). A file with ``[hogels]`` instead of ``[geometry]`` is a
one-step printer (:class:`OneStepPrinter`: ``[hogels]``, ``[plate]`` width and height,
``[optics]`` of its beams, ``[stage.x/y]``, ``[devices]``, ``[calibration]`` exposure per
hogel and settle); :func:`load_printer` returns the kind the file describes.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from holostream.config import load_toml
from holostream.errors import ParameterError
from holostream.hw.bands import CHANNELS, Band, BandGeometry, band_geometry
from holostream.params import HogelGeometry, PrinterGeometry


def _number(where: str, value: Any, *, positive: bool = False) -> float:
    if isinstance(value, bool):
        raise ParameterError(f"{where} must be a number, not {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{where} must be a number, not {value!r}") from None
    if not math.isfinite(number) or (positive and number <= 0):
        raise ParameterError(f"{where} must be a {'positive ' if positive else ''}finite "
                             f"number, not {value!r}")
    return number


def _build(cls: type, where: str, values: Mapping[str, Any]) -> Any:
    if not isinstance(values, Mapping):
        raise ParameterError(f"[{where}] must be a table")
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ParameterError(f"unknown key(s) in [{where}]: {', '.join(unknown)}; "
                             f"known: {', '.join(sorted(known))}")
    try:
        return cls(**dict(values))
    except TypeError as exc:
        raise ParameterError(f"[{where}]: {exc}") from None


@dataclass(frozen=True)
class Plate:
    """The master plate H1 (mm); ``achromatic_height`` is the single band's height in
    achromatic mode (0: the whole plate height)."""

    width: float = 320.0
    height: float = 254.0
    achromatic_height: float = 0.0

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            object.__setattr__(self, name, _number(f"plate.{name}", getattr(self, name),
                                                   positive=True))
        h = _number("plate.achromatic_height", self.achromatic_height)
        if not 0 <= h <= self.height:
            raise ParameterError(f"plate.achromatic_height {h:g} must lie in 0..{self.height:g}")
        object.__setattr__(self, "achromatic_height", h or self.height)


@dataclass(frozen=True)
class Optics:
    """Wavelengths (nm), angles (degrees from the plate normal, positive up), ``S`` (mm)."""

    laser_wavelength: float = 632.8
    illumination_angle: float = 45.0
    reference_angle: float = -55.0
    plate_distance: float = 500.0
    plate_angle: float = 90.0
    spectrum: tuple[float, float] = (430.0, 650.0)

    def __post_init__(self) -> None:
        for name in ("laser_wavelength", "plate_distance"):
            object.__setattr__(self, name, _number(f"optics.{name}", getattr(self, name),
                                                   positive=True))
        for name in ("illumination_angle", "reference_angle", "plate_angle"):
            value = _number(f"optics.{name}", getattr(self, name))
            if not -90 < value < 180 or (name != "plate_angle" and abs(value) >= 90):
                raise ParameterError(f"optics.{name} {value:g}° is out of range")
            object.__setattr__(self, name, value)
        if not 0 < self.plate_angle < 180:
            raise ParameterError(f"optics.plate_angle must lie in (0, 180)°, "
                                 f"not {self.plate_angle:g}")
        spectrum = tuple(_number("optics.spectrum", v, positive=True) for v in self.spectrum)
        if len(spectrum) != 2:
            raise ParameterError("optics.spectrum must be [short, long] in nm")
        object.__setattr__(self, "spectrum", spectrum)


@dataclass(frozen=True)
class Axis:
    """One stage axis: travel ``min``..``max`` in stage coordinates (mm), the stage
    coordinate of the H1 centre (``origin``), the direction (``sign`` = ±1: +1 when a
    positive stage move moves the exposed spot up/right on H1, −1 for a moving plate),
    resolution and motion limits (for the duration estimate)."""

    min: float = -320.0
    max: float = 0.0
    origin: float = -160.0
    sign: int = 1
    steps_per_mm: float = 250.0
    rate: float = 50.0
    acceleration: float = 500.0

    def __post_init__(self) -> None:
        for name in ("min", "max", "origin"):
            object.__setattr__(self, name, _number(f"stage.{name}", getattr(self, name)))
        for name in ("steps_per_mm", "rate", "acceleration"):
            object.__setattr__(self, name, _number(f"stage.{name}", getattr(self, name),
                                                   positive=True))
        if self.sign not in (1, -1):
            raise ParameterError(f"stage.sign must be 1 or -1, not {self.sign!r}")
        if not self.min < self.max:
            raise ParameterError(f"stage travel min {self.min:g} must be below max {self.max:g}")

    def to_stage(self, h1: float) -> float:
        """The stage coordinate (rounded to whole steps) that exposes H1 coordinate ``h1``."""
        value = self.origin + self.sign * h1
        return round(value * self.steps_per_mm) / self.steps_per_mm

    def move_time(self, distance: float) -> float:
        """Trapezoidal move time (s) over ``distance`` mm."""
        d, v, a = abs(distance), self.rate, self.acceleration
        if d == 0:
            return 0.0
        return d / v + v / a if d >= v * v / a else 2.0 * math.sqrt(d / a)


DEVICE_BOUNDS = {
    "timeout": (0.05, 30.0, "a reply takes a few ms at 115200 baud and ~20 ms at the "
                "SC10's 9600; longer than 30 s would leave a fault unnoticed"),
    "reconnect": (0.1, 60.0, "how long a lost port is retried before the job gives up"),
    "grbl_dwell_step": (0.001, 0.255, "GRBL's DWELL_TIME_STEP, 1..255 ms"),
    "display_timeout": (0.1, 600.0, "how long the display program may take to confirm"),
}
"""What the devices can do: values outside are refused (name: low, high, why)."""

STAGE_KINDS = ("grbl", "smc100")
SHUTTER_KINDS = ("grbl", "sc10")
DISPLAY_KINDS = ("directory",)


@dataclass(frozen=True)
class Devices:
    """Which drivers run the printer and how to reach them.

    ``ports`` maps a controller (``grbl``, ``sc10``, ``smc100``) to its serial port;
    the command line's ``--port NAME=PATH`` overrides it. ``timeout`` is the reply
    timeout, ``reconnect`` how long a lost port is retried when closing the shutter.
    ``grbl_output`` is the shutter line on a GRBL controller: ``flood`` (the M8/M9
    coolant output, a plain digital output) or ``laser`` (M3 S… / M5 with ``$32=1``).
    ``grbl_dwell_step`` is the controller's dwell resolution (GRBL 1.1 ``DWELL_TIME_STEP``,
    50 ms by default): exposures timed by G4 are multiples of it. ``grbl_home``:
    ``"always"`` (or true; the default) homes (``$H``) at every job start and refuses a
    controller with homing disabled (``$22=0``); ``"never"``: the operator references the
    stage by hand, positions are taken as absolute (a warning at every job start).
    """

    stage: str = "grbl"
    shutter: str = "grbl"
    display: str = "directory"
    ports: Mapping[str, str] = field(default_factory=dict)
    timeout: float = 1.0
    reconnect: float = 3.0
    grbl_output: str = "flood"
    grbl_power: float = 1000.0
    grbl_dwell_step: float = 0.05
    grbl_home: bool | str = "always"
    smc100_addresses: Mapping[str, int] = field(default_factory=lambda: {"x": 1, "y": 2})
    smc100_home: bool = True
    display_dir: str = ""
    display_size: tuple[int, int] = (640, 480)
    display_timeout: float = 5.0
    display_latency: float = 0.05

    def __post_init__(self) -> None:
        for name, kinds in (("stage", STAGE_KINDS), ("shutter", SHUTTER_KINDS),
                            ("display", DISPLAY_KINDS)):
            if getattr(self, name) not in kinds:
                raise ParameterError(f"devices.{name} must be one of {', '.join(kinds)}, "
                                     f"not {getattr(self, name)!r}")
        home = "always" if self.grbl_home is True else self.grbl_home
        if home not in ("always", "never"):
            raise ParameterError(
                f"devices.grbl_home must be \"always\" (home at every job start) or "
                f"\"never\" (the operator references the stage by hand), not "
                f"{self.grbl_home!r}")
        object.__setattr__(self, "grbl_home", home)
        if self.grbl_output not in ("flood", "laser"):
            raise ParameterError(f"devices.grbl_output must be flood or laser, "
                                 f"not {self.grbl_output!r}")
        for name in ("timeout", "reconnect", "grbl_power", "grbl_dwell_step",
                     "display_timeout"):
            object.__setattr__(self, name, _number(f"devices.{name}", getattr(self, name),
                                                   positive=True))
        for name, (low, high, why) in DEVICE_BOUNDS.items():
            value = getattr(self, name)
            if not low <= value <= high:
                raise ParameterError(f"devices.{name} = {value:g} s is outside "
                                     f"{low:g}..{high:g} s ({why})")
        step_ms = self.grbl_dwell_step * 1000
        if abs(step_ms - round(step_ms)) > 1e-6:
            raise ParameterError(f"devices.grbl_dwell_step = {self.grbl_dwell_step:g} s: "
                                 "GRBL's DWELL_TIME_STEP is a whole number of milliseconds "
                                 "(1..255; 50 in stock builds)")
        object.__setattr__(self, "display_latency",
                           _number("devices.display_latency", self.display_latency))
        if not 0 <= self.display_latency <= 10:
            raise ParameterError(f"devices.display_latency = {self.display_latency:g} s is "
                                 "outside 0..10 s")
        if not isinstance(self.ports, Mapping) or not all(
                isinstance(v, str) for v in self.ports.values()):
            raise ParameterError("devices.ports must map controller names to port paths")
        object.__setattr__(self, "ports", dict(self.ports))
        addresses = dict(self.smc100_addresses)
        if not all(isinstance(a, int) and 1 <= a <= 31 for a in addresses.values()):
            raise ParameterError(f"devices.smc100_addresses must be 1..31, not {addresses}")
        object.__setattr__(self, "smc100_addresses", addresses)
        size = tuple(int(v) for v in self.display_size)
        if len(size) != 2 or min(size) < 1:
            raise ParameterError(f"devices.display_size must be [width, height], not {size}")
        object.__setattr__(self, "display_size", size)

    def exposure_quantum(self) -> float:
        """Exposure-time resolution of the shutter in use (s)."""
        return self.grbl_dwell_step if self.shutter == "grbl" else 0.001

    def exposure_limits(self) -> tuple[float, float]:
        """Shortest and longest exposure (s) the shutter in use can time: an SC10 opens
        for 1..999999 ms (``open=``); a GRBL dwell is at least one dwell step."""
        if self.shutter == "sc10":
            return 0.001, 999.999
        return self.grbl_dwell_step, math.inf


@dataclass(frozen=True)
class Calibration:
    """Exposure time per separation (s), settle time after each move (s) and an optional
    per-view scaling of the exposure (one factor per view)."""

    exposure: Mapping[str, float] = field(
        default_factory=lambda: {"red": 1.0, "green": 1.0, "blue": 1.0})
    settle: float = 1.0
    view_scale: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        exposure = dict(self.exposure)
        unknown = sorted(set(exposure) - set(CHANNELS) - {"achromatic"})
        if unknown:
            raise ParameterError(f"calibration.exposure: unknown separation(s) {unknown}")
        exposure = {k: _number(f"calibration.exposure.{k}", v, positive=True)
                    for k, v in exposure.items()}
        object.__setattr__(self, "exposure", exposure)
        settle = _number("calibration.settle", self.settle)
        if settle < 0:
            raise ParameterError(f"calibration.settle must be ≥ 0, not {settle:g}")
        object.__setattr__(self, "settle", settle)
        object.__setattr__(self, "view_scale", tuple(
            _number("calibration.view_scale", v, positive=True) for v in self.view_scale))

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> Calibration:
        return _build(cls, "calibration", values)

    def time_for(self, separation: str, view: int, achromatic: bool = False) -> float:
        """Exposure time (s) of ``separation`` for ``view`` (before quantisation)."""
        key = "achromatic" if achromatic and "achromatic" in self.exposure else separation
        if key not in self.exposure:
            raise ParameterError(f"calibration.exposure has no time for {key!r}")
        scale = self.view_scale[view] if self.view_scale else 1.0
        return self.exposure[key] * scale


@dataclass(frozen=True)
class Printer:
    """The whole printer; ``geometry`` is the renderer's camera track."""

    geometry: PrinterGeometry = field(default_factory=PrinterGeometry)
    plate: Plate = field(default_factory=Plate)
    optics: Optics = field(default_factory=Optics)
    stage: Mapping[str, Axis] = field(default_factory=lambda: {
        "x": Axis(), "y": Axis(min=-254.0, max=0.0, origin=-127.0)})
    devices: Devices = field(default_factory=Devices)
    calibration: Calibration = field(default_factory=Calibration)
    source: str = "default (thesis flat format)"

    def __post_init__(self) -> None:
        if set(self.stage) != {"x", "y"}:
            raise ParameterError(f"[stage] needs exactly the axes x and y, "
                                 f"not {sorted(self.stage)}")
        if self.geometry.h1_width > self.plate.width + 1e-9:
            raise ParameterError(
                f"{self.geometry.views} slits of {self.geometry.slit_width:g} mm "
                f"({self.geometry.h1_width:g} mm) do not fit on a {self.plate.width:g} mm plate")
        if self.calibration.view_scale and len(self.calibration.view_scale) != self.geometry.views:
            raise ParameterError(f"calibration.view_scale has {len(self.calibration.view_scale)} "
                                 f"factors for {self.geometry.views} views")
        half = self.plate.height / 2
        for band in self.bands.bands:
            if band.low < -half - 1e-9 or band.high > half + 1e-9:
                raise ParameterError(
                    f"the {band.name} band ({band.low:.1f}..{band.high:.1f} mm from the H1 "
                    f"centre) does not fit on a {self.plate.height:g} mm high plate; change "
                    "the optics (angles, S, α, spectrum) or the plate")

    @cached_property
    def bands(self) -> BandGeometry:
        """The rainbow layout on H1 (SPEC §8)."""
        o = self.optics
        return band_geometry(o.laser_wavelength, o.illumination_angle, o.reference_angle,
                             o.plate_distance, o.plate_angle, o.spectrum)

    def achromatic_band(self, separation: str = "red") -> Band:
        """The single full-aperture band of achromatic mode, centred on H1."""
        h = self.plate.achromatic_height
        return Band("achromatic", separation, -h / 2, h / 2)

    def slit_positions(self) -> np.ndarray:
        """Slit centres on H1 (mm from its centre), view 0 first: ``e_i / magnification``."""
        return self.geometry.eyepoints() / self.geometry.magnification

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], source: str = "<dict>") -> Printer:
        """Build from a parsed TOML document; unknown tables and keys are refused."""
        known = {"geometry", "plate", "optics", "stage", "devices", "calibration"}
        unknown = sorted(set(doc) - known)
        if unknown:
            raise ParameterError(f"unknown table(s) {', '.join(unknown)}; "
                                 f"known: {', '.join(sorted(known))}")
        kwargs: dict[str, Any] = {"source": source}
        if "geometry" in doc:
            kwargs["geometry"] = PrinterGeometry.from_dict(doc["geometry"])
        for name, cls_ in (("plate", Plate), ("optics", Optics), ("devices", Devices),
                           ("calibration", Calibration)):
            if name in doc:
                kwargs[name] = _build(cls_, name, doc[name])
        if "stage" in doc:
            kwargs["stage"] = stage_from_table(doc["stage"], cls().stage)
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        """The description as a TOML-ready mapping."""
        out: dict[str, Any] = {"geometry": self.geometry.to_dict()}
        for name in ("plate", "optics", "devices", "calibration"):
            out[name] = dataclasses.asdict(getattr(self, name))
        out["plate"]["achromatic_height"] = (0.0 if self.plate.achromatic_height
                                             == self.plate.height
                                             else self.plate.achromatic_height)
        out["stage"] = {k: dataclasses.asdict(v) for k, v in self.stage.items()}
        return _plain(out)


def stage_from_table(table: Any, default: Mapping[str, Axis]) -> dict[str, Axis]:
    """The axes of a ``[stage]`` table (``[stage.x]``, ``[stage.y]``), each key not given
    taken from ``default``; unknown axes and keys are refused."""
    if not isinstance(table, Mapping):
        raise ParameterError("[stage] must hold the tables [stage.x] and [stage.y]")
    unknown = sorted(set(table) - {"x", "y"})
    if unknown:
        raise ParameterError(f"unknown stage axis/axes {unknown}; known: x, y")
    return {name: _build(Axis, f"stage.{name}", {**dataclasses.asdict(default[name]),
                                                  **table.get(name, {})})
            for name in ("x", "y")}


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def default_printer() -> Printer:
    """The thesis's flat-format printer: 100 views through 3 mm slits (300 mm of slits on
    a 320 mm wide H1; SPEC §6)."""
    return Printer()


# ---------------------------------------------------------------- one-step printers

RECORDINGS = ("reflection", "transmission")


@dataclass(frozen=True)
class HogelPlate:
    """The holographic plate (mm)."""

    width: float = 320.0
    height: float = 254.0

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            object.__setattr__(self, name, _number(f"plate.{name}", getattr(self, name),
                                                   positive=True))


@dataclass(frozen=True)
class HogelOptics:
    """The beams at the plate. ``laser_wavelength`` (nm) picks the colour separation the
    SLM shows by default (:func:`separation_for`); ``reference_angle`` (degrees from the
    plate normal, + up) is the reference beam's; ``recording``: ``reflection`` (the
    reference arrives from the other side of the plate) or ``transmission`` (the same
    side as the object beam: it must then come from outside the object beam's cone,
    ``|θ_ref| > φ_v / 2``, or it would overlap the hogel's own directions); ``aperture``
    (mm) is the side of the square spot the object beam is focused to (0: the pitch). A
    spot wider than the pitch would expose a strip of each neighbour a second time."""

    laser_wavelength: float = 532.0
    reference_angle: float = 45.0
    recording: str = "reflection"
    aperture: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "laser_wavelength", _number(
            "optics.laser_wavelength", self.laser_wavelength, positive=True))
        angle = _number("optics.reference_angle", self.reference_angle)
        if abs(angle) >= 90:
            raise ParameterError(f"optics.reference_angle {angle:g}° must lie within ±90° "
                                 "of the plate normal")
        object.__setattr__(self, "reference_angle", angle)
        if self.recording not in RECORDINGS:
            raise ParameterError(f"optics.recording must be one of {', '.join(RECORDINGS)}, "
                                 f"not {self.recording!r}")
        aperture = _number("optics.aperture", self.aperture)
        if aperture < 0:
            raise ParameterError(f"optics.aperture must be ≥ 0 (0: the pitch), not {aperture:g}")
        object.__setattr__(self, "aperture", aperture)


def separation_for(wavelength: float) -> str:
    """The colour separation recorded by light of ``wavelength`` nm: blue below 500,
    green to 590, red above (the band transitions of SPEC §8)."""
    return "blue" if wavelength < 500 else "green" if wavelength < 590 else "red"


@dataclass(frozen=True)
class HogelCalibration:
    """Exposure time of every hogel (s) and the settle time after each move (s)."""

    exposure: float = 0.1
    settle: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "exposure", _number("calibration.exposure", self.exposure,
                                                     positive=True))
        settle = _number("calibration.settle", self.settle)
        if settle < 0:
            raise ParameterError(f"calibration.settle must be ≥ 0, not {settle:g}")
        object.__setattr__(self, "settle", settle)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> HogelCalibration:
        return _build(cls, "calibration", values)

    def merged(self, values: Mapping[str, Any]) -> HogelCalibration:
        """This calibration with the keys ``values`` gives replaced (``--calibration``)."""
        return self.from_dict({**dataclasses.asdict(self), **dict(values)})

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _default_stage() -> dict[str, Axis]:
    return {"x": Axis(), "y": Axis(min=-254.0, max=0.0, origin=-127.0)}


@dataclass(frozen=True)
class OneStepPrinter:
    """A one-step (direct-write) printer: hogels written one by one (Halle & Kropp, SPIE
    3011, 1997). The SLM in the object beam shows that hogel's image (its frame: one pixel
    per ray direction), a lens focuses the object beam onto the hogel's square on the
    plate, a reference beam meets it there, the shutter times the exposure; then the
    stage moves the plate to the next hogel (both axes move the plate). Tables (unknown
    tables and keys refused)::

        [hogels]        columns, rows, pitch, directions, field_of_view (HogelGeometry,
                        the very object the renderer's hogel cameras come from)
        [plate]         width, height
        [optics]        laser_wavelength, reference_angle, recording, aperture
        [stage.x/y]     as the flat format's (x across the columns, y across the rows)
        [devices]       as the flat format's (display_size: the SLM's)
        [calibration]   exposure (s per hogel), settle (s after each move)

    Plate coordinates are mm from the plate's centre, x right and **y up** (as on the
    flat-format H1): hogel ``(r, c)`` lies at ``(x_c, −y_r)`` with ``(x_c, y_r)`` from
    :meth:`HogelGeometry.centres` (row 0 at the top has the most negative ``y_r``); the
    stage target is :meth:`Axis.to_stage` of that coordinate."""

    hogels: HogelGeometry = field(default_factory=HogelGeometry)
    plate: HogelPlate = field(default_factory=HogelPlate)
    optics: HogelOptics = field(default_factory=HogelOptics)
    stage: Mapping[str, Axis] = field(default_factory=_default_stage)
    devices: Devices = field(default_factory=Devices)
    calibration: HogelCalibration = field(default_factory=HogelCalibration)
    source: str = "one-step printer"

    def __post_init__(self) -> None:
        h, p = self.hogels, self.plate
        if set(self.stage) != {"x", "y"}:
            raise ParameterError(f"[stage] needs exactly the axes x and y, "
                                 f"not {sorted(self.stage)}")
        width, height = h.plate_size
        if width > p.width + 1e-9 or height > p.height + 1e-9:
            raise ParameterError(
                f"{h.columns} × {h.rows} hogels of {h.pitch:g} mm ({width:g} × {height:g} mm) "
                f"do not fit on a {p.width:g} × {p.height:g} mm plate")
        if self.optics.aperture > h.pitch + 1e-9:
            raise ParameterError(
                f"optics.aperture {self.optics.aperture:g} mm is wider than the hogel pitch "
                f"{h.pitch:g} mm: every hogel would expose part of its neighbours again")
        half_v = h.field_of_view[1] / 2
        if self.optics.recording == "transmission" and abs(self.optics.reference_angle) <= half_v:
            raise ParameterError(
                f"optics.reference_angle {self.optics.reference_angle:g}° lies inside the "
                f"object beam's cone (±{half_v:g}°, half the vertical field of view): a "
                "transmission recording needs the reference from outside it")
        for name, coords in zip(("x", "y"), self.positions_on_plate(), strict=True):
            ax = self.stage[name]
            need = [ax.to_stage(v) for v in (min(coords), max(coords))]
            lo, hi = min(need), max(need)
            if lo < ax.min - 1e-9 or hi > ax.max + 1e-9:
                what = "columns" if name == "x" else "rows"
                raise ParameterError(
                    f"the hogel {what} need stage {name} = {lo:.3f}..{hi:.3f} mm, outside the "
                    f"stage travel {ax.min:g}..{ax.max:g} mm (fix [stage.{name}] origin/limits "
                    "or the [hogels] grid)")
        cw, ch = self.devices.display_size
        nh, nv = h.directions
        if cw < nh or ch < nv:
            raise ParameterError(
                f"devices.display_size {cw} × {ch} has fewer pixels than the hogel image "
                f"({nh} × {nv} directions): directions would be lost")

    @property
    def aperture(self) -> float:
        """The side of the exposed square (mm): ``optics.aperture``, or the pitch."""
        return self.optics.aperture or self.hogels.pitch

    @property
    def separation(self) -> str:
        """The separation shown by default: the laser's colour (:func:`separation_for`)."""
        return separation_for(self.optics.laser_wavelength)

    def positions_on_plate(self) -> tuple[list[float], list[float]]:
        """Hogel centres on the plate: ``(x of each column, y of each row)``, mm from the
        plate centre, x right and y up (row 0, at the top, has the largest y)."""
        x, y = self.hogels.centres()
        return [float(v) for v in x], [float(-v) for v in y]

    def target(self, row: int, column: int) -> dict[str, float]:
        """The stage target that puts hogel ``(row, column)`` under the object beam."""
        xs, ys = self.positions_on_plate()
        return {"x": self.stage["x"].to_stage(xs[column]),
                "y": self.stage["y"].to_stage(ys[row])}

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], source: str = "<dict>") -> OneStepPrinter:
        """Build from a parsed TOML document; unknown tables and keys are refused."""
        known = {"hogels", "plate", "optics", "stage", "devices", "calibration"}
        unknown = sorted(set(doc) - known)
        if unknown:
            raise ParameterError(f"unknown table(s) {', '.join(unknown)} in a one-step printer; "
                                 f"known: {', '.join(sorted(known))}")
        if not isinstance(doc.get("hogels"), Mapping):
            raise ParameterError("[hogels] must be a table")
        kwargs: dict[str, Any] = {"source": source,
                                  "hogels": HogelGeometry.from_dict(doc["hogels"])}
        for name, cls_ in (("plate", HogelPlate), ("optics", HogelOptics),
                           ("devices", Devices), ("calibration", HogelCalibration)):
            if name in doc:
                kwargs[name] = _build(cls_, name, doc[name])
        if "stage" in doc:
            kwargs["stage"] = stage_from_table(doc["stage"], _default_stage())
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        """The description as a TOML-ready mapping."""
        out: dict[str, Any] = {"hogels": self.hogels.to_dict()}
        for name in ("plate", "optics", "devices", "calibration"):
            out[name] = dataclasses.asdict(getattr(self, name))
        out["stage"] = {k: dataclasses.asdict(v) for k, v in self.stage.items()}
        return _plain(out)


def load_printer(path: str | Path | None) -> Printer | OneStepPrinter:
    """Read a printer description (TOML); ``None`` gives :func:`default_printer`.

    The kind follows the table present: ``[hogels]`` is a one-step printer
    (:class:`OneStepPrinter`), anything else the
    flat-format :class:`Printer` (``[geometry]``, or the thesis's camera track)."""
    if path is None:
        return default_printer()
    doc = load_toml(path, "printer description")
    try:
        if "hogels" in doc:
            if "geometry" in doc:
                raise ParameterError(
                    "a printer has either [geometry] (flat format: views through slits) or "
                    "[hogels] (one-step: a grid of hogels), not both")
            return OneStepPrinter.from_dict(doc, source=str(path))
        return Printer.from_dict(doc, source=str(path))
    except ParameterError as exc:
        raise ParameterError(str(exc), path) from None


def load_calibration(path: str | Path, base: Calibration | HogelCalibration | None = None
                     ) -> Calibration | HogelCalibration:
    """A calibration file (a ``[calibration]`` table, or the keys at top level) merged
    over ``base`` (the printer's): keys it does not give keep ``base``'s values, and its
    ``exposure`` times replace only the separations it names (a one-step printer's
    :class:`HogelCalibration`: its keys replace the
    printer's)."""
    doc = load_toml(path, "calibration")
    values = dict(doc.get("calibration", doc))
    if isinstance(base, HogelCalibration):
        try:
            return base.merged(values)
        except ParameterError as exc:
            raise ParameterError(str(exc), path) from None
    if base is not None:
        merged: dict[str, Any] = {"exposure": dict(base.exposure), "settle": base.settle,
                                  "view_scale": list(base.view_scale)}
        exposure = values.pop("exposure", {})
        if not isinstance(exposure, Mapping):
            raise ParameterError("calibration.exposure must be a table of times", path)
        merged["exposure"].update(exposure)
        merged.update(values)
        values = merged
    try:
        return Calibration.from_dict(values)
    except ParameterError as exc:
        raise ParameterError(str(exc), path) from None


def to_toml(doc: Mapping[str, Any]) -> str:
    """Write a mapping of tables (scalars, lists, inline tables; a table whose values are
    all tables, like ``stage``, becomes ``[stage.x]``…) as TOML."""

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int | float):
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list | tuple):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        if isinstance(v, Mapping):
            return "{" + ", ".join(f"{k} = {scalar(x)}" for k, x in v.items()) + "}"
        raise TypeError(type(v))

    lines: list[str] = []
    for name, body in doc.items():
        nested = bool(body) and all(isinstance(v, Mapping) for v in body.values())
        parts = [(f"{name}.{k}", v) for k, v in body.items()] if nested else [(name, body)]
        for title, values in parts:
            lines.append(f"[{title}]")
            lines.extend(f"{k} = {scalar(v)}" for k, v in values.items())
            lines.append("")
    return "\n".join(lines)
