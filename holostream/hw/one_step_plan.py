"""The exposure plan of a one-step printer: one exposure per hogel, over the 2-D grid.

Order: row by row from the top (row 0), the columns of even rows left to right and of
odd rows right to left (serpentine, boustrophedon): every move is then one pitch along
one axis, ``rows × columns − 1`` moves in all, the shortest path through the grid;
``serpentine=False`` gives raster order (every row left to right, a fly-back of
``(columns − 1) · pitch`` after each). The hogel image shown is the frame of that hogel
(frame ``V = r · columns + c``, row-major from the top-left, as the renderer writes
hogel frames), one colour separation of it (default: the laser's colour). Times are the
calibration's, rounded up to the shutter's resolution; the estimate is the flat-format
plan's (trapezoidal moves, settle, display latency, exposure).

The plan is an :class:`~holostream.hw.exposure_plan.ExposurePlan` (same digest, travel
checks, estimate), so :class:`~holostream.hw.job.ExposureJob`, the journal and the plate
registry run it unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from holostream.errors import ParameterError, StoreError
from holostream.hw.bands import CHANNELS
from holostream.hw.exposure_plan import (
    ExposurePlan,
    check_shutter_times,
    format_seconds,
    frames_key,
    shutter_seconds,
)
from holostream.hw.printer import HogelCalibration, OneStepPrinter
from holostream.params import HogelGeometry
from holostream.store.frames import FrameStore

MODE = "one-step"


@dataclass(frozen=True)
class HogelExposure:
    """One hogel: where it is (grid and plate), where the stage goes, for how long, and
    which frame and separation the SLM shows."""

    index: int
    hogel: int
    row: int
    column: int
    separation: str
    position: tuple[float, float]
    target: Mapping[str, float]
    seconds: float
    settle: float

    @property
    def frame(self) -> int:
        """The frame of the store shown: the hogel's own (row-major from the top-left)."""
        return self.hogel

    def label(self) -> str:
        return f"hogel {self.hogel}, row {self.row}, column {self.column}"

    def record(self) -> dict[str, Any]:
        """What the journal's ``start`` record and the display's metadata say it is."""
        return {"hogel": self.hogel, "row": self.row, "column": self.column,
                "separation": self.separation}

    def to_dict(self) -> dict[str, Any]:
        return {"i": self.index, **self.record(),
                "position": [round(v, 6) for v in self.position],
                "target": {k: round(v, 6) for k, v in self.target.items()},
                "seconds": self.seconds}


@dataclass(frozen=True)
class HogelPlan(ExposurePlan):
    """The ordered hogel exposures of one plate (``bands`` is empty)."""

    printer: OneStepPrinter
    calibration: HogelCalibration
    exposures: tuple[HogelExposure, ...]
    order: str = "serpentine"

    @property
    def hogels(self) -> HogelGeometry:
        return self.printer.hogels

    def to_dict(self) -> dict[str, Any]:
        return {**super().to_dict(), "order": self.order, "hogels": self.hogels.to_dict()}

    def calibration_record(self) -> dict[str, Any]:
        return self.calibration.to_dict()

    def header_extra(self) -> dict[str, Any]:
        return {"order": self.order, "grid": [self.hogels.rows, self.hogels.columns]}

    def summary(self) -> str:
        """Count, order, travel and duration estimate, as ``--dry-run`` prints it."""
        h, est = self.hogels, self.estimate()
        seconds = sorted({e.seconds for e in self.exposures})
        separation = self.exposures[0].separation if self.exposures else "-"
        moves = sum(1 for a, b in zip(self.exposures[:-1], self.exposures[1:], strict=True)
                    if dict(a.target) != dict(b.target))
        walk = ("row 0 left to right, row 1 right to left, …" if self.order == "serpentine"
                else "every row left to right")
        lines = [f"plan: one-step, {len(self)} hogel exposures of {self.frames}",
                 f"  plan digest {self.digest[:23]}…",
                 f"  hogels: {h.columns} columns × {h.rows} rows, pitch {h.pitch:g} mm "
                 f"({h.plate_size[0]:g} × {h.plate_size[1]:g} mm), {h.directions[0]} × "
                 f"{h.directions[1]} directions over {h.field_of_view[0]:g}° × "
                 f"{h.field_of_view[1]:g}°",
                 f"  order: {self.order} ({walk}); each hogel shows its own frame, the "
                 f"{separation} separation, "
                 + (f"{seconds[0]:g} s" if len(seconds) == 1 else
                    f"{seconds[0]:g}..{seconds[-1]:g} s" if seconds else "-")]
        for axis, (lo, hi) in self.travel_needed().items():
            ax = self.printer.stage[axis]
            lines.append(f"  stage {axis}: {lo:.3f}..{hi:.3f} mm within travel "
                         f"{ax.min:g}..{ax.max:g} mm")
        path = self.path_length()
        lines.append(f"  travel: {moves} moves, x {path['x']:.1f} mm, y {path['y']:.1f} mm")
        lines.append(f"  estimate: {format_seconds(est.total)} (exposure "
                     f"{format_seconds(est.exposure)}, motion {format_seconds(est.motion)}, "
                     f"settle {format_seconds(est.settle)}, display "
                     f"{format_seconds(est.display)})")
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)


