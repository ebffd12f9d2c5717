"""Drivers against the simulators, over real pseudo-terminals opened with pyserial."""

from __future__ import annotations

import logging
import os
import threading
import time
import tty

import pytest

from holostream.hw.devices import (
    DeviceAlarm,
    DeviceDisconnected,
    DeviceReplyError,
    DeviceTimeout,
    HardwareError,
)
from holostream.hw.grbl import GrblController
from holostream.hw.print_demo import GRBL_FAST, SMC100_FAST
from holostream.hw.sc10 import SC10Shutter
from holostream.hw.serialport import SerialLink
from holostream.hw.simulators.analysis import shutter_intervals
from holostream.hw.simulators.base import EventLog, PtyServer
from holostream.hw.simulators.process import SimulatorProcess
from holostream.hw.smc100 import SMC100Stage


@pytest.fixture
def sims(tmp_path):
    started: list[SimulatorProcess] = []

    def start(device: str, *args: str) -> SimulatorProcess:
        sim = SimulatorProcess(device, tmp_path, *args, name=f"{device}{len(started)}")
        started.append(sim.start())
        return sim
    yield start
    for sim in started:
        sim.stop()


def grbl(sim: SimulatorProcess, **kw) -> GrblController:
    kw.setdefault("dwell_step", 0.005)
    kw.setdefault("timeout", 0.5)
    c = GrblController(SerialLink(str(sim.link), "GRBL", reconnect_for=2.0), **kw)
    c.connect()
    return c


def test_grbl_connect_homes_moves_and_times_the_exposure(sims):
    sim = sims("grbl", *GRBL_FAST, "--dwell-step", "0.005")
    c = grbl(sim)
    assert [e["event"] for e in sim.events() if e["event"] in ("reset", "home")] == \
        ["reset", "home"]
    assert c.travel() == {"x": (-320.0, 0.0), "y": (-254.0, 0.0)}
    assert c.move_to({"x": -100.0, "y": -50.5}) == {"x": -100.0, "y": -50.5}
    assert c.expose(0.012) == pytest.approx(0.015)  # whole 5 ms dwell steps, rounded up
    assert c.is_closed()
    c.close()
    (opened, closed), = shutter_intervals(sim.events())
    assert closed - opened == pytest.approx(0.015, abs=0.001)
    move = sim.events("move")[-1]
    assert move["to"][:2] == [-100.0, -50.5] and move["t1"] <= opened


def test_grbl_soft_limit_and_error_replies(sims):
    sim = sims("grbl", *GRBL_FAST, "--fault", "error:20@G53 G0#2")
    c = grbl(sim)
    c.move_to({"x": -10.0, "y": -10.0})
    with pytest.raises(DeviceReplyError, match="error:20"):
        c.move_to({"x": -20.0, "y": -10.0})
    with pytest.raises(DeviceAlarm, match="ALARM:2 .*exceeds machine travel"):
        c.move_to({"x": -400.0, "y": -10.0})
    c.connect()  # a reset clears the critical alarm; homing again
    assert c.position() == {"x": -1.0, "y": -1.0}
    c.close()


def test_grbl_lost_port_mid_exposure_is_closed_after_reconnecting(sims):
    sim = sims("grbl", *GRBL_FAST, "--dwell-step", "0.005",
               "--fault", r"disconnect:0.3@^G4 P\d*\.\d")
    c = grbl(sim)
    with pytest.raises(DeviceDisconnected):
        c.expose(0.5)
    # the controller kept the flood output on: the shutter is open until we get back
    assert shutter_intervals(sim.events())[-1][1] is None
    c.close_shutter()
    assert c.is_closed()
    (opened, closed), = shutter_intervals(sim.events())
    assert closed is not None and closed - opened >= 0.3
    assert "reconnect" in [e["event"] for e in sim.events()]
    c.close()


def test_grbl_garbled_status_is_asked_again_and_laser_mode_output(sims, caplog):
    caplog.set_level(logging.DEBUG, logger="holostream.hw")  # the retry is a debug record
    sim = sims("grbl", *GRBL_FAST, "--set", "32=1", "--shutter", "laser",
               "--fault", r"garble@^\?$#3")
    c = grbl(sim, output="laser", power=500)
    for _ in range(3):
        assert c.position() == {"x": -1.0, "y": -1.0}
    assert any(e["event"] == "fault" and e["kind"] == "garble" for e in sim.events())
    assert "GRBL: bad position in" in caplog.text and "asking again" in caplog.text
    assert "GRBL: GRBL:" not in caplog.text
    c.expose(0.01)
    c.close()
    (opened, closed), = shutter_intervals(sim.events())
    assert closed - opened == pytest.approx(0.05, abs=0.001)  # default 50 ms dwell step
    no_laser = sims("grbl", *GRBL_FAST)
    with pytest.raises(HardwareError, match=r"laser mode is off \(\$32=0\)"):
        grbl(no_laser, output="laser")


