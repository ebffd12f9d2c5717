"""Drivers against the simulators, over real pseudo-terminals opened with pyserial."""

from __future__ import annotations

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
    sim = sims("grbl", *GRBL_FAST, "--fault", "error:20@^G90 G0#2")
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
