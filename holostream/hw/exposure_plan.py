"""The exposure plan: every exposure of a plate, in order, before any hardware is touched.

Modes:

- ``rainbow``: three bands (red below, green in the centre, blue above, SPEC §8) of one
  slit per view, each exposed with that view's separation of the band's colour:
  ``3 × N`` exposures. Bands are exposed red, green, blue; within a band the slits run
  left to right, then right to left in the next band (serpentine, the shortest path).
- ``achromatic``: one full-aperture band centred on H1, one separation (default red,
  as the thesis remastered the heart), ``N`` exposures.

Exposure times come from the calibration (per separation, times the optional per-view
scale) and are rounded up to the shutter's resolution (GRBL dwells are multiples of its
``DWELL_TIME_STEP``); a time the shutter cannot give (an SC10 opens for 999.999 s at
most) refuses the plan, dry run included. Stage targets are rounded to whole steps. The plan's
:meth:`~ExposurePlan.digest` names everything that decides what lands on the plate; a
journal is only ever resumed with the plan it was started with. A one-step printer's
plan (one exposure per hogel) is :mod:`holostream.hw.one_step_plan`, built on this one.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from holostream.errors import ParameterError, StoreError
from holostream.hw.bands import CHANNELS, Band
from holostream.hw.printer import Calibration, Devices, Printer
from holostream.store.frames import FrameStore

MODES = ("rainbow", "achromatic")


@dataclass(frozen=True)
class Exposure:
    """One exposure: which slit of which band, where the stage goes, for how long, and
    which frame and separation the display shows."""

    index: int
    band: str
    separation: str
    view: int
    slit: float
    height: float
    target: Mapping[str, float]
    seconds: float
    settle: float

    @property
    def frame(self) -> int:
        """The frame (view) of the store whose separation is shown."""
        return self.view

    def label(self) -> str:
        return f"{self.band} band, view {self.view}"

    def record(self) -> dict[str, Any]:
        """What the journal's ``start`` record and the display's metadata say it is."""
        return {"band": self.band, "separation": self.separation, "view": self.view}

    def to_dict(self) -> dict[str, Any]:
        return {"i": self.index, "band": self.band, "separation": self.separation,
                "view": self.view, "slit": round(self.slit, 6), "height": round(self.height, 6),
                "target": {k: round(v, 6) for k, v in self.target.items()},
                "seconds": self.seconds}


@dataclass(frozen=True)
class Estimate:
    """Duration estimate (s) of a plan, by kind of work."""

    exposure: float
    motion: float
    settle: float
    display: float

    @property
    def total(self) -> float:
        return self.exposure + self.motion + self.settle + self.display


def format_seconds(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 60 else f"{seconds:.1f} s"


@dataclass(frozen=True)
class ExposurePlan:
    """The ordered exposures of one plate."""

    mode: str
    frames: str
    frames_key: str
    printer: Printer
    calibration: Calibration
    bands: tuple[Band, ...]
    exposures: tuple[Exposure, ...]
    display_size: tuple[int, int] = (640, 480)
    quantum: float = 0.001
    notes: tuple[str, ...] = field(default=())

    def __len__(self) -> int:
        return len(self.exposures)

    def to_dict(self) -> dict[str, Any]:
        """What decides the plate: mode, frames, display size and every exposure."""
        return {"mode": self.mode, "frames_key": self.frames_key,
                "display_size": list(self.display_size),
                "exposures": [e.to_dict() for e in self.exposures]}

    @property
    def digest(self) -> str:
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return "sha256:" + hashlib.sha256(text.encode()).hexdigest()

    def calibration_record(self) -> dict[str, Any]:
        """The calibration as the journal's ``plan`` record carries it."""
        c = self.calibration
        return {"exposure": dict(c.exposure), "settle": c.settle,
                "view_scale": list(c.view_scale)}

    def header_extra(self) -> dict[str, Any]:
        """Fields a kind of plan adds to the journal's ``plan`` record (none here)."""
        return {}

    def path_length(self) -> dict[str, float]:
        """The distance (mm) each axis travels from the first target to the last."""
        out = {a: 0.0 for a in self.printer.stage}
        for before, after in zip(self.exposures[:-1], self.exposures[1:], strict=True):
            for a in out:
                out[a] += abs(after.target[a] - before.target[a])
        return out

    def estimate(self, start: Mapping[str, float] | None = None) -> Estimate:
        """Exposure, motion (trapezoidal moves at the axes' rate and acceleration),
        settle and display time of the whole plan (from ``start``, default the first
        target)."""
        axes = self.printer.stage
        latency = self.printer.devices.display_latency
        here = dict(start or (self.exposures[0].target if self.exposures else {}))
        motion = settle = 0.0
        for e in self.exposures:
            t = max((axes[a].move_time(e.target[a] - here.get(a, e.target[a])) for a in axes),
                    default=0.0)
            motion += t
            settle += e.settle if t > 0 or e.index == 0 else 0.0
            here = dict(e.target)
        exposure = sum(e.seconds for e in self.exposures)
        return Estimate(exposure, motion, settle, latency * len(self.exposures))

    def travel_needed(self) -> dict[str, tuple[float, float]]:
        """The range of stage coordinates the plan visits, per axis."""
        out: dict[str, tuple[float, float]] = {}
        for axis in self.printer.stage:
            values = [e.target[axis] for e in self.exposures]
            out[axis] = (min(values), max(values)) if values else (0.0, 0.0)
        return out

    def check_travel(self, limits: Mapping[str, tuple[float, float]] | None = None,
                     source: str = "the printer description") -> None:
        """Refuse the plan if any target lies outside ``limits`` (default: the printer's
        stage travel). Raises :class:`ParameterError` naming the first offender."""
        if limits is None:
            limits = {a: (ax.min, ax.max) for a, ax in self.printer.stage.items()}
        bad = []
        for e in self.exposures:
            for axis, (lo, hi) in limits.items():
                v = e.target.get(axis)
                if v is not None and not lo - 1e-9 <= v <= hi + 1e-9:
                    bad.append((e, axis, v, lo, hi))
        if bad:
            e, axis, v, lo, hi = bad[0]
            count = len({b[0].index for b in bad})
            raise ParameterError(
                f"exposure {e.index + 1} ({e.label()}) needs {axis} = {v:.3f} mm, outside the "
                f"stage travel {lo:g}..{hi:g} mm ({source}); {count} of {len(self)} "
                "exposures are out of travel, so the plan is refused before any motion "
                "(fix [stage] origin/limits or the geometry)")

    def summary(self) -> str:
        """Human-readable description: bands, counts, travel and duration estimate."""
        est = self.estimate()
        lines = [f"plan: {self.mode}, {len(self)} exposures of {self.frames}",
                 f"  plan digest {self.digest[:23]}…"]
        for b in self.bands:
            n = sum(1 for e in self.exposures if e.band == b.name)
            times = sorted({e.seconds for e in self.exposures if e.band == b.name})
            t = (f"{times[0]:g} s" if len(times) == 1
                 else f"{times[0]:g}..{times[-1]:g} s") if times else "-"
            lines.append(f"  {b.name:>10} band: {n} exposures of the {b.channel} separation, "
                         f"{t}, H1 {b.low:+.2f}..{b.high:+.2f} mm (height {b.height:.2f} mm)")
        for axis, (lo, hi) in self.travel_needed().items():
            ax = self.printer.stage[axis]
            lines.append(f"  stage {axis}: {lo:.3f}..{hi:.3f} mm within travel "
                         f"{ax.min:g}..{ax.max:g} mm")
        lines.append(f"  estimate: {format_seconds(est.total)} (exposure "
                     f"{format_seconds(est.exposure)}, motion {format_seconds(est.motion)}, "
                     f"settle {format_seconds(est.settle)}, display "
                     f"{format_seconds(est.display)})")
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)