def hogel_order(rows: int, columns: int, serpentine: bool = True) -> list[tuple[int, int]]:
    """``(row, column)`` of every hogel in exposure order (module doc)."""
    out = []
    for r in range(rows):
        cols = range(columns - 1, -1, -1) if serpentine and r % 2 == 1 else range(columns)
        out.extend((r, c) for c in cols)
    return out


def check_hogel_frames(store: FrameStore, printer: OneStepPrinter) -> None:
    """Refuse frames that are incomplete, are not hogel images, or were rendered for
    another hogel grid than the printer's (counts, pitch, directions, field of view)."""
    if not store.complete:
        raise StoreError("the frame store is not complete (a render is unfinished)", store.path)
    kind = (store.attrs.get("camera") or {}).get("kind", "stereogram")
    if kind != "hogel":
        raise ParameterError(
            f"the frames are a {kind} sequence, not hogel images: a one-step printer needs "
            "frames rendered with its description (holostream render … --printer)",
            store.path)
    rendered = store.attrs.get("hogels")
    want = printer.hogels
    if not isinstance(rendered, Mapping):
        raise ParameterError("the hogel frames do not record their hogel grid "
                             "(attrs[\"hogels\"])", store.path)
    try:
        got = HogelGeometry.from_dict(rendered)
    except ParameterError as exc:
        raise ParameterError(f"the frames' hogel grid is unreadable: {exc}",
                             store.path) from None
    differ = [f"{name} {_show(getattr(got, name))} (printer: {_show(getattr(want, name))})"
              for name in ("columns", "rows", "pitch", "directions", "field_of_view")
              if getattr(got, name) != getattr(want, name)]
    if differ:
        raise ParameterError(
            "the frames were rendered for another hogel grid than the printer's: "
            + ", ".join(differ) + "; re-render with this printer or use the one they were "
            "rendered for", store.path)
    grid = store.attrs.get("grid")
    if grid is not None and list(grid) != [want.rows, want.columns]:
        raise ParameterError(f"the frames' grid {list(grid)} is not the printer's "
                             f"[{want.rows}, {want.columns}] (rows, columns)", store.path)
    if store.views != want.count:
        raise ParameterError(f"the frame store has {store.views} frames for "
                             f"{want.count} hogels", store.path)
    _, height, width = store.shape
    if (width, height) != want.directions:
        raise ParameterError(f"the hogel frames are {width} × {height} pixels, not the "
                             f"printer's {want.directions[0]} × {want.directions[1]} "
                             "directions", store.path)


def _show(value: Any) -> str:
    if isinstance(value, tuple):
        return " × ".join(f"{v:g}" for v in value)
    return f"{value:g}"


def make_hogel_plan(frames: FrameStore, printer: OneStepPrinter,
                    calibration: HogelCalibration | None = None,
                    separation: str | None = None, serpentine: bool = True) -> HogelPlan:
    """Plan one exposure per hogel from a (complete) store of hogel frames."""
    separation = separation or printer.separation
    if separation not in CHANNELS:
        raise ParameterError(f"separation must be one of {', '.join(CHANNELS)}, "
                             f"not {separation!r}")
    check_hogel_frames(frames, printer)
    cal = calibration or printer.calibration
    h = printer.hogels
    quantum = printer.devices.exposure_quantum()
    seconds = shutter_seconds(cal.exposure, quantum)
    xs, ys = printer.positions_on_plate()
    exposures = tuple(
        HogelExposure(index=i, hogel=r * h.columns + c, row=r, column=c,
                      separation=separation, position=(xs[c], ys[r]),
                      target=printer.target(r, c), seconds=seconds, settle=cal.settle)
        for i, (r, c) in enumerate(hogel_order(h.rows, h.columns, serpentine)))
    rounded = len(exposures) if seconds != round(cal.exposure, 6) else 0
    notes = check_shutter_times(exposures, printer.devices, rounded,
                                "the calibration's exposure")
    return HogelPlan(mode=MODE, frames=str(frames.path), frames_key=frames_key(frames),
                     printer=printer, calibration=cal, bands=(), exposures=exposures,
                     display_size=printer.devices.display_size, quantum=quantum,
                     notes=tuple(notes), order="serpentine" if serpentine else "raster")