def test_sc10_single_mode_exposure_and_replies(sims):
    sim = sims("sc10", "--fault", r"garble@^closed\?$#2", "--fault", "alarm:0.3@^ens$#2")
    sh = SC10Shutter(SerialLink(str(sim.link), "SC10", baudrate=9600), timeout=0.5)
    sh.connect()
    assert sh.query("mode?") == "3" and sh.is_closed()
    assert sh.expose(0.02) == 0.02
    with pytest.raises(DeviceReplyError, match="CMD_NOT_DEFINED"):
        sh.transact("open")
    with pytest.raises(DeviceAlarm, match="interlock"):
        sh.expose(0.02)  # the interlock trips as the trigger arrives
    assert sh.is_closed()
    sh.close()
    (opened, closed), = shutter_intervals(sim.events())
    assert closed - opened == pytest.approx(0.02, abs=0.001)
    assert [e["kind"] for e in sim.events("fault")] == ["garble", "alarm"]


def test_smc100_home_move_errors_and_following_error(sims):
    sim = sims("smc100", *SMC100_FAST, "--addresses", "1,2",
               "--fault", "error:G@^2PA#2", "--fault", r"garble@^1TP$#1",
               "--fault", "alarm@^1PA#3")
    st = SMC100Stage(SerialLink(str(sim.link), "SMC100", baudrate=57600, xonxoff=True),
                     {"x": 1, "y": 2}, timeout=0.5)
    st.connect()
    assert st.travel() == {"x": (-160.0, 160.0), "y": (-160.0, 160.0)}
    assert st.move_to({"x": 12.5, "y": -40.0}) == {"x": 12.5, "y": -40.0}  # TP garbled, re-read
    with pytest.raises(DeviceReplyError, match="refused PA.*error G .*displacement"):
        st.move_to({"x": 12.5, "y": -41.0})
    with pytest.raises(DeviceAlarm, match="following error"):
        st.move_to({"x": 100.0, "y": -41.0})
    st.stop()
    st.close()
    homes = [e["address"] for e in sim.events("home")]
    assert sorted(homes) == [1, 2]


def test_grbl_homes_at_every_connect_and_refuses_an_unreferenced_stage(sims, caplog):
    sim = sims("grbl", *GRBL_FAST)
    c = grbl(sim)
    c.move_to({"x": -10.0, "y": -10.0})
    c.close()
    c = grbl(sim)  # the controller is Idle, not in Alarm: it is homed all the same
    assert [e["event"] for e in sim.events() if e["event"] in ("home", "move")] == \
        ["home", "move", "home"]
    c.close()
    no_homing = sims("grbl", *GRBL_FAST, "--set", "22=0")
    with pytest.raises(HardwareError, match=r"homing is disabled \(\$22=0\).*"
                       r"grbl_home = \"never\""):
        grbl(no_homing)
    c = grbl(no_homing, home="never")  # the operator referenced it by hand
    assert "taken as referenced by hand" in caplog.text
    assert c.position() == {"x": 0.0, "y": 0.0}
    assert not no_homing.events("home")
    c.close()


def test_link_lines_share_one_deadline():
    """A line every 0.08 s for 0.8 s: a 0.2 s loop over ``lines`` ends after 0.2 s."""
    master, slave = os.openpty()
    tty.setraw(slave)
    link = SerialLink(os.ttyname(slave), "DEV")

    def talk() -> None:
        for _ in range(10):
            os.write(master, b"more\r\n")
            time.sleep(0.08)
    talker = threading.Thread(target=talk)
    try:
        link.open()
        got, start = [], time.monotonic()
        talker.start()
        with pytest.raises(DeviceTimeout, match="DEV: no greeting within"):
            for line in link.lines(0.2, what="greeting"):
                got.append(line)
        assert 0.2 <= time.monotonic() - start < 0.5
        assert 2 <= len(got) <= 4 and set(got) == {"more"}
    finally:
        talker.join()
        link.close()
        os.close(master)
        os.close(slave)


def test_a_simulator_must_define_its_command_set():
    class Half(PtyServer):
        def execute(self, line, ctx) -> None:
            self.send(line)

    with pytest.raises(TypeError, match="abstract methods '?alarm'?, '?reject"):
        Half("unused-link", EventLog(None))  # type: ignore[abstract]


def test_a_vanished_port_is_a_lost_device_whatever_pyserial_raises(monkeypatch):
    """pyserial's ``flush`` on a vanished tty raises ``termios.error`` (not an OSError):
    every port failure is :class:`DeviceDisconnected`, never a traceback."""
    import termios

    master, slave = os.openpty()
    tty.setraw(slave)
    link = SerialLink(os.ttyname(slave), "SMC100", baudrate=57600, xonxoff=True)
    link.open()
    os.close(master)
    os.close(slave)
    port = link._serial
    assert port is not None
    with pytest.raises(termios.error):
        port.flush()  # what the driver would meet
    monkeypatch.setattr(port, "write", lambda data: len(data))  # the write "succeeds"
    with pytest.raises(DeviceDisconnected, match=r"SMC100: serial port .* failed \(error:"):
        link.write(b"1TS\r\n")
    assert not link.is_open


