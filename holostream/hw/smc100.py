"""Driver for Newport SMC100-style single-axis controllers, one per stage axis.

Framing (SMC100 user's manual, command set): ``xxAA[nn]`` + CR LF, ``xx`` the controller
address (1–31, several controllers chained behind one RS-232 port), ``AA`` a two-letter
command; only queries answer, echoing ``xxAA`` before the value. Errors are not
replied: every command is followed by ``TE`` (``@`` = no error). 57600 baud, XON/XOFF.

Commands used: ``VE`` (identify), ``SL?`` / ``SR?`` (software travel limits), ``TS``
(positioner error bits + state), ``OR`` (home search, from NOT REFERENCED), ``MM1``
(leave DISABLE), ``PA<mm>`` (absolute move), ``TP`` (position), ``TE`` (last command
error), ``ST`` (stop). States: 0A–11 NOT REFERENCED, 14 CONFIGURATION, 1E/1F HOMING,
28 MOVING, 32–35 READY, 3C–3E DISABLE.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping

from holostream.hw.devices import (
    DeviceAlarm,
    DeviceReplyError,
    DeviceTimeout,
    HardwareError,
    ProtocolError,
)
from holostream.hw.serialport import SerialDevice, SerialLink, garbled

log = logging.getLogger("holostream.hw")

ERRORS = {"A": "unknown message code or floating point controller address",
          "B": "controller address not correct", "C": "parameter missing or out of range",
          "D": "command not allowed", "E": "home sequence already started",
          "G": "displacement out of limits", "H": "not allowed in NOT REFERENCED state",
          "I": "not allowed in CONFIGURATION state", "J": "not allowed in DISABLE state",
          "K": "not allowed in READY state", "L": "not allowed in HOMING state",
          "M": "not allowed in MOVING state", "N": "current position out of software limit",
          "S": "communication time out", "U": "error during EEPROM access",
          "V": "error during command execution", "W": "not allowed for PP version",
          "X": "not allowed for CC version"}
FAULT_BITS = {0x0200: "80 W output power exceeded", 0x0100: "DC voltage too low",
              0x0080: "wrong ESP stage", 0x0040: "homing time out",
              0x0020: "following error", 0x0010: "short circuit detection",
              0x0008: "RMS current limit", 0x0004: "peak current limit",
              0x0002: "positive end of run", 0x0001: "negative end of run"}
READY = ("32", "33", "34", "35")
NOT_REFERENCED = ("0A", "0B", "0C", "0D", "0E", "0F", "10", "11")
DISABLE = ("3C", "3D", "3E")


def describe_faults(bits: int) -> str:
    return ", ".join(text for bit, text in FAULT_BITS.items() if bits & bit) or "none"


class SMC100Stage(SerialDevice):
    """Axes on SMC100 controllers at ``addresses`` (e.g. ``{"x": 1, "y": 2}``)."""

    device = "SMC100"

    def __init__(self, link: SerialLink, addresses: Mapping[str, int], *, home: bool = True,
                 timeout: float = 1.0, home_timeout: float = 120.0,
                 move_timeout: float = 60.0) -> None:
        super().__init__(link, timeout=timeout)
        self.addresses = dict(addresses)
        self.axes = tuple(self.addresses)
        self.home_enabled = home
        self.home_timeout, self.move_timeout = home_timeout, move_timeout
        self.limits: dict[str, tuple[float, float]] = {}

    # ------------------------------------------------------------ framing

    def send(self, address: int, command: str) -> None:
        self.link.write(f"{address}{command}\r\n".encode("ascii"))

    def query(self, address: int, command: str, arg: str = "", retry: bool = True) -> str:
        """``xxAA…`` → the value after the echoed ``xxAA`` (asked again once unless
        ``retry`` is off: ``TE`` clears the error it reports, so it is never asked twice)."""
        prefix = f"{address}{command}".upper()

        def ask() -> str:
            self.send(address, command + arg)
            for line in self.link.lines(self.timeout, what=f"reply to {address}{command}{arg}"):
                if garbled(line):
                    raise ProtocolError(f"SMC100: garbled reply {line!r}")
                if line.upper().startswith(prefix):
                    return line[len(prefix):].strip()
                log.debug("SMC100: skipping stale reply %r", line)
            raise AssertionError("unreachable: lines() ends by DeviceTimeout")
        return self._ask_twice(ask) if retry else ask()

    def check(self, address: int, what: str) -> None:
        """Read the last command error (``TE``); raise unless it is ``@``."""
        code = self.query(address, "TE", retry=False)
        if code != "@":
            raise DeviceReplyError(f"SMC100 #{address} refused {what}: error {code} "
                                   f"({ERRORS.get(code, 'unknown error')})")

    def state(self, address: int) -> tuple[int, str]:
        value = self.query(address, "TS")
        if len(value) != 6:
            raise ProtocolError(f"SMC100 #{address}: bad TS reply {value!r}")
        try:
            return int(value[:4], 16), value[4:].upper()
        except ValueError:
            raise ProtocolError(f"SMC100 #{address}: bad TS reply {value!r}") from None

    # ------------------------------------------------------------ stage

    def connect(self) -> None:
        self._quiet_link()
        for axis, a in self.addresses.items():
            version = self.query(a, "VE")
            if "SMC" not in version.upper():
                raise ProtocolError(f"SMC100 #{a}: not an SMC100 ({version!r})")
            try:
                self.limits[axis] = (float(self.query(a, "SL", "?")),
                                     float(self.query(a, "SR", "?")))
            except ValueError:
                raise ProtocolError(f"SMC100 #{a}: bad software limits") from None
            faults, state = self.state(a)
            if state in DISABLE:
                self.send(a, "MM1")
                self.check(a, "MM1 (leave DISABLE)")
                faults, state = self.state(a)
            if state in NOT_REFERENCED:
                if not self.home_enabled:
                    raise DeviceAlarm(f"SMC100 #{a} ({axis}) is not referenced and "
                                      "smc100_home is off")
                log.info("SMC100 #%d: home search", a)
                self.send(a, "OR")
                self.check(a, "OR (home search)")
        self._wait_ready("homing", self.home_timeout)

    def _wait_ready(self, what: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        pending = dict(self.addresses)
        while pending:
            for axis, a in list(pending.items()):
                faults, state = self.state(a)
                if state in READY:
                    del pending[axis]
                elif state in DISABLE or state in NOT_REFERENCED and what != "homing":
                    raise DeviceAlarm(f"SMC100 #{a} ({axis}) stopped during {what}: state "
                                      f"{state}, faults: {describe_faults(faults)}")
            if pending and time.monotonic() > deadline:
                raise DeviceTimeout(f"SMC100: {', '.join(pending)} not READY within "
                                    f"{timeout:g} s of {what}")
            if pending:
                time.sleep(0.003)

    def travel(self) -> dict[str, tuple[float, float]]:
        return dict(self.limits)

    def move_to(self, target: Mapping[str, float]) -> dict[str, float]:
        for axis, value in target.items():
            a = self.addresses[axis]
            self.send(a, f"PA{value:.4f}")
            self.check(a, f"PA{value:.4f}")
        self._wait_ready("a move", self.move_timeout)
        pos = self.position()
        for axis, value in target.items():
            if abs(pos[axis] - value) > 0.001:
                raise DeviceAlarm(f"SMC100: {axis} at {pos[axis]:.4f} mm, not at the target "
                                  f"{value:.4f} mm")
        return pos

    def position(self) -> dict[str, float]:
        out = {}
        for axis, a in self.addresses.items():
            value = self.query(a, "TP")
            try:
                out[axis] = float(value)
            except ValueError:
                raise ProtocolError(f"SMC100 #{a}: bad position {value!r}") from None
        return out

    def stop(self) -> None:
        self._ensure_link()
        errors = []
        for a in self.addresses.values():
            try:
                self.send(a, "ST")
            except HardwareError as exc:
                errors.append(str(exc))
        if errors:
            raise HardwareError("; ".join(errors))
