"""The pty server every device simulator is built on.

A simulator is a process that owns the master side of a pseudo-terminal and publishes
the slave's path as a symlink (``--pty-link``), so drivers open a real serial port with
pyserial. One thread runs an event loop: bytes from the port, timers (motion ends,
dwell ends, shutter cycles) and faults. Physical events (moves, stops, shutter
openings and closings, state changes, injected faults) go to an append-only JSON-lines
log (``--log``), one object per line with ``t`` = ``time.monotonic()`` (the same clock
in every process of the machine) and ``event``. A simulator exits on SIGTERM or SIGINT,
and on its own when the process that started it dies (its parent pid changes).

Faults are requested with ``--fault KIND[:PARAM]@PATTERN[#N]``: on the ``N``-th
(default first) command line matching the regular expression ``PATTERN``:

- ``noreply``: the line is lost (not executed, no reply);
- ``delay:S``: the device stalls ``S`` s before executing the line (later lines wait);
- ``garble``: the line is executed but its reply is corrupted;
- ``error[:CODE]``: the line is refused with the device's error reply;
- ``alarm[:CODE]``: the device enters its alarm/fault state as the line arrives;
- ``disconnect[:S]``: the port vanishes (the pty is closed, the link removed) and a new
  one appears at the same link ``S`` s later (default 0.5; negative: never);
- ``stuck[:S]``: the shutter stays where it is for ``S`` s (default 0.2) whatever it is
  told (a sticking blade, an output that does not drop), and says so when asked;
- ``signal:SIG[,SIG…][+D]``: as the line arrives, the process holding the port (the
  job) gets ``SIG`` (``INT``, ``TERM``, ``KILL``), ``D`` s later (default 0), several
  3 ms apart; the line is then executed as usual (the operator's Ctrl-C, a kill).

``--byte-time S`` models the serial line's speed: a line is received ``S`` s per byte
after it was sent, and a reply leaves the device as fast (10 bits a byte: 1.04 ms at
9600 baud), so a timer can run out between a query and the command sent after it.
"""

from __future__ import annotations

import abc
import argparse
import contextlib
import errno
import heapq
import itertools
import json
import math
import os
import re
import select
import signal
import sys
import time
import tty
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

FAULT_KINDS = ("noreply", "delay", "garble", "error", "alarm", "disconnect", "stuck",
               "signal")


@dataclass
class Fault:
    """One requested fault (see the module docstring)."""

    kind: str
    pattern: re.Pattern[str]
    nth: int = 1
    param: str | None = None
    seen: int = 0
    fired: bool = False

    @classmethod
    def parse(cls, text: str) -> Fault:
        m = re.fullmatch(r"(\w+)(?::([^@]*))?@(.*?)(?:#(\d+))?", text)
        if not m or m.group(1) not in FAULT_KINDS:
            raise ValueError(f"bad fault {text!r}: KIND[:PARAM]@PATTERN[#N], "
                             f"KIND one of {', '.join(FAULT_KINDS)}")
        return cls(m.group(1), re.compile(m.group(3)), int(m.group(4) or 1), m.group(2))

    def matches(self, line: str) -> bool:
        if self.fired or not self.pattern.search(line):
            return False
        self.seen += 1
        if self.seen == self.nth:
            self.fired = True
            return True
        return False


@dataclass
class Context:
    """What a line's execution needs to know about faults (a garbled reply)."""

    line: str
    garble: bool = False


DEFERRED = Context("")
"""Returned by :meth:`PtyServer.apply_faults` for a line put back to run later."""