def shutter_seconds(asked: float, quantum: float) -> float:
    """``asked`` s rounded up to a whole number of the shutter's ``quantum``."""
    return round(math.ceil(asked / quantum - 1e-6) * quantum, 6)


def check_shutter_times(exposures: Sequence[Any], devices: Devices, rounded: int,
                        what: str) -> list[str]:
    """Refuse an exposure time the shutter cannot give (naming ``what`` to change); the
    plan's note on ``rounded`` times rounded up to its resolution."""
    low, high = devices.exposure_limits()
    for e in exposures:
        if not low - 1e-9 <= e.seconds <= high + 1e-9:
            raise ParameterError(
                f"exposure {e.index + 1} ({e.label()}) is {e.seconds:g} s, outside what the "
                f"{devices.shutter} shutter can time ({low:g}..{high:g} s); change {what}")
    if not rounded:
        return []
    return [f"{rounded} exposure time(s) rounded up to the shutter's "
            f"{devices.exposure_quantum() * 1000:g} ms resolution"]


def frames_key(store: FrameStore) -> str:
    key = store.attrs.get("render_key")
    if key:
        return str(key)
    text = json.dumps(store.attrs, sort_keys=True, default=str)
    return "attrs:" + hashlib.sha256(text.encode()).hexdigest()


