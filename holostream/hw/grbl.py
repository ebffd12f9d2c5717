"""Driver for a GRBL 1.1 motion controller: the XY stage and, optionally, the shutter.

Protocol (gnea/grbl ``doc/markdown/interface.md``, ``commands.md``,
``realtime_cmds.md``, ``laser_mode.md``): send-response streaming, one line at a time
(or a few short lines at once, within the 128-byte receive buffer); each line answers
``ok`` or ``error:N``; ``ALARM:N``, ``[MSG:…]``, ``[GC:…]`` and the welcome
``Grbl 1.1… ['$' for help]`` are push messages; realtime bytes are not lines.

Commands used: ``0x18`` soft reset (at connect, and to stop: it kills coolant and
spindle at once, even mid-dwell, and halts motion), ``?`` status
(``<State|MPos:x,y,z|…>``, or ``WPos`` with ``WCO`` every 10–30 reports when ``$10``
bit 0 is clear; inches when ``$13=1``; the accessory state ``A:`` with ``Ov:``), ``!``
feed hold, ``$$`` settings (``$10``, ``$13``, ``$22`` homing, ``$32`` laser mode,
``$100/$101`` steps, ``$110/$111`` rates, ``$120/$121`` accelerations, ``$130/$131``
travel), ``$H`` homing (at every connect: a job only runs on a referenced stage; with
homing disabled only if ``home="never"`` says the operator referenced it by hand; the
startup lines ``$N`` then run and echo ``>LINE:ok``), ``G21 G90`` after it, moves as
``G21 G90 G53 G0 X… Y…`` (machine coordinates, millimetres: no work offset ``G54``…
``G59``/``G10``/``G92`` and no ``G20`` left by a startup line applies), ``G4 P0`` to
wait for the planner, and the exposure ``M8`` / ``G4 P<s>``… / ``M9`` (flood output as
the shutter line) or ``G1 M3 S<power>`` / ``G4 P<s>``… / ``M5 G0`` (laser mode), sent
together so the controller times the dwell; the output is then confirmed off from the
status report's accessory state (``$G``, always M5/M9 after a reset, is not evidence).
GRBL dwells in whole ``DWELL_TIME_STEP``s (50 ms unless rebuilt), rounding up, counted
in a ``uint16_t``: longer dwells are split (:data:`MAX_DWELL_STEPS`). Machine
coordinates after homing lie in ``[−$13x, 0]``.
"""

from __future__ import annotations

import logging
import math
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass

from holostream.hw.devices import (
    DeviceAlarm,
    DeviceReplyError,
    DeviceTimeout,
    HardwareError,
    ProtocolError,
)
from holostream.hw.serialport import SerialDevice, SerialLink

log = logging.getLogger("holostream.hw")

ERRORS = {1: "G-code word letter not found", 2: "numeric value format not valid or missing",
          3: "'$' command not recognized", 4: "negative value for a positive value",
          5: "homing not enabled", 8: "'$' command needs Idle", 9: "G-code locked out "
          "during alarm or jog", 11: "line too long", 15: "jog target exceeds travel",
          20: "unsupported G-code command", 22: "feed rate not set",
          24: "two G-code commands need axis words", 25: "G-code word repeated",
          28: "missing P or L value", 36: "unused G-code words"}
ALARMS = {1: "hard limit triggered (position likely lost)",
          2: "G-code motion target exceeds machine travel",
          3: "reset while in motion (position likely lost)", 6: "homing fail: reset",
          8: "homing fail: could not clear limit switch",
          9: "homing fail: limit switch not found"}


MAX_DWELL_STEPS = 65000
"""Steps per ``G4``: GRBL counts a dwell in a ``uint16_t`` (``nuts_bolts.c``
``delay_sec``: ``ceil(1000/DWELL_TIME_STEP*seconds)``), so 65536 steps or more wrap
around; longer exposures are split into several dwells, kept below 65535 with a margin
for GRBL's 32-bit float arithmetic."""


@dataclass(frozen=True)
class GrblStatus:
    """One status report: ``state``, the machine position (mm, whatever ``$10``/``$13``
    made the controller report) and the raw ``fields``."""

    state: str
    mpos: tuple[float, ...]
    fields: Mapping[str, str]

    @property
    def accessories(self) -> str | None:
        """The accessory state (``A:`` letters, "" when absent) if this report carries
        the override refresh (``Ov:``), which it always comes with; else ``None``
        (interface.md: ``A:`` is omitted when no accessory is on)."""
        if "Ov" not in self.fields:
            return None
        return self.fields.get("A", "")


