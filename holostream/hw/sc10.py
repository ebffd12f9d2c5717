"""Driver for a Thorlabs SC10-style shutter controller.

Framing (SC10 manual, "Keywords (Commands and Queries)"): lower-case commands ending in
CR; the unit echoes the command (CR), answers queries with a value (CR) and ends with
the prompt ``>``; a bad keyword or argument answers ``CMD_NOT_DEFINED`` /
``CMD_ARG_INVALID``. The echo lets the driver match each answer to its command and
skip stale output after a timeout.

Commands used: ``id?`` (identify), ``interlock?``, ``mode=3`` (single: one timed
opening per trigger) and ``mode?``, ``trig=0`` (internal trigger), ``open=<ms>`` /
``open?`` (exposure time), ``ens`` (toggle enable: in single mode it starts the timed
opening, and during one it closes at once), ``ens?``, ``closed?``. The controller
times the exposure (1 ms resolution, 1..999999 ms). :meth:`SC10Shutter.prepare` sets
the time up and checks the unit is idle; :meth:`SC10Shutter.expose` then only sends
the trigger, so a fault in the set-up is known to have exposed nothing.
"""

from __future__ import annotations

import logging
import time

from holostream.hw.devices import (
    DeviceAlarm,
    DeviceReplyError,
    DeviceTimeout,
    HardwareError,
    ProtocolError,
)
from holostream.hw.serialport import SerialDevice, SerialLink, garbled

log = logging.getLogger("holostream.hw")
ERRORS = ("CMD_NOT_DEFINED", "CMD_ARG_INVALID")


class SC10Shutter(SerialDevice):
    """An SC10 in single mode, internal trigger."""

    device = "SC10"

    def __init__(self, link: SerialLink, *, timeout: float = 1.0) -> None:
        super().__init__(link, timeout=timeout)
        self._open_ms: int | None = None
        self._armed: int | None = None

    # ------------------------------------------------------------ framing

    def transact(self, command: str, timeout: float | None = None) -> str | None:
        """Send a command; return its value line (queries) or ``None``."""
        self.link.write(command.encode("ascii") + b"\r")
        wait = self.timeout if timeout is None else timeout
        for raw in self.link.replies(wait, what=f"reply to {command!r}", terminators=(b">",)):
            text = raw.decode("ascii", errors="replace")[:-1]
            parts = [p.strip() for p in text.replace("\n", "\r").split("\r")]
            parts = [p for p in parts if p]
            if command not in parts:
                if any(garbled(p) for p in parts) or not parts:
                    raise ProtocolError(f"SC10: garbled reply {raw!r} to {command!r}")
                log.warning("SC10: skipping stale output %r", raw)
                continue
            values = parts[parts.index(command) + 1:]
            if len(values) > 1 or any(garbled(v) for v in values):
                raise ProtocolError(f"SC10: unexpected reply {raw!r} to {command!r}")
            if values and values[0] in ERRORS:
                raise DeviceReplyError(f"SC10 refused {command!r}: {values[0]}")
            return values[0] if values else None
        raise AssertionError("unreachable: replies() ends by DeviceTimeout")

    def query(self, command: str) -> str:
        """A query (asked again once: it has no side effects)."""
        def ask() -> str:
            value = self.transact(command)
            if value is None:
                raise ProtocolError(f"SC10: no value in reply to {command!r}")
            return value
        return self._ask_twice(ask)

    # ------------------------------------------------------------ shutter

    def connect(self) -> None:
        self._quiet_link()
        ident = self.query("id?")
        if "SC10" not in ident.upper():
            raise ProtocolError(f"not an SC10 shutter controller: {ident!r}")
        if self.query("interlock?") != "0":
            raise DeviceAlarm("SC10: the interlock is tripped")
        self.close_shutter()
        if self.query("mode?") != "3":
            self.transact("mode=3")
        if self.query("trig?") != "0":
            self.transact("trig=0")
        self._open_ms = self._armed = None

    def quantum(self) -> float:
        return 0.001

    def prepare(self, seconds: float) -> None:
        """Set the opening time and check the unit is idle; the shutter stays closed (a
        fault here happens before any light reaches the plate)."""
        ms = max(1, int(round(seconds * 1000)))
        if ms > 999999:
            raise HardwareError(f"SC10: {seconds:g} s is longer than the longest opening "
                                "(999.999 s)")
        if self._open_ms != ms:
            self._armed = None
            self.transact(f"open={ms}")
            if self.query("open?") != str(ms):
                raise ProtocolError(f"SC10: open time not accepted ({ms} ms)")
            self._open_ms = ms
        if self.query("ens?") != "0":
            raise HardwareError("SC10: enabled before the exposure (not idle)")
        self._armed = ms

    def expose(self, seconds: float) -> float:
        """Trigger one timed opening (after :meth:`prepare`, or preparing first) and wait
        until the controller has closed again."""
        ms = max(1, int(round(seconds * 1000)))
        if self._armed != ms:
            self.prepare(seconds)
        self._armed = None
        self.transact("ens")
        start = time.monotonic()
        time.sleep(max(0.0, ms / 1000.0 - 0.002))
        deadline = start + ms / 1000.0 + self.timeout
        while True:
            if self.query("closed?") == "1" and self.query("ens?") == "0":
                break
            if time.monotonic() > deadline:
                raise DeviceTimeout(f"SC10: still open {self.timeout:g} s after a "
                                    f"{ms} ms exposure")
            time.sleep(0.001)
        if self.query("interlock?") != "0":
            raise DeviceAlarm("SC10: the interlock tripped during the exposure "
                              "(it may be incomplete)")
        return ms / 1000.0

    def is_closed(self) -> bool:
        return self.query("closed?") == "1"

    def close_shutter(self) -> None:
        """Close now (``ens`` during an opening closes it), reconnecting once if needed."""
        self._armed = None
        self._close_shutter_with(self._disable_until_closed)

    def _disable_until_closed(self) -> None:
        deadline = time.monotonic() + 2 * self.timeout
        while self.query("closed?") != "1" or self.query("ens?") != "0":
            if self.query("ens?") == "1":
                self.transact("ens")
            if time.monotonic() > deadline:
                raise HardwareError("SC10: the shutter does not close")
            time.sleep(0.002)
