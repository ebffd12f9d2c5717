"""A serial line to one controller: framing, timeouts and reconnection over pyserial.

Drivers speak their protocol through :class:`SerialLink`: ``write`` bytes, read up to a
terminator within a deadline, drain stale input. Port faults (the device unplugged,
the pty gone) raise :class:`DeviceDisconnected`; :meth:`SerialLink.reconnect` reopens
the same path, retrying for a while (a USB adapter, or a simulator, may take a moment
to come back). :class:`SerialDevice` is the base of the drivers: what they do alike
with their link, so that each holds only its device's command set.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import stat
import termios
import time
from collections.abc import Callable, Iterator
from typing import TypeVar

import serial

from holostream.errors import ParameterError
from holostream.hw.devices import (
    DeviceAlarm,
    DeviceDisconnected,
    DeviceReplyError,
    DeviceTimeout,
    HardwareError,
    ProtocolError,
    unprefixed,
)

log = logging.getLogger("holostream.hw")
T = TypeVar("T")

PORT_ERRORS = (serial.SerialException, OSError, termios.error, TypeError, ValueError)
"""What a failing port raises through pyserial: ``SerialException``, ``OSError`` and
also ``termios.error`` (``tcdrain``/``tcsetattr`` on a vanished tty), and ``TypeError`` /
``ValueError`` from a port object closed underneath. Every one is a lost device."""


class SerialLink:
    """One serial port; ``name`` is the controller's name for messages."""

    def __init__(self, port: str, name: str, *, baudrate: int = 115200,
                 xonxoff: bool = False, reconnect_for: float = 3.0) -> None:
        self.port, self.name = port, name
        self.baudrate, self.xonxoff = baudrate, xonxoff
        self.reconnect_for = reconnect_for
        self._serial: serial.Serial | None = None
        self._buffer = bytearray()
        self.was_opened = False
        """Whether the port was ever opened (a device never reached was never driven)."""

    # ------------------------------------------------------------ open / close

    @property
    def is_open(self) -> bool:
        return self._serial is not None

    def open(self) -> None:
        """Open the port (exclusively: no other program may drive the device meanwhile)."""
        try:
            self._serial = serial.Serial(self.port, self.baudrate, timeout=0,
                                         write_timeout=2.0, xonxoff=self.xonxoff,
                                         exclusive=True)
        except PORT_ERRORS as exc:
            self._serial = None
            if "exclusively lock" in str(exc):
                raise PortInUse(f"{self.name}: serial port {self.port} is held by another "
                                f"program (pid {port_holder(self.port) or 'unknown'}), "
                                "e.g. another job on this printer") from None
            raise DeviceDisconnected(f"{self.name}: cannot open serial port {self.port}: "
                                     f"{exc}") from None
        self._buffer.clear()
        self.was_opened = True

    def check(self) -> None:
        """Refuse at once (:class:`~holostream.errors.ParameterError`) a port path that
        does not exist or is not a terminal device."""
        check_port(self.port, self.name)

    def close(self) -> None:
        if self._serial is not None:
            with contextlib.suppress(*PORT_ERRORS):
                self._serial.close()
        self._serial = None
        self._buffer.clear()

    def reconnect(self) -> None:
        """Close and reopen the port, retrying for ``reconnect_for`` seconds."""
        self.close()
        deadline = time.monotonic() + self.reconnect_for
        while True:
            try:
                self.open()
                log.debug("%s: reconnected to %s", self.name, self.port)
                return
            except DeviceDisconnected:
                if time.monotonic() >= deadline:
                    raise DeviceDisconnected(
                        f"{self.name}: lost the serial port {self.port} and could not reopen "
                        f"it within {self.reconnect_for:g} s") from None
                time.sleep(0.05)

    # ------------------------------------------------------------ I/O

    def _port(self) -> serial.Serial:
        if self._serial is None:
            raise DeviceDisconnected(f"{self.name}: serial port {self.port} is not open")
        return self._serial

    def _lost(self, exc: BaseException) -> DeviceDisconnected:
        self.close()
        what = f"{type(exc).__name__}: {exc}" if isinstance(exc, termios.error) else str(exc)
        return DeviceDisconnected(f"{self.name}: serial port {self.port} failed ({what})")

    def write(self, data: bytes) -> None:
        port = self._port()
        try:
            port.write(data)
            port.flush()
        except PORT_ERRORS as exc:
            raise self._lost(exc) from None

    def _fill(self, wait: float) -> None:
        port = self._port()
        try:
            ready, _, _ = select.select([port.fileno()], [], [], max(0.0, wait))
            if not ready:
                return
            chunk = port.read(max(1, port.in_waiting))
        except PORT_ERRORS as exc:
            raise self._lost(exc) from None
        self._buffer.extend(chunk)

    def read_until(self, terminators: tuple[bytes, ...], timeout: float,
                   what: str = "reply") -> bytes:
        """Bytes up to and including the first terminator, within ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while True:
            cut = _first(self._buffer, terminators)
            if cut is not None:
                out = bytes(self._buffer[:cut])
                del self._buffer[:cut]
                return out
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                pending = bytes(self._buffer)
                raise DeviceTimeout(f"{self.name}: no {what} within {timeout:.3g} s"
                                    + (f" (partial: {pending[-40:]!r})" if pending else ""))
            self._fill(min(remaining, 0.05))

    def read_line(self, timeout: float, what: str = "reply") -> str:
        """One line (``\\n``-terminated; ``\\r`` stripped), decoded as ASCII."""
        return _line(self.read_until((b"\n",), timeout, what))

    def replies(self, timeout: float, what: str = "reply",
                terminators: tuple[bytes, ...] = (b"\n",)) -> Iterator[bytes]:
        """Replies as :meth:`read_until` reads them, until ``timeout`` s after the first
        is asked for: a loop over them ends with ``break`` or :class:`DeviceTimeout`."""
        deadline = time.monotonic() + timeout
        while True:
            yield self.read_until(terminators, max(0.0, deadline - time.monotonic()), what)

    def lines(self, timeout: float, what: str = "reply") -> Iterator[str]:
        """Lines as :meth:`read_line` reads them, until ``timeout`` s (as :meth:`replies`)."""
        for raw in self.replies(timeout, what):
            yield _line(raw)

    def drain(self, quiet: float = 0.05, limit: float = 1.0) -> bytes:
        """Discard input until the line has been quiet for ``quiet`` s (at most ``limit``)."""
        got = bytearray(self._buffer)
        self._buffer.clear()
        end = time.monotonic() + limit
        last = time.monotonic()
        while time.monotonic() < end:
            before = len(self._buffer)
            self._fill(min(quiet, 0.02))
            if len(self._buffer) > before:
                got.extend(self._buffer)
                self._buffer.clear()
                last = time.monotonic()
            elif time.monotonic() - last >= quiet:
                break
        return bytes(got)


class SerialDevice:
    """A controller behind one :class:`SerialLink`; subclasses hold its command set.

    What the drivers share: opening the port (checked first), starting a connect from a
    quiet line, reopening a lost port, asking a query once more after a bad or missing
    reply (a query has no side effect), and closing a shutter across one reconnect.
    """

    device = "device"
    """The controller's name at the head of messages (``GRBL``, ``SC10``, ``SMC100``)."""

    def __init__(self, link: SerialLink, *, timeout: float = 1.0) -> None:
        self.link = link
        self.timeout = timeout

    def open(self) -> None:
        """Open the port (checked first: a missing path or a non-tty fails at once)."""
        if not self.link.is_open:
            self.link.check()
            self.link.open()

    def close(self) -> None:
        """Release the port."""
        self.link.close()

    def _quiet_link(self) -> None:
        """Open the port if it is not, and discard what the device said before."""
        if not self.link.is_open:
            self.link.open()
        self.link.drain(0.02, 0.5)

    def _ensure_link(self) -> None:
        """Reopen the port if it was lost."""
        if not self.link.is_open:
            self.link.reconnect()

    def _ask_twice(self, ask: Callable[[], T], drain_for: float = 0.3) -> T:
        """``ask()``; after a timeout or a bad reply, stale input is drained (for at most
        ``drain_for`` s) and it is asked once more. For queries only."""
        try:
            return ask()
        except (DeviceTimeout, ProtocolError) as exc:
            log.debug("%s: %s; asking again", self.device, unprefixed(exc, self.device))
            self.link.drain(0.02, drain_for)
        return ask()

    def _close_shutter_with(self, close: Callable[[], None]) -> None:
        """Run ``close`` (close the shutter now and confirm it) on a live port; after a
        port or reply fault, reconnect and run it once more, then give up with a
        :class:`HardwareError`."""
        for attempt in (0, 1):
            try:
                self._ensure_link()
                close()
                return
            except (DeviceDisconnected, DeviceTimeout, ProtocolError, DeviceAlarm,
                    DeviceReplyError) as exc:
                if attempt:
                    raise HardwareError(f"{self.device}: could not confirm the shutter "
                                        f"closed: {unprefixed(exc, self.device)}") from exc
                log.debug("%s: %s; reconnecting to close the shutter", self.device,
                            unprefixed(exc, self.device))
                self.link.close()


