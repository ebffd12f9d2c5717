"""A Thorlabs SC10-style shutter controller on a pty
(``python -m holostream.hw.simulators.sc10``).

Framing as the SC10 manual and its users describe it: commands are lower case and end
with CR; the unit echoes the command, then a value line for queries (CR-terminated),
then the prompt ``> ``. A bad keyword answers ``CMD_NOT_DEFINED``, a bad argument
``CMD_ARG_INVALID``. Commands: ``id? ens ens? mode=n mode? trig=n trig? xto=n xto?
open=n open? shut=n shut? rep=n rep? closed? interlock? baud=n baud? save savp resp``.

Modes: 1 manual (``ens`` toggles the shutter open/closed), 2 auto (open/shut cycles
while enabled), 3 single (``ens`` opens once for ``open`` ms, then closes and disables;
``ens`` during the cycle closes at once), 4 repeat (``rep`` cycles), 5 external gate
(never opens here). Fault ``alarm`` trips the interlock (the shutter closes and stays
closed for PARAM s, default 0.5). Log events: ``shutter``, ``enable``, ``interlock``.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Sequence

from holostream.hw.simulators.base import (
    Context,
    EventLog,
    Fault,
    PtyServer,
    common_arguments,
    serve,
)

PROMPT = "> "


class SC10Sim(PtyServer):
    terminators = b"\r"

    def __init__(self, link: str, log: EventLog, faults: Sequence[Fault]) -> None:
        super().__init__(link, log, faults)
        self.byte_time = 10 / 9600  # the SC10's 9600 baud, 8N1 (--byte-time changes it)
        self.params = {"mode": 1, "trig": 0, "xto": 0, "open": 10, "shut": 10, "rep": 1,
                       "baud": 0}
        self.enabled = False
        self.open = False
        self.interlock_until = 0.0
        self.cycle = 0
        self.want_open = False
        """Where the controller drives the blade; ``open`` is where it is (they differ
        while it is stuck)."""
        self.stuck_until = 0.0

    def accept_line(self, line: str) -> bool:
        return True

    def receive(self, data: bytes) -> None:
        super().receive(data.replace(b"\n", b""))

    # ------------------------------------------------------------ state

    def set_open(self, value: bool) -> None:
        if value and self.clock() < self.interlock_until:
            value = False
        self.want_open = value
        if self.clock() < self.stuck_until:
            return  # the blade does not follow until it frees itself
        if value != self.open:
            self.open = value
            self.log("shutter", open=value)

    def on_exit(self) -> None:
        """Power off: the shutter (normally closed) closes."""
        self.stuck_until = 0.0
        self.set_open(False)

    def stuck(self, seconds: float) -> None:
        """The blade sticks where it is for ``seconds``, then follows the controller."""
        self.stuck_until = self.clock() + seconds
        self.log("stuck", seconds=seconds, open=self.open)
        self.at(self.stuck_until, lambda: self.set_open(self.want_open))

    def set_enabled(self, value: bool) -> None:
        if value != self.enabled:
            self.enabled = value
            self.log("enable", on=value)

    def start_cycles(self, count: int | None) -> None:
        """Open/shut cycles (``None``: until disabled)."""
        self.cycle += 1
        token = self.cycle
        open_s, shut_s = self.params["open"] / 1000.0, self.params["shut"] / 1000.0
        start = self.clock()

        def opening(n: int, t: float) -> None:
            if token != self.cycle or not self.enabled:
                return
            self.set_open(True)
            self.at(t + open_s, lambda: closing(n, t + open_s))

        def closing(n: int, t: float) -> None:
            if token != self.cycle:
                return
            self.set_open(False)
            if count is not None and n + 1 >= count:
                self.set_enabled(False)
                return
            self.at(t + shut_s, lambda: opening(n + 1, t + shut_s))
        opening(0, start)

    def toggle(self) -> None:
        mode = self.params["mode"]
        if self.enabled:
            self.cycle += 1
            self.set_enabled(False)
            self.set_open(False)
            return
        if self.clock() < self.interlock_until:
            return
        self.set_enabled(True)
        if mode == 1:
            self.set_open(True)
        elif mode == 2:
            self.start_cycles(None)
        elif mode == 3:
            self.start_cycles(1)
        elif mode == 4:
            self.start_cycles(self.params["rep"])

    # ------------------------------------------------------------ protocol

    def answer(self, line: str, value: str | None, ctx: Context | None) -> None:
        text = line + "\r" + (value + "\r" if value is not None else "")
        self.send(text, ctx)
        self.send(PROMPT)

    def execute(self, line: str, ctx: Context) -> None:
        if line == "":
            self.answer(line, "CMD_NOT_DEFINED", ctx)
            return
        value: str | None = None
        if line == "?":
            value = ("id? ens ens? rep= rep? mode= mode? trig= trig? xto= xto? open= open? "
                     "shut= shut? closed? interlock? baud= baud? save savp resp")
        elif line == "id?":
            value = "THORLABS SC10 VERSION 1.07 (holostream simulator)"
        elif line == "ens":
            self.toggle()
        elif line == "ens?":
            value = "1" if self.enabled else "0"
        elif line == "closed?":
            value = "0" if self.open else "1"
        elif line == "interlock?":
            value = "1" if self.clock() < self.interlock_until else "0"
        elif line in ("save", "savp", "resp"):
            pass
        elif m := re.fullmatch(r"(mode|trig|xto|open|shut|rep|baud)\?", line):
            value = str(self.params[m.group(1)])
        elif m := re.fullmatch(r"(mode|trig|xto|open|shut|rep|baud)=(\d{1,6})", line):
            key, number = m.group(1), int(m.group(2))
            limits = {"mode": (1, 5), "trig": (0, 1), "xto": (0, 1), "open": (0, 999999),
                      "shut": (0, 999999), "rep": (1, 99), "baud": (0, 1)}[key]
            if not limits[0] <= number <= limits[1]:
                value = "CMD_ARG_INVALID"
            else:
                if key == "mode" and number != self.params["mode"]:
                    self.cycle += 1
                    self.set_enabled(False)
                    self.set_open(False)
                self.params[key] = number
        elif re.fullmatch(r"(mode|trig|xto|open|shut|rep|baud)=.*", line):
            value = "CMD_ARG_INVALID"
        else:
            value = "CMD_NOT_DEFINED"
        self.answer(line, value, ctx)

    def reject(self, line: str, code: str | None) -> None:
        self.answer(line, code or "CMD_ARG_INVALID", None)

    def alarm(self, code: str | None) -> bool:
        """The interlock trips as the line arrives; the line itself is still answered."""
        seconds = float(code) if code else 0.5
        self.interlock_until = self.clock() + seconds
        self.cycle += 1
        self.set_enabled(False)
        self.set_open(False)
        self.log("interlock", seconds=seconds)
        return False


def main(argv: Sequence[str] | None = None) -> int:
    parser = common_arguments(__doc__.splitlines()[0])
    return serve(lambda args, log, faults: SC10Sim(args.pty_link, log, faults), parser, argv)


if __name__ == "__main__":
    sys.exit(main())