class EventLog:
    """Append-only JSON-lines log of physical events, flushed line by line."""

    def __init__(self, path: str | Path | None) -> None:
        self._file: TextIO | None = (
            open(path, "a", encoding="utf-8") if path else None)  # noqa: SIM115
        self.clock: Callable[[], float] | None = None

    def __call__(self, event: str, **fields: Any) -> None:
        if self._file is None:
            return
        record = {"t": time.monotonic(), "event": event, **fields}
        if self.clock is not None:
            record["tm"] = self.clock()
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def garble(data: bytes) -> bytes:
    """Corrupt a reply but keep its line ending (a noisy line, not a lost one)."""
    body = data.rstrip(b"\r\n")
    end = data[len(body):]
    if not body:
        return b"\xfe?" + end
    middle = max(1, len(body) // 2)
    return body[:middle] + b"\x9c\xfe" + body[middle + 1:] + end


class PtyServer(abc.ABC):
    """The event loop: a pty master, timers, faults and the event log. A device
    simulator subclasses it with its command set (the abstract methods)."""

    terminators: bytes = b"\n"
    """Bytes that end a command line."""

    def __init__(self, link: str | Path, log: EventLog, faults: Sequence[Fault] = ()) -> None:
        self.link = Path(link)
        self.log = log
        self.faults = list(faults)
        self.master: int | None = None
        self.slave: int | None = None
        self.timers: list[tuple[float, int, Callable[[], None]]] = []
        self._seq = itertools.count()
        self._rx = bytearray()
        self.queue: list[tuple[str, Context | None, float]] = []
        self.busy_until = 0.0
        self.running = True
        self.reconnect_at: float | None = None
        self.model_now: float | None = None
        self.byte_time = 0.0
        """Seconds per byte on the line (0: instant, as a pty)."""
        self._rx_free = 0.0
        self._tx_free = 0.0
        self._port_gen = 0
        log.clock = self.clock

    def clock(self) -> float:
        """The device's own time: a timer's due time while it fires, a line's start time
        while it executes, else now. Physical events are stamped with it (``tm``)."""
        return self.model_now if self.model_now is not None else time.monotonic()

    # ------------------------------------------------------------ the port

    def open_port(self) -> None:
        master, slave = os.openpty()
        self._port_gen += 1
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.master, self.slave = master, slave
        name = os.ttyname(slave)
        tmp = self.link.with_name(f".{self.link.name}.{os.getpid()}")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        os.symlink(name, tmp)
        os.replace(tmp, self.link)
        self.log("port", tty=name, link=str(self.link), pid=os.getpid())

    def close_port(self) -> None:
        for fd in (self.master, self.slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self.master = self.slave = None
        with contextlib.suppress(FileNotFoundError):
            if self.link.is_symlink():
                self.link.unlink()

    def disconnect(self, seconds: float) -> None:
        """The port vanishes; a new one appears after ``seconds`` (never if negative)."""
        self.close_port()
        self._rx.clear()
        self.queue.clear()
        self.log("disconnect", back_after=seconds)
        self.on_disconnect()
        self.reconnect_at = time.monotonic() + seconds if seconds >= 0 else None

    def send(self, data: bytes | str, ctx: Context | None = None) -> None:
        """Write to the port (dropped if nobody can read it); with a ``byte_time`` the
        bytes leave at the line's speed, after what is already on its way."""
        if isinstance(data, str):
            data = data.encode("latin-1")
        if ctx is not None and ctx.garble:
            data = garble(data)
        if self.master is None:
            return
        if self.byte_time > 0:
            now = time.monotonic()
            self._tx_free = max(now, self._tx_free) + len(data) * self.byte_time
            gen = self._port_gen
            self.at(self._tx_free, lambda: self._write(data, gen), keep=True)
            return
        self._write(data, self._port_gen)

    def _write(self, data: bytes, gen: int) -> None:
        port = self.master
        if port is None or gen != self._port_gen:
            return  # the port this was meant for is gone
        try:
            os.write(port, data)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EIO):
                raise

    # ------------------------------------------------------------ timers and loop

    def at(self, when: float, fn: Callable[[], None], keep: bool = False) -> None:
        """Run ``fn`` at ``when``; ``keep``: not a device timer (bytes on the wire, a
        signal), so a device reset (:meth:`drop_timers`) does not cancel it."""
        if keep:
            fn.keep = True  # type: ignore[attr-defined]
        heapq.heappush(self.timers, (when, next(self._seq), fn))

    def drop_timers(self) -> None:
        """Cancel the device's own timers (motion, dwell, shutter), not the line's."""
        self.timers = [t for t in self.timers if getattr(t[2], "keep", False)]
        heapq.heapify(self.timers)

    def run(self) -> None:
        signal.signal(signal.SIGTERM, lambda *_: setattr(self, "running", False))
        signal.signal(signal.SIGINT, lambda *_: setattr(self, "running", False))
        parent = os.getppid()
        self.open_port()
        self.on_start()
        self.log("ready")
        powered = True
        try:
            while self.running:
                if os.getppid() != parent:  # the process that started us died (SIGKILL)
                    self.on_exit()
                    powered = False
                    self.log("orphaned")
                    break
                now = time.monotonic()
                if self.reconnect_at is not None and now >= self.reconnect_at:
                    self.reconnect_at = None
                    self.open_port()
                    self.log("reconnect")
                while self.timers and self.timers[0][0] <= now:
                    when, _, fn = heapq.heappop(self.timers)
                    self.model_now = when
                    try:
                        fn()
                    finally:
                        self.model_now = None
                self.pump()
                wait = 0.1
                if self.timers:
                    wait = min(wait, max(0.0, self.timers[0][0] - time.monotonic()))
                if self.queue:
                    due = max(self.busy_until, self.queue[0][2])
                    wait = min(wait, max(0.0, due - time.monotonic()))
                if self.master is None:
                    time.sleep(min(wait, 0.01))
                    continue
                try:
                    ready, _, _ = select.select([self.master], [], [], wait)
                except InterruptedError:
                    continue
                if ready:
                    try:
                        data = os.read(self.master, 4096)
                    except OSError as exc:
                        if exc.errno in (errno.EAGAIN, errno.EIO):
                            continue
                        raise
                    self.receive(data)
        finally:
            self.model_now = None
            if powered:
                self.on_exit()
            self.log("exit")
            self.close_port()
            self.log.close()

    # ------------------------------------------------------------ input

    def receive(self, data: bytes) -> None:
        """Split input into realtime bytes and command lines. Every line of one read
        arrived together (stamped with the read's time, as a controller's receive buffer
        would have them), so the simulator's own scheduling does not delay later ones."""
        now = time.monotonic()
        self._rx_free = max(now, self._rx_free)
        for b in data:
            byte = bytes((b,))
            self._rx_free += self.byte_time
            if self.realtime(byte):
                continue
            if byte in self.terminators:
                line = self._rx.decode("latin-1")
                self._rx.clear()
                if self.accept_line(line):
                    self.queue.append((line, None, self._rx_free if self.byte_time
                                       else now))
            else:
                self._rx.extend(byte)
        self.pump()

    def accept_line(self, line: str) -> bool:
        """Whether a terminated line is a command (False: ignore, e.g. a bare LF)."""
        return True

    def pump(self) -> None:
        """Execute queued lines in order while the device is not busy."""
        while self.queue and self.running and time.monotonic() >= max(self.busy_until,
                                                                        self.queue[0][2]):
            line, ctx, arrived = self.queue.pop(0)
            self.model_now = max(arrived, self.busy_until)
            try:
                if ctx is None:
                    ctx = self.apply_faults(line, arrived)
                    if ctx is None or ctx is DEFERRED:
                        continue
                self.execute(line.strip(), ctx)
            finally:
                self.model_now = None

    def apply_faults(self, line: str, arrived: float) -> Context | None:
        """Apply the first fault that fires on ``line``: its context, ``None`` if the line
        is consumed, or :data:`DEFERRED` if it will run later."""
        key = line.strip()
        for fault in self.faults:
            if not fault.matches(key):
                continue
            self.log("fault", kind=fault.kind, line=key, param=fault.param)
            if fault.kind == "noreply":
                return None
            if fault.kind == "delay":
                delay = float(fault.param or 1.0)
                self.busy_until = time.monotonic() + delay
                self.queue.insert(0, (line, Context(key), arrived))
                return DEFERRED
            if fault.kind == "garble":
                return Context(key, garble=True)
            if fault.kind == "error":
                self.reject(key, fault.param)
                return None
            if fault.kind == "alarm":
                return None if self.alarm(fault.param) else Context(key)
            if fault.kind == "disconnect":
                self.disconnect(float(fault.param) if fault.param else 0.5)
                return None
            if fault.kind == "stuck":
                self.stuck(float(fault.param) if fault.param else 0.2)
                return Context(key)
            if fault.kind == "signal":
                self.signal_holder(fault.param or "INT")
                return Context(key)
        return Context(key)

    def holders(self) -> list[int]:
        """The processes (other than this one) that have the port open (Linux /proc)."""
        if self.slave is None:
            return []
        name = os.ttyname(self.slave)
        found = []
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit() or int(entry.name) == os.getpid():
                continue
            with contextlib.suppress(OSError):
                for fd in (entry / "fd").iterdir():
                    with contextlib.suppress(OSError):
                        if os.readlink(fd) == name:
                            found.append(int(entry.name))
                            break
        return found

    def signal_holder(self, spec: str) -> None:
        """``SIG[,SIG…][+D]``: signal the port's holders ``D`` s from now, 3 ms apart."""
        names, _, delay = spec.partition("+")
        when = self.clock() + (float(delay) if delay else 0.0)
        pids = self.holders()
        self.log("signal", signals=names, pids=pids, at=when)
        for k, name in enumerate(names.split(",")):
            signum = getattr(signal, f"SIG{name.strip().upper()}")

            def fire(signum: int = signum) -> None:
                for pid in pids:
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(pid, signum)
            if when + 0.003 * k <= self.clock() and k == 0:
                fire()
            else:
                self.at(when + 0.003 * k, fire, keep=True)

    def fault_on_realtime(self, key: str) -> Context | None:
        """Faults for a realtime query (e.g. GRBL's ``?``): only noreply and garble."""
        for fault in self.faults:
            if fault.kind in ("noreply", "garble") and fault.matches(key):
                self.log("fault", kind=fault.kind, line=key, param=fault.param)
                return None if fault.kind == "noreply" else Context(key, garble=True)
        return Context(key)

    # ------------------------------------------------------------ device hooks

    # on_start, on_disconnect and realtime are optional hooks: by default they do nothing

    def on_start(self) -> None:  # noqa: B027
        """Called once the port exists (e.g. print a banner)."""

    def on_disconnect(self) -> None:  # noqa: B027
        """Called when the port vanishes."""

    def on_exit(self) -> None:  # noqa: B027
        """Called as the simulator stops: the controller loses power (outputs off)."""

    def realtime(self, byte: bytes) -> bool:
        """Handle a realtime byte outside the line stream; True if consumed."""
        return False

    def stuck(self, seconds: float) -> None:  # noqa: B027
        """The shutter stays where it is for ``seconds`` (fault ``stuck``)."""

    @abc.abstractmethod
    def execute(self, line: str, ctx: Context) -> None:
        """Run one command line (stripped) and reply to it."""

    @abc.abstractmethod
    def reject(self, line: str, code: str | None) -> None:
        """Reply with the device's error for ``line`` (fault ``error``)."""

    @abc.abstractmethod
    def alarm(self, code: str | None) -> bool:
        """Enter the device's alarm state (fault ``alarm``); True if the line is lost."""


# ---------------------------------------------------------------- motion model

def trapezoid_time(distance: float, rate: float, accel: float) -> float:
    """Time (s) to travel ``distance`` from rest to rest at ``rate``, ``accel``."""
    d = abs(distance)
    if d == 0:
        return 0.0
    if d >= rate * rate / accel:
        return d / rate + rate / accel
    return 2.0 * math.sqrt(d / accel)


def trapezoid_fraction(elapsed: float, duration: float, distance: float, rate: float,
                       accel: float) -> float:
    """Fraction of a rest-to-rest move done after ``elapsed`` s."""
    d = abs(distance)
    if d == 0 or elapsed >= duration:
        return 1.0
    if elapsed <= 0:
        return 0.0
    if d >= rate * rate / accel:
        ta, v = rate / accel, rate
    else:
        ta = duration / 2.0
        v = accel * ta
    if elapsed < ta:
        s = 0.5 * accel * elapsed ** 2
    elif elapsed < duration - ta:
        s = 0.5 * accel * ta ** 2 + v * (elapsed - ta)
    else:
        rest = duration - elapsed
        s = d - 0.5 * accel * rest ** 2
    return min(1.0, max(0.0, s / d))


@dataclass
class Move:
    """A straight rest-to-rest move of several axes, limited by its slowest axis."""

    start: float
    p0: tuple[float, ...]
    p1: tuple[float, ...]
    rates: tuple[float, ...]
    accels: tuple[float, ...]
    duration: float = field(init=False)
    _lead: int = field(init=False)

    def __post_init__(self) -> None:
        times = [trapezoid_time(b - a, r, c)
                 for a, b, r, c in zip(self.p0, self.p1, self.rates, self.accels, strict=True)]
        self._lead = max(range(len(times)), key=times.__getitem__) if times else 0
        self.duration = max(times) if times else 0.0

    @property
    def end(self) -> float:
        return self.start + self.duration

    def position(self, t: float) -> tuple[float, ...]:
        i = self._lead
        d = self.p1[i] - self.p0[i]
        f = trapezoid_fraction(t - self.start, self.duration, d, self.rates[i],
                               self.accels[i]) if self.duration > 0 else 1.0
        return tuple(a + (b - a) * f for a, b in zip(self.p0, self.p1, strict=True))


# ---------------------------------------------------------------- command line

def common_arguments(description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--pty-link", required=True, help="path of the symlink to the pty")
    parser.add_argument("--log", help="JSON-lines event log to append to")
    parser.add_argument("--fault", action="append", default=[],
                        help="KIND[:PARAM]@PATTERN[#N] (repeatable)")
    parser.add_argument("--byte-time", type=float, default=None,
                        help="seconds per byte on the line (default: the device's baud "
                        "rate for the SC10, 0 for the others)")
    return parser


def serve(make: Callable[[argparse.Namespace, EventLog, list[Fault]], PtyServer],
          parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> int:
    args = parser.parse_args(argv)
    try:
        faults = [Fault.parse(f) for f in args.fault]
    except ValueError as exc:
        parser.error(str(exc))
    log = EventLog(args.log)
    server = make(args, log, faults)
    if args.byte_time is not None:
        server.byte_time = args.byte_time
    server.run()
    return 0


def floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(","))


if __name__ == "__main__":  # pragma: no cover
    sys.exit("run a device simulator: python -m holostream.hw.simulators.grbl|sc10|smc100")
