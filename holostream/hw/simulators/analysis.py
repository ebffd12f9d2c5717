"""What physically happened, rebuilt from simulator event logs.

:func:`physical_exposures` pairs each shutter opening with the stage position and the
frame on the display at that moment, and says whether the stage moved while the
shutter was open. Stage logs: GRBL ``move``/``stop``/``home`` events with XYZ vectors;
SMC100 events with an ``address`` (mapped to an axis by ``axes``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

Event = Mapping[str, Any]


@dataclass(frozen=True)
class PhysicalExposure:
    opened: float
    closed: float | None
    position: Mapping[str, float]
    moved: bool
    digest: str | None
    shown_seq: int | None

    @property
    def duration(self) -> float | None:
        return None if self.closed is None else self.closed - self.opened


def shutter_intervals(events: Sequence[Event]) -> list[tuple[float, float | None]]:
    out: list[tuple[float, float | None]] = []
    start = None
    for e in events:
        if e.get("event") != "shutter":
            continue
        t = e.get("tm", e["t"])
        if e["open"] and start is None:
            start = t
        elif not e["open"] and start is not None:
            out.append((start, t))
            start = None
    if start is not None:
        out.append((start, None))
    return out


class StageTimeline:
    """Positions over time from stage events."""

    def __init__(self, events: Sequence[Event], axes: Mapping[int, str] | None = None) -> None:
        self.axes = axes
        self.segments: list[tuple[str, float, float, float, float]] = []  # axis,t0,t1,p0,p1
        self.points: list[tuple[str, float, float]] = []  # axis, t, position (home/stop)
        for e in events:
            kind = e.get("event")
            if kind not in ("move", "stop", "home"):
                continue
            for axis, values in self._split(e).items():
                if kind == "move":
                    self.segments.append((axis, e["t0"], e["t1"], values[0], values[1]))
                else:
                    self.points.append((axis, e.get("tm", e["t"]), values[0]))

    def _split(self, e: Event) -> dict[str, tuple[float, ...]]:
        if "address" in e:
            axis = (self.axes or {}).get(e["address"], str(e["address"]))
            if e["event"] == "move":
                return {axis: (e["from"], e["to"])}
            return {axis: (e["pos"],)}
        names = ("x", "y", "z")
        if e["event"] == "move":
            return {n: (e["from"][i], e["to"][i]) for i, n in enumerate(names)}
        return {n: (e["pos"][i],) for i, n in enumerate(names)}

    def position(self, t: float) -> dict[str, float]:
        out: dict[str, float] = {}
        latest: dict[str, float] = {}
        for axis, t0, t1, p0, p1 in self.segments:
            if t0 <= t and t0 >= latest.get(axis, -1e300):
                latest[axis] = t0
                out[axis] = p1 if t >= t1 else p0 + (p1 - p0) * (t - t0) / max(t1 - t0, 1e-12)
        for axis, tp, p in self.points:
            if tp <= t and tp >= latest.get(axis, -1e300):
                latest[axis] = tp
                out[axis] = p
        return out

    def moving(self, t0: float, t1: float) -> bool:
        """Whether any move (not cut short by a stop before it) overlaps ``[t0, t1]``."""
        for axis, a, b, p0, p1 in self.segments:
            if p0 == p1 or not (a < t1 and b > t0):
                continue
            stops = [tp for ax, tp, _ in self.points if ax == axis and a <= tp <= b]
            end = min(stops) if stops else b
            if a < t1 and end > t0:
                return True
        return False


def physical_exposures(shutter: Sequence[Event], stage: Sequence[Event],
                       display: Sequence[Event] = (),
                       axes: Mapping[int, str] | None = None) -> list[PhysicalExposure]:
    timeline = StageTimeline(stage, axes)
    shown = [e for e in display if e.get("event") == "shown"]
    out = []
    for opened, closed in shutter_intervals(shutter):
        before = [e for e in shown if e["t"] <= opened]
        frame = before[-1] if before else None
        out.append(PhysicalExposure(
            opened=opened, closed=closed, position=timeline.position(opened),
            moved=timeline.moving(opened, closed if closed is not None else opened),
            digest=frame["digest"] if frame else None,
            shown_seq=frame["seq"] if frame else None))
    return out
