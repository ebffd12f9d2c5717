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

``ens`` is a toggle, so closing must never be blind: just after the controller's own
timer has ended an opening, a toggle opens the shutter again.
:meth:`SC10Shutter.close_shutter` re-reads the state right before a toggle, sends it
only when it reaches the controller before the running opening's timer could end (the
opening's end is known to within the ``ens`` round trip, :class:`Shot`; the line's round
trips are measured), otherwise lets the timer end the opening, and confirms it closed.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

from holostream.hw.devices import (
    DeviceAlarm,
    DeviceReplyError,
    HardwareError,
    ProtocolError,
)
from holostream.hw.serialport import SerialDevice, SerialLink, garbled

log = logging.getLogger("holostream.hw")
ERRORS = ("CMD_NOT_DEFINED", "CMD_ARG_INVALID")


MARGIN = 0.005
"""Seconds added to every timing bound (the controller's own 1 ms resolution, jitter)."""


@dataclass
class Shot:
    """A timed opening the controller is running: it ends between ``earliest`` (the
    ``ens`` was sent then, plus the opening time) and ``latest`` (its echo came back)."""

    earliest: float
    latest: float


class SC10Shutter(SerialDevice):
    """An SC10 in single mode, internal trigger."""

    device = "SC10"

    def __init__(self, link: SerialLink, *, timeout: float = 1.0) -> None:
        super().__init__(link, timeout=timeout)
        self._open_ms: int | None = None
        self._armed: int | None = None
        self.shot: Shot | None = None
        self._trips: list[float] = []

    @property
    def round_trip(self) -> float:
        """The longest of the recent command round trips (s): how late a command sent
        now may reach the controller, and its answer come back."""
        return max(self._trips, default=0.05)

    # ------------------------------------------------------------ framing

    def transact(self, command: str, timeout: float | None = None) -> str | None:
        """Send a command; return its value line (queries) or ``None``."""
        sent = time.monotonic()
        self.link.write(command.encode("ascii") + b"\r")
        wait = self.timeout if timeout is None else timeout
        for raw in self.link.replies(wait, what=f"reply to {command!r}", terminators=(b">",)):
            text = raw.decode("ascii", errors="replace")[:-1]
            parts = [p.strip() for p in text.replace("\n", "\r").split("\r")]
            parts = [p for p in parts if p]
            if command not in parts:
                if any(garbled(p) for p in parts) or not parts:
                    raise ProtocolError(f"SC10: garbled reply {raw!r} to {command!r}")
                log.debug("SC10: skipping stale output %r", raw)
                continue
            self._trips = [*self._trips[-7:], time.monotonic() - sent]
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
        if self.query("ens?") != "0" or self.query("closed?") != "1":
            raise HardwareError("SC10: not idle and closed before the exposure")
        self._armed = ms

    def expose(self, seconds: float) -> float:
        """Trigger one timed opening (after :meth:`prepare`, or preparing first), check
        it opened (when a query can reach the controller before its timer ends: an
        opening shorter than a round trip cannot be seen), wait until the controller's
        timer has closed it, and confirm it closed on time."""
        ms = max(1, int(round(seconds * 1000)))
        if self._armed != ms:
            self.prepare(seconds)
        shot = self.trigger(ms)
        length = ms / 1000.0
        last = self._trips[-1] if self._trips else self.round_trip
        if shot.earliest - time.monotonic() <= last + MARGIN:
            log.debug("SC10: a %d ms opening is too short to see open (round trip %.1f ms)",
                      ms, last * 1000)
        elif self.query("closed?") == "1" and time.monotonic() < shot.earliest:
            raise HardwareError("SC10: the shutter did not open (closed? = 1 during the "
                                "exposure)")
        time.sleep(max(0.0, shot.latest - time.monotonic()))
        deadline = shot.latest + max(3 * self.round_trip, 0.02) + MARGIN
        while not (self.query("closed?") == "1" and self.query("ens?") == "0"):
            if time.monotonic() > deadline:
                raise HardwareError(f"SC10: the shutter did not close at the end of the "
                                    f"{ms} ms exposure")
            time.sleep(0.001)
        self.shot = None
        if self.query("interlock?") != "0":
            raise DeviceAlarm("SC10: the interlock tripped during the exposure "
                              "(it may be incomplete)")
        return length

    def trigger(self, ms: int) -> Shot:
        """Send the ``ens`` that starts a timed opening of ``ms`` (set up by
        :meth:`prepare`); the opening's end is known within the command's round trip."""
        self._armed = None
        length = ms / 1000.0
        sent = time.monotonic()
        # from here on the shutter may be open; if the echo never comes, the opening
        # may have started any time until the reply's timeout
        self.shot = Shot(sent + length, sent + length + self.timeout)
        self.transact("ens")
        self.shot = Shot(sent + length, time.monotonic() + length)
        return self.shot

    def is_closed(self) -> bool:
        return self.query("closed?") == "1"

    def close_shutter(self) -> None:
        """Close now, in a way that cannot re-open it (``ens`` toggles): the state is read
        again right before a toggle; a toggle is only sent if it reaches the controller
        before its own timer could end the opening (else the timer ends it); the
        shutter is confirmed closed afterwards. Reconnects once if the port was lost."""
        self._armed = None
        self._close_shutter_with(self._disable_until_closed)

    def _timer_ends_first(self) -> bool:
        """Whether the running opening's timer may end before a toggle sent now arrives."""
        return self.shot is not None and (
            time.monotonic() + self.round_trip + MARGIN >= self.shot.earliest)

    def _disable_until_closed(self) -> None:
        deadline = time.monotonic() + 2 * self.timeout
        if self.shot is not None:
            deadline = max(deadline, self.shot.latest + 2 * self.timeout)
        while True:
            if self._timer_ends_first():
                assert self.shot is not None
                time.sleep(max(0.0, self.shot.latest + MARGIN - time.monotonic()))
                self.shot = None  # ended by the controller's own timer
            closed, enabled = self.query("closed?"), self.query("ens?")
            if closed == "1" and enabled == "0":
                self.shot = None
                return
            if enabled == "1" and self.query("ens?") == "1" and not self._timer_ends_first():
                self.transact("ens")  # re-checked just now, and ahead of the timer
                self.shot = None
            if time.monotonic() > deadline:
                raise HardwareError("SC10: the shutter does not close")
            time.sleep(0.002)