def _vector(text: str, line: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ProtocolError(f"GRBL: bad position in {line!r}") from None


def parse_status(line: str, wco: tuple[float, ...] | None = None,
                 inches: bool = False) -> tuple[GrblStatus, tuple[float, ...] | None]:
    """A status report ``<State|MPos:…|…>`` or ``<State|WPos:…|…|WCO:…>``, and the work
    coordinate offset known after it (``WCO`` comes only every 10–30 reports: a WPos
    report needs the last one, ``wco``). ``inches``: ``$13=1``, positions in inches."""
    if not (line.startswith("<") and line.endswith(">")):
        raise ProtocolError(f"GRBL: not a status report: {line!r}")
    parts = line[1:-1].split("|")
    fields = dict(p.split(":", 1) for p in parts[1:] if ":" in p)
    scale = 25.4 if inches else 1.0
    if "WCO" in fields:
        wco = tuple(v * scale for v in _vector(fields["WCO"], line))
    if "MPos" in fields:
        mpos = tuple(v * scale for v in _vector(fields["MPos"], line))
    elif "WPos" in fields:
        if wco is None:
            raise ProtocolError(f"GRBL: work position without a known offset (WCO): {line!r}")
        wpos = _vector(fields["WPos"], line)
        mpos = tuple(v * scale + w for v, w in zip(wpos, wco, strict=False))
    else:
        raise ProtocolError(f"GRBL: status report without a position: {line!r}")
    return GrblStatus(parts[0], mpos, fields), wco


class GrblController(SerialDevice):
    """A GRBL 1.1 controller driving axes ``x``, ``y`` and a shutter output."""

    device = "GRBL"
    axes = ("x", "y")

    def __init__(self, link: SerialLink, *, output: str = "flood", power: float = 1000.0,
                 dwell_step: float = 0.05, home: bool | str = "always", timeout: float = 1.0,
                 home_timeout: float = 120.0) -> None:
        if output not in ("flood", "laser"):
            raise ValueError(output)
        super().__init__(link, timeout=timeout)
        self.output, self.power = output, power
        self.dwell_step = dwell_step
        self.home_mode = "always" if home is True else "never" if home is False else home
        if self.home_mode not in ("always", "never"):
            raise ValueError(home)
        self.home_timeout = home_timeout
        self.settings: dict[int, float] = {}
        self.connected = False
        self._last: GrblStatus | None = None
        self._wco: tuple[float, ...] | None = None

    # ------------------------------------------------------------ framing

    def _read_reply(self, timeout: float, what: str) -> list[str]:
        lines: list[str] = []
        for received in self.link.lines(timeout, what=f"reply to {what}"):
            line = received.strip()
            if line == "ok":
                return lines
            if line.startswith("error:"):
                raise DeviceReplyError(f"GRBL refused {what}: {_explained(line, ERRORS)}")
            if line.startswith("ALARM:"):
                raise DeviceAlarm(f"GRBL alarm during {what}: {_explained(line, ALARMS)}")
            if line.startswith("Grbl "):
                raise DeviceAlarm(f"GRBL reset itself during {what} (power or USB glitch?)")
            if line == "" or line.startswith("<"):
                continue
            if line.startswith(">") and re.fullmatch(r">.*:(ok|error:\d+)", line):
                # a stored startup line ($N) ran, after a reset or homing: its modal state
                # (G20, G91, G55…) is why every move states G21 G90 G53 itself
                if not line.endswith(":ok"):
                    log.warning("GRBL: a startup line failed: %s", line)
                lines.append(line)
                continue
            if line.startswith("[") and line.endswith("]") or re.fullmatch(r"\$N?\d+=.*",
                                                                            line):
                lines.append(line)
                continue
            raise ProtocolError(f"GRBL: unrecognised reply {line!r} to {what}")
        raise AssertionError("unreachable: lines() ends by DeviceTimeout")

    def command(self, line: str, timeout: float | None = None) -> list[str]:
        """Send one line and wait for its ``ok``; returns the push lines before it."""
        self.link.write(line.encode("ascii") + b"\n")
        return self._read_reply(self.timeout if timeout is None else timeout, repr(line))

    def commands(self, lines: list[str], timeout: float) -> None:
        """Send short lines together (≤ 127 bytes) and wait for all their ``ok``s."""
        data = "".join(f"{ln}\n" for ln in lines).encode("ascii")
        if len(data) > 127:
            raise ValueError("GRBL receive buffer is 128 bytes")
        self.link.write(data)
        deadline = time.monotonic() + timeout
        for n, ln in enumerate(lines):
            try:
                self._read_reply(max(0.0, deadline - time.monotonic()), repr(ln))
            except DeviceTimeout:
                raise DeviceTimeout(f"GRBL: {n} of {len(lines)} replies to "
                                    f"{' / '.join(lines)} within {timeout:.3g} s") from None

    def status(self) -> GrblStatus:
        """A ``?`` status report (asked again once: the query has no side effects)."""
        return self._ask_twice(self._status, drain_for=0.2)

    def _status(self) -> GrblStatus:
        inches = bool(self.settings.get(13))
        for _ in range(40):  # WCO comes at least every 30 reports
            self.link.write(b"?")
            line = self._status_line()
            try:
                status, self._wco = parse_status(line, self._wco, inches)
            except ProtocolError:
                if "WPos:" in line and "WCO:" not in line and self._wco is None:
                    continue  # a work position before the first offset: ask again
                raise
            self._last = status
            return status
        raise ProtocolError("GRBL: no work coordinate offset (WCO) in 40 status reports")

    def accessories(self) -> str:
        """The accessory state from the status reports (``A:`` letters: S spindle CW, C
        CCW, F flood, M mist; "" none): reports are asked for until one carries the
        override refresh that it comes with (at once after a change, else within 10)."""
        for _ in range(40):
            acc = self.status().accessories
            if acc is not None:
                return acc
        raise ProtocolError("GRBL: no accessory state (Ov/A) in 40 status reports")

    def _status_line(self) -> str:
        for received in self.link.lines(self.timeout, what="status report"):
            line = received.strip()
            if line.startswith("<"):
                return line
            if line.startswith("ALARM:"):
                raise DeviceAlarm(f"GRBL alarm: {_explained(line, ALARMS)}")
        raise AssertionError("unreachable: lines() ends by DeviceTimeout")

    def reset(self) -> list[str]:
        """Soft reset (``0x18``): wait for the welcome; returns the lines that followed."""
        self._last = None
        self._wco = None  # G92 is cleared, the startup lines may select another system
        self.link.write(b"\x18")
        for received in self.link.lines(max(2.0, self.timeout),
                                        what="welcome after a soft reset"):
            line = received.strip()
            if line.startswith("Grbl 1.1"):
                break
            if line.startswith("Grbl "):
                raise ProtocolError(f"not a GRBL 1.1 controller: {line!r}")
        rest = self.link.drain(0.03, 0.3).decode("ascii", "replace")
        return [s.strip() for s in rest.splitlines() if s.strip()]

    # ------------------------------------------------------------ stage

    def connect(self) -> None:
        self._quiet_link()
        self.reset()
        self.settings = {}
        for line in self.command("$$"):
            m = re.fullmatch(r"\$(\d+)=([-+]?[\d.]+)", line)
            if m:
                self.settings[int(m.group(1))] = float(m.group(2))
        if self.settings.get(13):
            log.info("GRBL: $13=1, the controller reports inches (converted)")
        if self.output == "laser" and not self.settings.get(32):
            raise HardwareError("GRBL: the shutter is the laser output but laser mode is off "
                                "($32=0); set $32=1 or use grbl_output = \"flood\"")
        if not self.is_closed():
            raise HardwareError("GRBL: the shutter output is still on after a reset")
        state = self.status().state
        if self.home_mode == "never":
            if state.startswith("Alarm"):
                raise DeviceAlarm("GRBL is in alarm and grbl_home is \"never\": reference "
                                  "the stage and unlock it ($X) by hand")
            log.warning("GRBL: not homing (grbl_home = \"never\"): the stage is taken as "
                        "referenced by hand, its positions as absolute")
        elif not self.settings.get(22):
            raise HardwareError("GRBL: homing is disabled ($22=0), so the stage position is "
                                "not referenced: enable homing ($22=1), or set [devices] "
                                "grbl_home = \"never\" if you reference the stage by hand")
        else:
            self.home()  # every job starts referenced (a power cycle loses the position)
        # whatever the startup lines ($N) or a previous program left: millimetres,
        # absolute; moves are in machine coordinates (G53), so no work offset applies
        self.command("G21 G90")
        self.connected = True

    def home(self) -> None:
        log.info("GRBL: homing")
        self.command("$H", timeout=self.home_timeout)
        state = self.status().state
        if not state.startswith("Idle"):
            raise DeviceAlarm(f"GRBL: not Idle after homing ({state})")

    def travel(self) -> dict[str, tuple[float, float]]:
        return {a: (-self.settings.get(130 + i, math.inf), 0.0)
                for i, a in enumerate(self.axes)}

    def _move_time(self, target: Mapping[str, float], here: tuple[float, ...]) -> float:
        worst = 0.0
        for i, a in enumerate(self.axes):
            d = abs(target[a] - here[i])
            v = self.settings.get(110 + i, 500.0) / 60.0
            acc = self.settings.get(120 + i, 10.0)
            t = d / v + v / acc if d >= v * v / acc else 2 * math.sqrt(d / acc)
            worst = max(worst, t)
        return worst

    def move_to(self, target: Mapping[str, float]) -> dict[str, float]:
        here = self._last.mpos if self._last is not None else self.status().mpos
        words = " ".join(f"{a.upper()}{target[a]:.4f}" for a in self.axes if a in target)
        self.command(f"G21 G90 G53 G0 {words}")
        self.command("G4 P0", timeout=2.0 * self._move_time(target, here) + self.timeout)
        st = self.status()
        if not st.state.startswith("Idle"):
            raise DeviceAlarm(f"GRBL: not Idle after a move ({st.state})")
        pos = dict(zip(self.axes, st.mpos, strict=False))
        # half a step, plus the report's rounding (3 decimals in mm, 4 in inches)
        rounding = 0.5e-4 * 25.4 if self.settings.get(13) else 0.5e-3
        if not int(self.settings.get(10, 1)) & 1:
            rounding *= 2  # WPos and WCO, each rounded
        tolerance = max(0.0015, 0.5 / min(self.settings.get(100, 250.0),
                                          self.settings.get(101, 250.0)) + rounding)
        for a in target:
            if abs(pos[a] - target[a]) > tolerance:
                raise DeviceAlarm(f"GRBL: stage at {a} = {pos[a]:.3f} mm, "
                                  f"not at the target {target[a]:.3f} mm")
        return pos

    def position(self) -> dict[str, float]:
        return dict(zip(self.axes, self.status().mpos, strict=False))

    def stop(self) -> None:
        """Feed hold, then soft reset (outputs off, planner cleared)."""
        self._ensure_link()
        self.link.write(b"!")
        self.reset()

    # ------------------------------------------------------------ shutter

    def quantum(self) -> float:
        return self.dwell_step

    def prepare(self, seconds: float) -> None:
        """Nothing to set up: the dwell is part of the exposure's own lines."""

    def dwell_lines(self, seconds: float) -> tuple[list[str], float]:
        """The ``G4`` lines that time ``seconds`` (whole dwell steps, rounded up, at most
        :data:`MAX_DWELL_STEPS` a line) and the time they give."""
        steps = max(1, math.ceil(seconds / self.dwell_step - 1e-6))
        out = []
        left = steps
        while left > 0:
            n = min(left, MAX_DWELL_STEPS)
            out.append(f"G4 P{n * self.dwell_step:.3f}")
            left -= n
        return out, steps * self.dwell_step

    def expose(self, seconds: float) -> float:
        """Output on, dwell, output off, sent as one block so the controller times it;
        then the output is confirmed off from the status report's accessory state."""
        dwells, dwell = self.dwell_lines(seconds)
        if self.output == "flood":
            lines = ["M8", *dwells, "M9"]
        else:
            lines = [f"G1 M3 S{self.power:g}", *dwells, "M5 G0"]
        self.commands(lines, timeout=dwell + 2 * self.timeout)
        if not self.is_closed():
            raise HardwareError("GRBL: the shutter output is still on after the exposure "
                                "(the status report's accessory state)")
        return dwell

    def is_closed(self) -> bool:
        """Whether the controller reports the shutter output off: ``F`` (flood) or
        ``S``/``C`` (laser) absent from the status report's accessory state ``A:``."""
        acc = self.accessories()
        return "F" not in acc if self.output == "flood" else not ({"S", "C"} & set(acc))

    def close_shutter(self) -> None:
        """Soft reset (kills the output at once, even mid-dwell), then confirm it off from
        the accessory state; reconnects once if the port was lost."""
        self._close_shutter_with(self._reset_closed)

    def _reset_closed(self) -> None:
        self.link.drain(0.01, 0.2)
        self.reset()
        if not self.is_closed():
            raise HardwareError("GRBL: the shutter output is still on after a reset")


def _explained(line: str, meanings: Mapping[int, str]) -> str:
    """An ``error:N`` or ``ALARM:N`` line with the meaning of its code."""
    kind = "error" if line.startswith("error:") else "alarm"
    try:
        code = int(line.split(":", 1)[1])
    except (IndexError, ValueError):
        code = -1
    return f"{line} ({meanings.get(code, f'see the GRBL {kind} codes')})"