def test_grbl_whatever_the_controller_settings_moves_in_machine_coordinates(sims):
    """A stock controller with a G54 work offset, a G20 startup line, work positions in
    the reports ($10=0) and inches ($13=1), and a G92 set by hand: the slit still goes
    to the planned machine position, read back through WPos + WCO in inches."""
    sim = sims("grbl", *GRBL_FAST, "--dwell-step", "0.005", "--offset", "G54=-50,-20,0",
               "--startup", "G20", "--set", "10=0", "--set", "13=1")
    c = grbl(sim)
    assert c.command("$N") == ["$N0=G20", "$N1="]
    c.command("G92 X1 Y1")  # an offset left by another program
    assert c.move_to({"x": -100.0, "y": -50.5}) == pytest.approx({"x": -100.0, "y": -50.5},
                                                                  abs=0.003)
    assert sim.events("move")[-1]["to"][:2] == [-100.0, -50.5]
    assert c.position() == pytest.approx({"x": -100.0, "y": -50.5}, abs=0.003)
    # what the driver used to send lands elsewhere: work coordinates (WCO = G54 + G92 =
    # -2, -2 mm) in the startup line's inches
    c.command("G20 G90 G0 X-1 Y-1")
    assert sim.events("move")[-1]["to"][:2] == pytest.approx([-27.4, -27.4], abs=1e-3)
    c.connect()  # a reset: G92 cleared; the startup line (G20) runs again after $H
    assert c.command("$H") == [">G20:ok"]  # its echo is accepted, not "unrecognised"
    c.command("G21 G90")
    assert c.move_to({"x": -30.0, "y": -40.0}) == pytest.approx({"x": -30.0, "y": -40.0},
                                                                 abs=0.003)
    assert sim.events("move")[-1]["to"][:2] == [-30.0, -40.0]
    assert c.expose(0.02) == pytest.approx(0.02)
    assert c.is_closed()
    c.close()
    opened, closed = shutter_intervals(sim.events())[-1]
    assert closed - opened == pytest.approx(0.02, abs=0.001)


def test_grbl_dwells_longer_than_its_counter_are_split():
    c = GrblController(SerialLink("/dev/null", "GRBL"), dwell_step=0.05)
    assert c.dwell_lines(0.01) == (["G4 P0.050"], 0.05)
    lines, total = c.dwell_lines(4000.0)  # 80000 steps: one G4 would wrap to 14464
    assert lines == ["G4 P3250.000", "G4 P750.000"] and total == pytest.approx(4000.0)


def test_sc10_close_near_the_end_of_a_shot_never_reopens_it(sims):
    """The simulator's line has a speed (here 10 ms a byte, ~1000 baud, for margins of
    50 ms and more on a loaded machine): a query and the toggle after it take ~180 ms.
    A blind ``ens?`` → ``ens`` begun 160 ms before the end of the opening as the
    controller's echo dates it (~100 ms before it really ends) reaches the controller
    after its timer has closed and disabled the shutter, and re-opens it (the issue's
    reproduction, 3.9 ms at 9600 baud). ``close_shutter`` at the same
    moment lets the timer end the shot: one opening, of the planned length."""
    sim = sims("sc10", "--byte-time", "0.01")
    sh = SC10Shutter(SerialLink(str(sim.link), "SC10", baudrate=9600), timeout=2.0)
    sh.connect()
    for close in ("blind toggle", "close_shutter"):
        sh.prepare(0.5)
        shot = sh.trigger(500)
        time.sleep(max(0.0, shot.latest - 0.16 - time.monotonic()))
        if close == "blind toggle":
            assert sh.query("ens?") == "1"  # still running when asked...
            sh.transact("ens")  # ...but over when the toggle arrives
            time.sleep(0.1)
            sh.shot = None
            sh.close_shutter()  # (ends the re-opened shot)
        else:
            sh.close_shutter()
        assert sh.is_closed()
    sh.close()
    intervals = shutter_intervals(sim.events())
    blind, safe = intervals[:2], intervals[2:]
    assert len(blind) == 2 and blind[0][1] - blind[0][0] == pytest.approx(0.5, abs=1e-3)
    assert len(safe) == 1 and safe[0][1] - safe[0][0] == pytest.approx(0.5, abs=1e-3)


def test_grbl_simulator_wraps_the_dwell_counter_as_the_firmware(sims):
    """``delay_sec`` counts steps in a uint16_t: with 1 ms steps, ``G4 P66`` (66000
    steps) dwells 464 steps, 0.464 s, not 66 s. Why the driver splits long dwells."""
    sim = sims("grbl", *GRBL_FAST, "--dwell-step", "0.001")
    c = grbl(sim, dwell_step=0.001)
    t0 = time.monotonic()
    c.command("G4 P66", timeout=10.0)  # a 66 s dwell would time out here
    assert 0.46 <= time.monotonic() - t0 < 5.0
    lines, total = c.dwell_lines(66.0)
    assert lines == ["G4 P65.000", "G4 P1.000"] and total == pytest.approx(66.0)
    c.close()