class PortInUse(DeviceDisconnected):
    """The port is open (exclusively) by another program: bad input, exit 2, as the
    docs say; nothing was sent to the device."""

    exit_code = 2


def port_holder(port: str) -> int | None:
    """The pid holding the exclusive ``flock`` pyserial takes on ``port``, if known
    (by its inode in ``/proc/locks``: the port is not opened, which could reset the
    controller behind a USB adapter)."""
    from holostream.hw.journal import lock_holder_of

    try:
        return lock_holder_of(os.stat(port))
    except OSError:
        return None


def garbled(text: str) -> bool:
    """Whether decoded text holds bytes that were not ASCII (noise on the line)."""
    return "\ufffd" in text


def check_port(port: str, name: str) -> None:
    """Raise :class:`~holostream.errors.ParameterError` unless ``port`` exists and is a
    character device (a tty): a wrong ``--port`` fails in one line, not after retries."""
    try:
        mode = os.stat(port).st_mode
    except FileNotFoundError:
        raise ParameterError(f"{name}: serial port {port} does not exist (is the device "
                             "plugged in, or the simulator running?)") from None
    except OSError as exc:
        raise ParameterError(f"{name}: serial port {port}: {exc.strerror}") from None
    if not stat.S_ISCHR(mode):
        raise ParameterError(f"{name}: {port} is not a serial port (not a tty)")
    # not opened here: opening a USB adapter's port may reset the controller behind it


def _line(raw: bytes) -> str:
    return raw.decode("ascii", errors="replace").strip("\r\n")


def _first(buffer: bytearray, terminators: tuple[bytes, ...]) -> int | None:
    best = None
    for t in terminators:
        i = buffer.find(t)
        if i >= 0 and (best is None or i + len(t) < best):
            best = i + len(t)
    return best