def check_frames(store: FrameStore, printer: Printer) -> None:
    """Refuse frames that are incomplete or were rendered for another camera track."""
    if not store.complete:
        raise StoreError("the frame store is not complete (a render is unfinished)", store.path)
    kind = (store.attrs.get("camera") or {}).get("kind", "stereogram")
    if kind != "stereogram":
        raise ParameterError(f"the frames are a {kind} sequence, not stereogram views",
                             store.path)
    if store.views != printer.geometry.views:
        raise ParameterError(f"the frame store has {store.views} views but the printer "
                             f"exposes {printer.geometry.views} slits", store.path)
    rendered = store.attrs.get("printer")  # the renderer's PrinterGeometry.to_dict()
    if rendered is not None and dict(rendered) != printer.geometry.to_dict():
        raise ParameterError(
            f"the frames were rendered for another camera track ({rendered}) than the "
            f"printer's ({printer.geometry.to_dict()}); re-render or use that printer",
            store.path)


def make_plan(frames: FrameStore, printer: Printer, calibration: Calibration | None = None,
              mode: str = "rainbow", separation: str = "red",
              serpentine: bool = True) -> ExposurePlan:
    """Plan every exposure of a plate from a (complete) frame store."""
    if mode not in MODES:
        raise ParameterError(f"mode must be one of {', '.join(MODES)}, not {mode!r}")
    if separation not in CHANNELS:
        raise ParameterError(f"separation must be one of {', '.join(CHANNELS)}, "
                             f"not {separation!r}")
    check_frames(frames, printer)
    cal = calibration or printer.calibration
    if cal.view_scale and len(cal.view_scale) != printer.geometry.views:
        raise ParameterError(f"calibration.view_scale has {len(cal.view_scale)} factors "
                             f"for {printer.geometry.views} views")
    if mode == "rainbow":
        layout = printer.bands
        bands = tuple(layout.band(n) for n in ("red", "green", "blue"))
    else:
        bands = (printer.achromatic_band(separation),)
    quantum = printer.devices.exposure_quantum()
    slits = printer.slit_positions()
    sx, sy = printer.stage["x"], printer.stage["y"]
    exposures: list[Exposure] = []
    rounded = 0
    for k, band in enumerate(bands):
        views = list(range(printer.geometry.views))
        if serpentine and k % 2 == 1:
            views.reverse()
        for v in views:
            asked = cal.time_for(band.channel, v, achromatic=mode == "achromatic")
            seconds = shutter_seconds(asked, quantum)
            rounded += seconds != round(asked, 6)
            exposures.append(Exposure(
                index=len(exposures), band=band.name, separation=band.channel, view=v,
                slit=float(slits[v]), height=band.centre,
                target={"x": sx.to_stage(float(slits[v])), "y": sy.to_stage(band.centre)},
                seconds=seconds, settle=cal.settle))
    notes = check_shutter_times(exposures, printer.devices, rounded,
                                "the calibration (exposure, view_scale)")
    plan = ExposurePlan(mode=mode, frames=str(frames.path), frames_key=frames_key(frames),
                        printer=printer, calibration=cal, bands=bands,
                        exposures=tuple(exposures),
                        display_size=printer.devices.display_size, quantum=quantum,
                        notes=tuple(notes))
    return plan
