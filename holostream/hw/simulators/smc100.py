"""Newport SMC100-style single-axis stage controllers on one pty
(``python -m holostream.hw.simulators.smc100 --addresses 1,2``).

Several controllers share the line (the SMC100's internal RS-485 link behind the first
one's RS-232 port); each answers to its address. Commands are ``xxAA[nn]`` followed by
CR LF, ``xx`` the controller address (1–31), ``AA`` the two-letter command (case
ignored); only queries answer, with ``xxAA`` followed by the value and CR LF.
Implemented: ``OR`` home search (NOT REFERENCED → HOMING → READY), ``PA`` / ``PR``
absolute / relative move (READY → MOVING → READY), ``PA?``, ``TP`` position, ``TS``
(4 hex digits of positioner errors + 2 of state: 0A…11 NOT REFERENCED, 14
CONFIGURATION, 1E HOMING, 28 MOVING, 32–35 READY, 3C–3E DISABLE), ``TE`` last
command error (``@`` none, ``A`` unknown command, ``C`` parameter out of range, ``G``
displacement out of limits, ``H`` not allowed in NOT REFERENCED, ``K`` not allowed in
READY, ``M`` not allowed in MOVING, …; reading clears it), ``TB`` error string, ``ST``
stop, ``RS`` reset, ``MM`` enter/leave DISABLE, ``SL``/``SR`` software limits, ``VA``
velocity, ``AC`` acceleration, ``VE`` version, ``ID`` stage identifier.

Fault ``error:L`` sets command error ``L`` (default ``V``) instead of executing;
``alarm`` makes the next move stop half-way with a following error (DISABLE from
MOVING). Log events: ``move``, ``stop``, ``home``, ``state``.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass

from holostream.hw.simulators.base import (
    Context,
    EventLog,
    Fault,
    Move,
    PtyServer,
    common_arguments,
    floats,
    serve,
)

ERRORS = {"@": "No error", "A": "Unknown message code or floating point controller address",
          "B": "Controller address not correct", "C": "Parameter missing or out of range",
          "D": "Command not allowed", "E": "Home sequence already started",
          "G": "Displacement out of limits",
          "H": "Command not allowed in NOT REFERENCED state",
          "I": "Command not allowed in CONFIGURATION state",
          "J": "Command not allowed in DISABLE state",
          "K": "Command not allowed in READY state",
          "L": "Command not allowed in HOMING state",
          "M": "Command not allowed in MOVING state",
          "N": "Current position out of software limit", "S": "Communication Time Out",
          "U": "Error during EEPROM access", "V": "Error during command execution"}
FOLLOWING_ERROR = 0x0020


def _number(value: float) -> str:
    text = f"{value:.6f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


@dataclass
class Controller:
    """One SMC100 and its stage."""

    address: int
    low: float
    high: float
    velocity: float
    accel: float
    state: str = "0A"
    position: float = 0.0
    target: float = 0.0
    error: str = "@"
    faults: int = 0
    move: Move | None = None
    fail_next_move: bool = False
    token: int = 0


class SMC100Sim(PtyServer):
    terminators = b"\n"

    def __init__(self, link: str, log: EventLog, faults: Sequence[Fault], *,
                 addresses: Sequence[int], travel: tuple[float, float], velocity: float,
                 accel: float, homing_time: float) -> None:
        super().__init__(link, log, faults)
        self.homing_time = homing_time
        self.units = {a: Controller(a, travel[0], travel[1], velocity, accel)
                      for a in addresses}

    def accept_line(self, line: str) -> bool:
        return line.endswith("\r")  # CR LF required

    # ------------------------------------------------------------ state

    def set_state(self, c: Controller, state: str) -> None:
        if state != c.state:
            c.state = state
            self.log("state", address=c.address, state=state)

    def where(self, c: Controller) -> float:
        if c.move is not None and c.move.start <= self.clock() < c.move.end:
            return c.move.position(self.clock())[0]
        return c.position

    def start_move(self, c: Controller, target: float) -> None:
        now = self.clock()
        move = Move(now, (c.position,), (target,), (c.velocity,), (c.accel,))
        c.target = target
        c.token += 1
        token = c.token
        c.move = move
        self.set_state(c, "28")
        self.log("move", address=c.address, **{"from": c.position}, to=target, t0=move.start,
                 t1=move.end)
        if c.fail_next_move:
            c.fail_next_move = False
            half = now + move.duration / 2

            def fail() -> None:
                if c.token != token:
                    return
                c.position = self.where(c)
                c.move = None
                c.faults |= FOLLOWING_ERROR
                self.log("stop", address=c.address, pos=c.position, reason="following error")
                self.set_state(c, "3D")
            self.at(half, fail)
            return

        def arrive() -> None:
            if c.token != token:
                return
            c.position = target
            c.move = None
            self.set_state(c, "33")
        self.at(move.end, arrive)

    def stop(self, c: Controller) -> None:
        if c.state == "28":
            c.position = self.where(c)
            c.move = None
            c.token += 1
            self.log("stop", address=c.address, pos=c.position, reason="ST")
            self.set_state(c, "33")
        elif c.state == "1E":
            c.token += 1
            self.log("stop", address=c.address, pos=c.position, reason="ST")
            self.set_state(c, "0B")

    # ------------------------------------------------------------ protocol

    def execute(self, line: str, ctx: Context) -> None:
        m = re.fullmatch(r"(\d{1,2})([A-Za-z]{2})(.*)", line)
        if not m:
            return
        c = self.units.get(int(m.group(1)))
        if c is None:
            return  # nobody on the bus has that address
        cmd, arg = m.group(2).upper(), m.group(3).strip()
        prefix = f"{c.address}{cmd}"

        def reply(value: str) -> None:
            self.send(f"{prefix}{value}\r\n", ctx)

        def number() -> float | None:
            try:
                return float(arg)
            except ValueError:
                c.error = "C"
                return None

        if cmd == "TS":
            reply(f"{c.faults:04X}{c.state}")
        elif cmd == "TE":
            reply(c.error)
            c.error = "@"
        elif cmd == "TB":
            reply(f"{c.error} {ERRORS.get(c.error, '')}")
        elif cmd == "TP":
            reply(_number(self.where(c)))
        elif cmd == "VE":
            reply(" SMC_CC - v. 2.0.0 (holostream simulator)")
        elif cmd == "ID" and arg == "?":
            reply("ILS250CC_SIM")
        elif cmd in ("SL", "SR", "VA", "AC") and arg == "?":
            reply(_number({"SL": c.low, "SR": c.high, "VA": c.velocity,
                           "AC": c.accel}[cmd]))
        elif cmd in ("SL", "SR", "VA", "AC"):
            v = number()
            if v is not None:
                setattr(c, {"SL": "low", "SR": "high", "VA": "velocity", "AC": "accel"}[cmd], v)
        elif cmd == "PA" and arg == "?":
            reply(_number(c.target))
        elif cmd in ("PA", "PR"):
            v = number()
            if v is None:
                return
            target = v if cmd == "PA" else c.target + v
            if c.state.startswith("0") or c.state == "10" or c.state == "11":
                c.error = "H"
            elif c.state == "1E":
                c.error = "L"
            elif c.state == "28":
                c.error = "M"
            elif c.state in ("3C", "3D", "3E"):
                c.error = "J"
            elif not c.low - 1e-9 <= target <= c.high + 1e-9:
                c.error = "G"
            else:
                self.start_move(c, target)
        elif cmd == "OR":
            if c.state in ("0A", "0B", "0C", "0D", "0E", "0F", "10", "11"):
                c.token += 1
                token = c.token
                self.set_state(c, "1E")

                def homed() -> None:
                    if c.token != token:
                        return
                    c.position = c.target = 0.0
                    self.log("home", address=c.address, pos=0.0)
                    self.set_state(c, "32")
                self.at(self.clock() + self.homing_time, homed)
            elif c.state == "1E":
                c.error = "E"
            else:
                c.error = {"28": "M", "3C": "J", "3D": "J", "3E": "J"}.get(c.state, "K")
        elif cmd == "ST":
            self.stop(c)
        elif cmd == "RS":
            self.stop(c)
            c.faults = 0
            c.error = "@"
            self.set_state(c, "0A")
        elif cmd == "MM":
            if arg == "0" and c.state in ("32", "33", "34", "35"):
                self.set_state(c, "3C")
            elif arg == "1" and c.state in ("3C", "3D", "3E"):
                c.faults = 0
                self.set_state(c, "34")
            elif arg == "?":
                reply(c.state)
            else:
                c.error = "D"
        else:
            c.error = "A"

    def reject(self, line: str, code: str | None) -> None:
        m = re.match(r"(\d{1,2})", line)
        c = self.units.get(int(m.group(1))) if m else None
        if c is not None:
            c.error = code or "V"

    def alarm(self, code: str | None) -> bool:
        for c in self.units.values():
            c.fail_next_move = True
        return False


def main(argv: Sequence[str] | None = None) -> int:
    parser = common_arguments(__doc__.splitlines()[0])
    parser.add_argument("--addresses", default="1", help="controller addresses, e.g. 1,2")
    parser.add_argument("--travel", default="-125,125", help="software limits SL,SR (mm)")
    parser.add_argument("--velocity", type=float, default=20.0, help="mm/s")
    parser.add_argument("--accel", type=float, default=80.0, help="mm/s²")
    parser.add_argument("--homing-time", type=float, default=1.0, help="seconds an OR takes")

    def make(args, log, faults):
        lo, hi = floats(args.travel)
        return SMC100Sim(args.pty_link, log, faults,
                         addresses=[int(a) for a in args.addresses.split(",")],
                         travel=(lo, hi), velocity=args.velocity, accel=args.accel,
                         homing_time=args.homing_time)
    return serve(make, parser, argv)


if __name__ == "__main__":
    sys.exit(main())
