"""A GRBL 1.1 motion controller on a pty (``python -m holostream.hw.simulators.grbl``).

Models what the printer uses of the GRBL 1.1 interface (gnea/grbl ``doc/markdown``
interface, commands, realtime commands, laser mode):

- lines end with LF or CR (an empty line answers ``ok``); replies ``ok`` / ``error:N``;
  push messages ``ALARM:N``, ``[MSG:…]``, ``[GC:…]``, ``$N=V``, the welcome
  ``Grbl 1.1h ['$' for help]``;
- realtime bytes: ``?`` status report ``<State|MPos:x,y,z|FS:f,s|…>`` (``Ov:`` and
  ``A:`` on change and every 10th report), ``!`` feed hold, ``~`` resume, ``0x18``
  soft reset (kills coolant and spindle; ALARM:3 if it interrupts motion), ``0xA0``
  toggle flood coolant;
- ``$$``, ``$G``, ``$I``, ``$H`` (homing; MPos = −pull-off), ``$X``, ``$N=V``;
- G-code ``G0 G1 G4 G17 G20 G21 G54 G90 G91 G94``, words ``X Y Z F P S``, ``M3 M4 M5
  M8 M9``; motion is queued (``ok`` at once), ``G4`` and ``M3/M5/M8/M9`` wait for the
  planner (``ok`` after the moves end); dwells are whole ``DWELL_TIME_STEP``s
  (``--dwell-step``, 50 ms), rounded up as GRBL does;
- soft limits (``$20``): a target outside ``[−$13x, 0]`` throws ALARM:2 and needs a reset;
  homing enabled (``$22``) starts in Alarm (``[MSG:'$H'|'$X' to unlock]``); in a
  critical alarm (hard or soft limit) only a soft reset is heard.

The physical shutter is the flood output (``--shutter flood``) or the laser
(``--shutter laser``: on while M3/M4 with S > 0, and in laser mode ``$32=1`` only in a
G1 modal state). Log events: ``move``, ``stop``, ``output``, ``shutter``, ``state``,
``reset``.
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Sequence

from holostream.hw.simulators.base import (
    Context,
    EventLog,
    Fault,
    Move,
    PtyServer,
    common_arguments,
    serve,
)

WELCOME = "\r\nGrbl 1.1h ['$' for help]\r\n"
SETTINGS_ORDER = (0, 1, 2, 3, 4, 5, 6, 10, 11, 12, 13, 20, 21, 22, 23, 24, 25, 26, 27, 30,
                  31, 32, 100, 101, 102, 110, 111, 112, 120, 121, 122, 130, 131, 132)
DEFAULTS = {0: 10, 1: 25, 2: 0, 3: 0, 4: 0, 5: 0, 6: 0, 10: 1, 11: 0.010, 12: 0.002, 13: 0,
            20: 1, 21: 0, 22: 1, 23: 0, 24: 25.0, 25: 500.0, 26: 250, 27: 1.0, 30: 1000,
            31: 0, 32: 0, 100: 250.0, 101: 250.0, 102: 250.0, 110: 3000.0, 111: 3000.0,
            112: 500.0, 120: 500.0, 121: 500.0, 122: 100.0, 130: 320.0, 131: 254.0,
            132: 50.0}
WORD = re.compile(r"([A-Z])([-+]?(?:\d+\.?\d*|\.\d+))")
GCODE_GROUPS = {0: "motion", 1: "motion", 4: "nonmodal", 10: "nonmodal", 53: "nonmodal",
                92: "nonmodal", 92.1: "nonmodal", 17: "plane", 20: "units", 21: "units",
                90: "distance", 91: "distance", 94: "feed", 54: "coord", 55: "coord",
                56: "coord", 57: "coord", 58: "coord", 59: "coord"}
MCODE_GROUPS = {3: "spindle", 4: "spindle", 5: "spindle", 8: "coolant", 9: "coolant",
                0: "stop", 2: "stop", 30: "stop"}


class GrblSim(PtyServer):
    terminators = b"\n\r"

    def __init__(self, link: str, log: EventLog, faults: Sequence[Fault], *,
                 settings: dict[int, float], dwell_step: float, homing_time: float,
                 shutter: str) -> None:
        super().__init__(link, log, faults)
        self.settings = dict(settings)
        self.dwell_step = dwell_step
        self.homing_time = homing_time
        self.shutter_output = shutter
        self.mpos = [0.0, 0.0, 0.0]
        self.moves: list[Move] = []
        self.held: list[tuple[float, ...]] = []
        self.state = "Alarm" if self.settings[22] else "Idle"
        self.critical = False
        self.homing = False
        self.flood = False
        self.spindle = "M5"
        self.speed = 0.0
        self.motion_mode = "G0"
        self.absolute = True
        self.metric = True
        self.feed = 0.0
        self.beam = False
        self.reports = 0
        self.accessory_changed = True
        self.coord = 0  # G54
        self.offsets = [[0.0, 0.0, 0.0] for _ in range(6)]  # G54..G59 (kept in EEPROM)
        self.g92 = [0.0, 0.0, 0.0]  # cleared by a reset (GRBL 1.1)
        self.wco_counter = 0
        self.startup = ["", ""]  # $N0, $N1 (kept in EEPROM)
        self._sink: list[str] | None = None
        self.stuck_until = 0.0
        self.flood_wanted, self.spindle_wanted = False, "M5"

    # ------------------------------------------------------------ helpers

    def reply(self, text: str, ctx: Context | None = None) -> None:
        self.send(text + "\r\n", ctx)

    def ok(self, ctx: Context | None) -> None:
        if self._sink is not None:
            self._sink.append("ok")
            return
        self.reply("ok", ctx)

    def error(self, code: int, ctx: Context | None) -> None:
        if self._sink is not None:
            self._sink.append(f"error:{code}")
            return
        self.reply(f"error:{code}", ctx)

    def run_startup_lines(self) -> None:
        """``system_execute_startup``: each stored ``$N`` line, echoed ``>LINE:ok`` (or
        ``>LINE:error:N``); after a reset out of alarm and after homing."""
        for line in self.startup:
            if not line:
                continue
            self._sink = []
            try:
                self.gcode(line, Context(line))
            finally:
                result, self._sink = self._sink, None
            self.reply(f">{line}:{result[0] if result else 'ok'}")

    def set_state(self, state: str) -> None:
        if state != self.state:
            self.state = state
            self.log("state", state=state)

    def now(self) -> float:
        return self.clock()

    def position(self, t: float | None = None) -> list[float]:
        t = self.now() if t is None else t
        for m in self.moves:
            if m.start <= t < m.end:
                return list(m.position(t))
        done = [m for m in self.moves if m.end <= t]
        return list(done[-1].p1) if done else list(self.mpos)

    def settle_moves(self) -> None:
        """Fold finished moves into ``mpos``; update Run/Idle."""
        t = self.now()
        finished = [m for m in self.moves if m.end <= t]
        if finished:
            self.mpos = list(finished[-1].p1)
            self.moves = [m for m in self.moves if m.end > t]
        if self.state == "Run" and not self.moves:
            self.set_state("Idle")

    def planner_end(self) -> float:
        return max([self.now()] + [m.end for m in self.moves])

    def stuck(self, seconds: float) -> None:
        """The shutter output ignores being switched off for ``seconds`` (the status
        report shows it on); a soft reset re-initialises the pins and clears it."""
        self.stuck_until = self.clock() + seconds
        self.log("stuck", seconds=seconds)

        def free() -> None:
            self.stuck_until = 0.0
            self.set_flood(self.flood_wanted)
            self.set_spindle(self.spindle_wanted)
        self.at(self.stuck_until, free)

    def update_beam(self) -> None:
        if self.shutter_output == "flood":
            beam = self.flood
        else:
            beam = (self.spindle in ("M3", "M4") and self.speed > 0
                    and (not self.settings[32] or self.motion_mode != "G0"))
        if beam != self.beam:
            self.beam = beam
            self.log("shutter", open=beam, output=self.shutter_output)

    def set_flood(self, on: bool) -> None:
        self.flood_wanted = on
        if not on and self.clock() < self.stuck_until:
            return
        if on != self.flood:
            self.flood = on
            self.accessory_changed = True
            self.log("output", name="flood", on=on)
        self.update_beam()

    def set_spindle(self, mode: str, speed: float | None = None) -> None:
        if speed is not None:
            self.speed = speed
        self.spindle_wanted = mode
        if mode == "M5" and self.clock() < self.stuck_until:
            return
        if mode != self.spindle:
            self.spindle = mode
            self.accessory_changed = True
            self.log("output", name="spindle", mode=mode, speed=self.speed)
        self.update_beam()

    # ------------------------------------------------------------ realtime

    def realtime(self, byte: bytes) -> bool:
        if byte == b"\x18":
            self.soft_reset()
            return True
        if byte == b"?":
            ctx = self.fault_on_realtime("?")
            if ctx is not None and not self.critical and not self.homing:
                self.status_report(ctx)
            return True
        if self.critical:
            return byte in (b"!", b"~", b"\xa0")
        if byte == b"!":
            self.feed_hold()
            return True
        if byte == b"~":
            self.cycle_start()
            return True
        if byte == b"\xa0":
            if self.state in ("Idle", "Run", "Hold"):
                self.set_flood(not self.flood)
            return True
        return byte[0] >= 0x80

    def status_report(self, ctx: Context) -> None:
        """``report_realtime_status``: MPos (``$10`` bit 0 set) or WPos; ``WCO`` when the
        offsets changed and every 10th (idle) or 30th (busy) report; ``Ov`` and the
        accessory state ``A:`` when those changed and every 10th report otherwise, never
        in a report that carries WCO; positions in inches when ``$13=1``."""
        self.settle_moves()
        pos = self.position()
        state = self.state
        if state == "Hold":
            state = "Hold:0"
        unit = 25.4 if self.settings[13] else 1.0
        digits = 4 if self.settings[13] else 3

        def vector(values: Sequence[float]) -> str:
            return ",".join(f"{v / unit:.{digits}f}" for v in values)
        wco = self.wco()
        if int(self.settings[10]) & 1:
            fields = [state, "MPos:" + vector(pos)]
        else:
            fields = [state, "WPos:" + vector([p - w for p, w in zip(pos, wco, strict=True)])]
        moving = any(m.start <= self.now() < m.end for m in self.moves)
        fields.append(f"FS:{(self.feed if moving else 0) / unit:.0f},{self.speed:.0f}")
        self.reports += 1
        if self.wco_counter <= 0:
            fields.append("WCO:" + vector(wco))
            self.wco_counter = 30 if moving else 10
        else:
            self.wco_counter -= 1
            if self.accessory_changed or self.reports % 10 == 0:
                fields.append("Ov:100,100,100")
                acc = ("S" if self.spindle == "M3" else "C" if self.spindle == "M4" else "")
                acc += "F" if self.flood else ""
                if acc:
                    fields.append(f"A:{acc}")
                self.accessory_changed = False
        self.send("<" + "|".join(fields) + ">\r\n", ctx)

    def feed_hold(self) -> None:
        if self.state not in ("Idle", "Run", "Jog"):
            return
        t = self.now()
        active = [m for m in self.moves if m.end > t]
        if active:
            pos = self.position(t)
            self.held = [m.p1 for m in active]
            self.moves = []
            self.mpos = pos
            self.log("stop", pos=pos, reason="feed hold")
        self.set_state("Hold")

    def cycle_start(self) -> None:
        if self.state != "Hold":
            return
        targets, self.held = self.held, []
        self.set_state("Idle")
        for target in targets:
            self.queue_move(tuple(target), self.feed if self.motion_mode == "G1" else None)

    def _halt(self) -> None:
        """Drop motion, queued lines, timers and homing; outputs off."""
        self.moves, self.held = [], []
        self.queue.clear()
        self.busy_until = 0.0
        self.drop_timers()
        self.homing = False
        self.set_flood(False)
        self.set_spindle("M5", 0.0)

    def soft_reset(self) -> None:
        self.stuck_until = 0.0  # the reset re-initialises the output pins
        t = self.now()
        moving = any(m.end > t for m in self.moves) or self.homing
        if self.moves:
            pos = self.position(t)
            if moving:
                self.log("stop", pos=pos, reason="reset")
            self.mpos = pos
        self._halt()
        self._rx.clear()
        self.motion_mode, self.absolute, self.feed = "G0", True, 0.0
        self.metric, self.coord, self.g92 = True, 0, [0.0, 0.0, 0.0]  # gc_init
        self.wco_counter = 0
        self.update_beam()
        alarm = moving or self.state == "Alarm" or self.critical
        self.critical = False
        self.log("reset", alarm=alarm)
        self.send(WELCOME)
        if alarm:
            if moving:
                self.reply("ALARM:3")
            self.state = "Idle"
            self.set_state("Alarm")
            self.reply("[MSG:'$H'|'$X' to unlock]")
        else:
            self.set_state("Idle")
            self.run_startup_lines()
        self.accessory_changed = True

    # ------------------------------------------------------------ faults

    def reject(self, line: str, code: str | None) -> None:
        self.error(int(code or 20), None)

    def alarm(self, code: str | None) -> bool:
        """A hard-limit (or given) alarm: halt at once, kill outputs, need a reset."""
        t = self.now()
        if self.moves:
            self.mpos = self.position(t)
            self.log("stop", pos=self.mpos, reason="alarm")
        self._halt()
        self.critical = True
        self.set_state("Alarm")
        self.reply(f"ALARM:{int(code or 1)}")
        self.reply("[MSG:Reset to continue]")
        return True

    def on_disconnect(self) -> None:
        """USB gone: the controller itself keeps running (outputs unchanged)."""

    def on_exit(self) -> None:
        """Power off: every output drops (the shutter line with it)."""
        self.stuck_until = 0.0
        self.set_flood(False)
        self.set_spindle("M5", 0.0)

    # ------------------------------------------------------------ lines

    def execute(self, line: str, ctx: Context) -> None:
        self.settle_moves()
        if self.critical:
            return
        text = re.sub(r"\(.*?\)|;.*$", "", line).replace(" ", "").upper()
        if not text:
            self.ok(ctx)
            return
        if text.startswith("$"):
            self.system(text, ctx)
            return
        if self.state == "Alarm":
            self.error(9, ctx)
            return
        self.gcode(text, ctx)

    def system(self, text: str, ctx: Context) -> None:
        if text == "$":
            self.reply("[HLP:$$ $# $G $I $N $x=val $Nx=line $J=line $SLP $C $X $H ~ ! ? ctrl-x]")
            self.ok(ctx)
        elif text == "$$":
            for k in SETTINGS_ORDER:
                v = self.settings[k]
                self.reply(f"${k}={v:.3f}" if isinstance(v, float) else f"${k}={v}")
            self.ok(ctx)
        elif text == "$G":
            spindle = self.spindle
            coolant = "M8" if self.flood else "M9"
            self.reply(f"[GC:{self.motion_mode} G{54 + self.coord} G17 "
                       f"{'G21' if self.metric else 'G20'} "
                       f"{'G90' if self.absolute else 'G91'} G94 M0 {spindle} {coolant} T0 "
                       f"F{self.feed:g} S{self.speed:g}]")
            self.ok(ctx)
        elif text == "$#":
            unit = 25.4 if self.settings[13] else 1.0
            for n, offset in enumerate(self.offsets):
                self.reply(f"[G{54 + n}:" + ",".join(f"{v / unit:.3f}" for v in offset) + "]")
            self.reply("[G28:0.000,0.000,0.000]")
            self.reply("[G30:0.000,0.000,0.000]")
            self.reply("[G92:" + ",".join(f"{v / unit:.3f}" for v in self.g92) + "]")
            self.reply("[TLO:0.000]")
            self.reply("[PRB:0.000,0.000,0.000:0]")
            self.ok(ctx)
        elif text == "$N":
            for n, line in enumerate(self.startup):
                self.reply(f"$N{n}={line}")
            self.ok(ctx)
        elif m := re.fullmatch(r"\$N(\d)=(.*)", text):
            if int(m.group(1)) > 1:
                self.error(3, ctx)
            elif self.state != "Idle":
                self.error(8, ctx)
            else:
                self.startup[int(m.group(1))] = m.group(2)
                self.ok(ctx)
        elif text == "$I":
            self.reply("[VER:1.1h.20190825:holostream simulator]")
            self.reply("[OPT:V,15,128]")
            self.ok(ctx)
        elif text == "$X":
            if self.state == "Alarm":
                self.set_state("Idle")
                self.reply("[MSG:Caution: Unlocked]")
            self.ok(ctx)
        elif text == "$H":
            if not self.settings[22]:
                self.error(5, ctx)
            elif self.state not in ("Idle", "Alarm"):
                self.error(8, ctx)
            else:
                self.home(ctx)
        elif m := re.fullmatch(r"\$(\d+)=([-+]?[\d.]+)", text):
            key = int(m.group(1))
            if key not in self.settings:
                self.error(3, ctx)
            elif self.state != "Idle":
                self.error(8, ctx)
            else:
                value = float(m.group(2))
                self.settings[key] = value if isinstance(DEFAULTS[key], float) else int(value)
                self.ok(ctx)
        else:
            self.error(3, ctx)

    def home(self, ctx: Context) -> None:
        self.homing = True
        self.set_state("Home")
        done = self.now() + self.homing_time
        self.busy_until = done
        pulloff = float(self.settings[27])

        def finish() -> None:
            self.homing = False
            self.mpos = [-pulloff, -pulloff, -pulloff]
            self.log("home", pos=self.mpos)
            self.set_state("Idle")
            self.run_startup_lines()
            self.ok(ctx)
        self.at(done, finish)

    def gcode(self, text: str, ctx: Context) -> None:
        """One G-code block: parsed and checked whole (as ``gc_execute_line``), then
        applied: modal state, offsets (``G10 L2/L20``, ``G92``, ``G92.1``), then motion,
        dwell and outputs."""
        words = [(m.group(1), float(m.group(2))) for m in WORD.finditer(text)]
        rest = WORD.sub("", text)
        if rest:
            self.error(1 if re.search(r"[A-Z]", rest) is None else 2, ctx)
            return
        letters = [w[0] for w in words]
        for letter in set(letters):
            if letter not in "GM" and letters.count(letter) > 1:
                self.error(25, ctx)
                return
        values = {k: v for k, v in words if k not in "GM"}
        axes = {k: v for k, v in values.items() if k in "XYZ"}
        groups: dict[str, float] = {}
        for k, v in words:
            if k == "G":
                group = GCODE_GROUPS.get(round(v, 1))
                if group is None:
                    self.error(20, ctx)
                    return
            elif k == "M":
                group = MCODE_GROUPS.get(v)
                if group is None:
                    self.error(20, ctx)
                    return
            else:
                if k not in "XYZFPSL":
                    self.error(20, ctx)
                    return
                continue
            key = f"{k}:{group}"
            if key in groups:
                self.error(21, ctx)  # two commands in one modal group
                return
            groups[key] = v
        for k in ("F", "S", "P"):
            if values.get(k, 0.0) < 0 and not (k == "P" and "G:nonmodal" in groups
                                                and groups["G:nonmodal"] == 10):
                self.error(4, ctx)
                return
        nonmodal = groups.get("G:nonmodal")
        motion = groups.get("G:motion")
        metric = {20: False, 21: True}.get(groups.get("G:units", -1), self.metric)
        absolute = {90: True, 91: False}.get(groups.get("G:distance", -1), self.absolute)
        scale = 1.0 if metric else 25.4
        motion_mode = f"G{int(motion)}" if motion is not None else self.motion_mode
        if nonmodal == 4:
            if "P" not in values:
                self.error(28, ctx)
                return
            if axes:
                self.error(24 if motion is not None else 36, ctx)
                return
        if nonmodal in (10, 92, 92.1) and motion is not None:
            self.error(24, ctx)
            return
        if nonmodal == 10:
            p, L = values.get("P"), values.get("L")
            if p is None or L not in (2, 20):
                self.error(28 if p is None else 36, ctx)
                return
            if not (0 <= p <= 6 and p == int(p)):
                self.error(29, ctx)  # unsupported coordinate system
                return
        if nonmodal == 53 and motion_mode not in ("G0", "G1"):
            self.error(31, ctx)
            return
        # ---- apply (the block is valid)
        if "F" in values:
            self.feed = values["F"]
        if "S" in values:
            self.speed = values["S"]
        self.metric, self.absolute, self.motion_mode = metric, absolute, motion_mode
        if "G:coord" in groups:
            self.coord = int(groups["G:coord"]) - 54
            self.wco_changed()
        if nonmodal == 10:
            n = int(values["P"]) - 1 if values["P"] else self.coord
            here = self.position()
            for i, name in enumerate("XYZ"):
                if name in axes:
                    v = axes[name] * scale
                    self.offsets[n][i] = v if values["L"] == 2 else here[i] - self.g92[i] - v
            self.wco_changed()
            self.ok(ctx)
            return
        if nonmodal == 92:
            here = self.planned_target()
            for i, name in enumerate("XYZ"):
                if name in axes:
                    self.g92[i] = here[i] - self.offsets[self.coord][i] - axes[name] * scale
            self.wco_changed()
            self.ok(ctx)
            return
        if nonmodal == 92.1:
            self.g92 = [0.0, 0.0, 0.0]
            self.wco_changed()
            self.ok(ctx)
            return
        spindle = {3: "M3", 4: "M4", 5: "M5"}.get(groups.get("M:spindle", -1))
        coolant = {8: True, 9: False}.get(groups.get("M:coolant", -1))
        dwell = nonmodal == 4
        target: list[float] = []
        if axes:
            if self.motion_mode == "G1" and self.feed <= 0:
                self.error(22, ctx)
                return
            target = list(self.planned_target())
            wco = self.wco()
            for i, name in enumerate("XYZ"):
                if name in axes:
                    v = axes[name] * scale
                    if nonmodal == 53:
                        target[i] = v
                    elif self.absolute:
                        target[i] = v + wco[i]
                    else:
                        target[i] += v
            if self.settings[20] and not self.within_travel(target):
                self.soft_limit()
                return
        sync = dwell or spindle is not None or coolant is not None
        if not sync:
            if axes:
                self.queue_move(tuple(target), self.feed if self.motion_mode == "G1" else None)
            self.update_beam()
            self.ok(ctx)
            return
        # outputs switch once the planner is empty, then the dwell runs, then the ok
        start = self.planner_end()
        done = start
        if dwell:
            # nuts_bolts.c delay_sec: uint16_t i = ceil(1000/DWELL_TIME_STEP*seconds)
            steps = math.ceil(values["P"] / self.dwell_step - 1e-9)
            done += (steps % 65536) * self.dwell_step
        self.busy_until = done

        def switch() -> None:
            self.settle_moves()
            if spindle is not None:
                self.set_spindle(spindle)
            if coolant is not None:
                self.set_flood(coolant)
            self.update_beam()

        def finish() -> None:
            self.settle_moves()
            if axes:
                self.queue_move(tuple(target), self.feed if self.motion_mode == "G1" else None)
            self.ok(ctx)
        now = self.now()
        if start <= now:
            switch()
        else:
            self.at(start, switch)
        if done <= now:
            finish()
        else:
            self.at(done, finish)

    def wco(self) -> list[float]:
        """The work coordinate offset: the active system's (G54…) plus G92's (mm)."""
        return [a + b for a, b in zip(self.offsets[self.coord], self.g92, strict=True)]

    def wco_changed(self) -> None:
        self.wco_counter = 0  # the next status report carries WCO
        self.log("offsets", wco=self.wco(), coord=f"G{54 + self.coord}")

    def planned_target(self) -> tuple[float, ...]:
        return self.moves[-1].p1 if self.moves else tuple(self.position())

    def within_travel(self, target: Sequence[float]) -> bool:
        return all(-float(self.settings[130 + i]) - 1e-9 <= v <= 1e-9
                   for i, v in enumerate(target))

    def soft_limit(self) -> None:
        self.log("soft_limit")
        self.alarm("2")

    def queue_move(self, target: tuple[float, ...], feed: float | None) -> None:
        start = self.planner_end()
        p0 = self.moves[-1].p1 if self.moves else tuple(self.position())
        rates = [self.settings[110 + i] / 60.0 for i in range(3)]
        if feed:
            rates = [min(r, feed / 60.0) for r in rates]
        accels = tuple(float(self.settings[120 + i]) for i in range(3))
        steps = [self.settings[100 + i] for i in range(3)]
        target = tuple(round(v * s) / s for v, s in zip(target, steps, strict=True))
        move = Move(start, tuple(p0), target, tuple(rates), accels)
        if move.duration <= 0:
            return
        self.moves.append(move)
        self.set_state("Run")
        self.log("move", **{"from": list(p0)}, to=list(target), t0=move.start, t1=move.end)
        self.at(move.end + 1e-6, self.settle_moves)


def main(argv: Sequence[str] | None = None) -> int:
    parser = common_arguments(__doc__.splitlines()[0])
    parser.add_argument("--set", action="append", default=[], metavar="$N=V",
                        help="a GRBL setting, e.g. 110=60000 (mm/min) or 22=0")
    parser.add_argument("--dwell-step", type=float, default=0.05,
                        help="dwell resolution in s (GRBL's DWELL_TIME_STEP, 50 ms)")
    parser.add_argument("--homing-time", type=float, default=1.0, help="seconds a $H takes")
    parser.add_argument("--shutter", choices=["flood", "laser"], default="flood")
    parser.add_argument("--startup", action="append", default=[], metavar="LINE",
                        help="a stored startup line ($N0, then $N1), e.g. G20G55")
    parser.add_argument("--offset", action="append", default=[], metavar="G5x=X,Y,Z",
                        help="a stored work offset, e.g. G54=-10,-5,0 (mm)")

    def make(args, log, faults):
        settings = dict(DEFAULTS)
        for item in args.set:
            key, _, value = item.lstrip("$").partition("=")
            settings[int(key)] = float(value) if isinstance(DEFAULTS[int(key)], float) \
                else int(float(value))
        sim = GrblSim(args.pty_link, log, faults, settings=settings,
                      dwell_step=args.dwell_step, homing_time=args.homing_time,
                      shutter=args.shutter)
        for n, line in enumerate(args.startup[:2]):
            sim.startup[n] = line.replace(" ", "").upper()
        for item in args.offset:
            name, _, values = item.upper().partition("=")
            sim.offsets[int(name[1:]) - 54] = [float(v) for v in values.split(",")]
        return sim
    return serve(make, parser, argv)


if __name__ == "__main__":
    sys.exit(main())
