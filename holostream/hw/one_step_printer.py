"""The one-step (direct-write) printer description: a grid of hogels written one by one.

A one-step printer (Halle & Kropp, SPIE 3011, 1997; the direct-write printers of Geola
and Zebra Imaging) records the hologram hogel by hogel: the SLM in the object beam shows
that hogel's image (its frame: one pixel per ray direction), a lens focuses the object
beam onto the hogel's square on the plate through an aperture, a reference beam meets it
there, and the shutter times the exposure; then the stage moves the plate to the next
hogel. Both stage axes move the plate, so ``[stage.x]`` and ``[stage.y]`` place the
hogel, not a slit and a band. Tables (unknown tables and keys are refused)::

    [hogels]        columns, rows, pitch, directions, field_of_view  (params.HogelGeometry)
    [plate]         width, height                       (the holographic plate, mm)
    [optics]        laser_wavelength, reference_angle, recording, aperture
    [stage.x]       min, max, origin, sign, steps_per_mm, rate, acceleration
    [stage.y]       (the same; x moves the plate across the columns, y across the rows)
    [devices]       as the flat-format printer's (hw/printer.py)
    [calibration]   exposure (s per hogel), settle (s after each move)

Plate coordinates are mm from the plate's centre, x to the right and **y up** (as on
the flat-format H1); hogel ``(r, c)`` lies at ``x = x_c``, ``y = −y_r`` with
``(x_c, y_r)`` from :meth:`HogelGeometry.centres` (row 0 at the top, so its ``y_r`` is
the most negative). The stage target is ``origin + sign · coordinate`` in whole steps,
as for the flat-format printer (:meth:`~holostream.hw.printer.Axis.to_stage`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from holostream.errors import ParameterError
from holostream.hw.printer import Axis, Devices, _build, _number, _plain, stage_from_table
from holostream.params import HogelGeometry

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
    """A one-step printer: the hogel grid (the renderer's hogel cameras come from the same
    :class:`HogelGeometry`), the plate, the optics, the stage, devices, calibration."""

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

