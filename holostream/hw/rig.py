"""Build the devices of a printer from its description and the serial ports given."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from holostream.errors import ParameterError
from holostream.hw.display import DirectoryDisplay
from holostream.hw.grbl import GrblController
from holostream.hw.job import Rig
from holostream.hw.printer import Printer
from holostream.hw.sc10 import SC10Shutter
from holostream.hw.serialport import SerialLink
from holostream.hw.smc100 import SMC100Stage

BAUD = {"grbl": (115200, False), "sc10": (9600, False), "smc100": (57600, True)}


def controllers(printer: Printer) -> list[str]:
    """The serial controllers the printer needs (``grbl``, ``sc10``, ``smc100``)."""
    names = [printer.devices.stage, printer.devices.shutter]
    return list(dict.fromkeys(names))


def resolve_ports(printer: Printer,
                  given: Mapping[str, str] | Sequence[str] = ()) -> dict[str, str]:
    """Ports per controller: the description's ``[devices] ports``, overridden by ``given``
    (``NAME=PATH`` items, a mapping, or one bare path when one controller is needed)."""
    needed = controllers(printer)
    ports = dict(printer.devices.ports)
    items = given.items() if isinstance(given, Mapping) else None
    if items is None:
        parsed: dict[str, str] = {}
        for item in given:
            name, sep, path = item.partition("=")
            if not sep:
                if len(needed) != 1:
                    raise ParameterError(f"--port {item}: say which controller it is "
                                         f"({', '.join(needed)}=PATH)")
                name, path = needed[0], item
            parsed[name.strip().lower()] = path.strip()
        items = parsed.items()
    for name, path in items:
        if name not in BAUD:
            raise ParameterError(f"--port {name}=…: unknown controller; the printer uses "
                                 f"{', '.join(needed)}")
        ports[name] = path
    missing = [n for n in needed if not ports.get(n)]
    if missing:
        raise ParameterError(f"no serial port for {', '.join(missing)}: give "
                             + " ".join(f"--port {n}=PATH" for n in missing)
                             + " or [devices] ports in the printer description")
    return {n: ports[n] for n in needed}


def build_rig(printer: Printer, ports: Mapping[str, str], display_dir: str | Path) -> Rig:
    """The (not yet connected) devices."""
    d = printer.devices
    links = {name: SerialLink(path, name.upper(), baudrate=BAUD[name][0],
                              xonxoff=BAUD[name][1], reconnect_for=d.reconnect)
             for name, path in ports.items()}
    made: dict[str, object] = {}
    if "grbl" in links:
        made["grbl"] = GrblController(links["grbl"], output=d.grbl_output, power=d.grbl_power,
                                      dwell_step=d.grbl_dwell_step, home=d.grbl_home,
                                      timeout=d.timeout)
    if "sc10" in links:
        made["sc10"] = SC10Shutter(links["sc10"], timeout=d.timeout)
    if "smc100" in links:
        made["smc100"] = SMC100Stage(links["smc100"], d.smc100_addresses, home=d.smc100_home,
                                     timeout=d.timeout)
    display = DirectoryDisplay(display_dir, timeout=d.display_timeout)
    return Rig(stage=made[d.stage], shutter=made[d.shutter], display=display)  # type: ignore[arg-type]
