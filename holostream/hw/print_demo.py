"""The simulated printer, for tests and ``holostream demo --print``.

:class:`SimulatedPrinter` starts the simulators a printer needs (GRBL or SMC100 stage,
GRBL or SC10 shutter, and the display program), each in its own process on a real
pseudo-terminal, and writes a printer description wired to them.
:func:`synthetic_frames` makes a small frame store whose views all differ.
:func:`run_print_demo` exposes a frame store (the demo's, or a synthetic one) on it.
"""

from __future__ import annotations

import logging
import shlex
import signal
import sys
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from holostream.hw.printer import to_toml
from holostream.hw.simulators.process import SimulatorProcess
from holostream.params import HogelGeometry
from holostream.store.frames import FrameStore, FrameWriter

log = logging.getLogger("holostream.hw")

GRBL_FAST = ("--set", "110=600000", "--set", "111=600000", "--set", "120=2000000",
             "--set", "121=2000000", "--homing-time", "0.02")
"""GRBL simulator settings for quick runs: 10 m/s rapids, 2 km/s² (in mm/min, mm/s²)."""
SMC100_FAST = ("--velocity", "10000", "--accel", "2000000", "--homing-time", "0.02",
               "--travel=-160,160")


def synthetic_frames(path: str | Path, views: int = 100, height: int = 24, width: int = 32,
                     background: tuple[float, float, float] = (0.2, 0.1, 0.3)) -> FrameStore:
    """A complete frame store: a disc that moves with the view over a background."""
    writer = FrameWriter(path, views, height, width, band=height,
                         attrs={"render_key": f"synthetic-{views}x{height}x{width}",
                                "background": list(background)}, overwrite=True)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    for v in range(views):
        cx = width * (0.2 + 0.6 * v / max(views - 1, 1))
        disc = ((xx - cx) ** 2 + (yy - height / 2) ** 2 <= (height / 3) ** 2)
        coverage = disc.astype(np.float32) * 0.9
        colour = np.stack([coverage * (0.5 + 0.5 * xx / width), coverage * 0.6,
                           coverage * (1.0 - yy / height)], axis=-1).astype(np.float32)
        writer.write(slice(v, v + 1), slice(0, height), colour[None], coverage[None])
    return writer.publish()


def synthetic_hogel_frames(path: str | Path, hogels: HogelGeometry,
                           background: tuple[float, float, float] = (0.2, 0.1, 0.3),
                           attrs: Mapping[str, Any] | None = None) -> FrameStore:
    """A complete store of hogel frames as the renderer writes them for a one-step
    printer (``attrs["camera"]["kind"] = "hogel"``, ``grid = [rows, columns]``,
    ``hogels``; frame ``V = r · columns + c``, ``n_v × n_h`` pixels): in hogel ``(r, c)``
    a disc whose place depends on the hogel's column and row, so every frame differs.
    ``attrs`` are merged over those (a test's wrong grid)."""
    (nh, nv), rows, columns = hogels.directions, hogels.rows, hogels.columns
    writer = FrameWriter(path, hogels.count, nv, nh, band=nv,
                         attrs={"render_key": f"synthetic-hogels-{rows}x{columns}x{nv}x{nh}",
                                "background": list(background), "camera": {"kind": "hogel"},
                                "grid": [rows, columns], "hogels": hogels.to_dict(),
                                **(attrs or {})}, overwrite=True)
    yy, xx = np.mgrid[0:nv, 0:nh].astype(np.float32)
    for r in range(rows):
        for c in range(columns):
            cx = nh * (0.2 + 0.6 * c / max(columns - 1, 1))
            cy = nv * (0.2 + 0.6 * r / max(rows - 1, 1))
            disc = (xx - cx) ** 2 + (yy - cy) ** 2 <= (min(nh, nv) / 4) ** 2
            coverage = disc.astype(np.float32) * 0.9
            colour = np.stack([coverage * (0.5 + 0.5 * xx / nh), coverage * 0.6,
                               coverage * (1.0 - yy / nv)], axis=-1).astype(np.float32)
            v = r * columns + c
            writer.write(slice(v, v + 1), slice(0, nv), colour[None], coverage[None])
    return writer.publish()


class SimulatedPrinter:
    """Simulators for a printer plus its description (``printer_path``).

    ``faults`` maps a simulator name (``grbl``, ``sc10``, ``smc100``) to ``--fault``
    specifications. ``exposure`` is the calibration (s) for red, green, blue. With
    ``hogels`` (a ``[hogels]`` table) the printer is a one-step printer instead: its
    calibration is ``exposure[0]`` per hogel; ``optics`` its ``[optics]`` table.
    """

    def __init__(self, workdir: str | Path, *, stage: str = "grbl", shutter: str = "grbl",
                 views: int = 100, exposure: tuple[float, float, float] = (0.01, 0.015, 0.02),
                 settle: float = 0.0, dwell_step: float = 0.005,
                 display_size: tuple[int, int] = (32, 24), timeout: float = 0.3,
                 faults: Mapping[str, Sequence[str]] | None = None,
                 stage_override: Mapping[str, Mapping[str, float]] | None = None,
                 sim_args: Mapping[str, Sequence[str]] | None = None,
                 hogels: Mapping[str, Any] | None = None,
                 optics: Mapping[str, Any] | None = None) -> None:
        self.workdir = Path(workdir)
        self.hogels = dict(hogels) if hogels is not None else None
        self.optics = dict(optics or {})
        self.stage, self.shutter = stage, shutter
        self.views, self.exposure, self.settle = views, exposure, settle
        self.dwell_step, self.display_size, self.timeout = dwell_step, display_size, timeout
        self.faults = {k: list(v) for k, v in (faults or {}).items()}
        self.stage_override = stage_override or {}
        self.sim_args = {k: list(v) for k, v in (sim_args or {}).items()}
        """Extra simulator options per simulator (after the fast defaults)."""
        self.sims: dict[str, SimulatorProcess] = {}
        self.printer_path = self.workdir / "printer.toml"

    # ------------------------------------------------------------ simulators

    def _args(self, name: str, faults: Sequence[str]) -> list[str]:
        fault_args = [a for f in faults for a in ("--fault", f)]
        extra = self.sim_args.get(name, [])
        if name == "grbl":
            return [*GRBL_FAST, "--dwell-step", str(self.dwell_step), *extra, *fault_args]
        if name == "smc100":
            return [*SMC100_FAST, "--addresses", "1,2", *extra, *fault_args]
        return [*extra, *fault_args]

    def start(self, name: str, faults: Sequence[str] | None = None,
              wait: bool = True) -> SimulatorProcess:
        """(Re)start one simulator; ``faults`` replaces its fault list."""
        if faults is not None:
            self.faults[name] = list(faults)
        if name in self.sims:
            self.sims[name].stop()
        sim = SimulatorProcess(name, self.workdir, *self._args(name, self.faults.get(name, [])))
        self.sims[name] = sim.launch()
        return sim.wait_ready() if wait else sim

    def controllers(self) -> list[str]:
        return list(dict.fromkeys([self.stage, self.shutter]))

    def __enter__(self) -> SimulatedPrinter:
        self.workdir.mkdir(parents=True, exist_ok=True)
        try:
            for name in self.controllers():
                self.start(name, wait=False)
            self.sims["display"] = SimulatorProcess("display", self.workdir).launch()
            for sim in self.sims.values():
                sim.wait_ready()
        except BaseException:
            self.stop()
            raise
        self.write_printer()
        return self

    def stop(self) -> None:
        for sim in self.sims.values():
            sim.stop()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    # ------------------------------------------------------------ description

    def printer_dict(self) -> dict[str, Any]:
        red, green, blue = self.exposure
        if self.stage == "grbl":
            stage = {"x": {"min": -320.0, "max": 0.0, "origin": -160.0, "rate": 10000.0,
                           "acceleration": 2e6},
                     "y": {"min": -254.0, "max": 0.0, "origin": -127.0, "rate": 10000.0,
                           "acceleration": 2e6}}
        else:
            stage = {"x": {"min": -160.0, "max": 160.0, "origin": 0.0, "rate": 10000.0,
                           "acceleration": 2e6, "steps_per_mm": 10000.0},
                     "y": {"min": -160.0, "max": 160.0, "origin": 0.0, "rate": 10000.0,
                           "acceleration": 2e6, "steps_per_mm": 10000.0}}
        for axis, values in self.stage_override.items():
            stage[axis].update(values)
        ports = {name: str(self.sims[name].link) if name in self.sims
                 else str(self.workdir / f"{name}.tty") for name in self.controllers()}
        devices = {"stage": self.stage, "shutter": self.shutter, "ports": ports,
                   "timeout": self.timeout, "reconnect": 0.5,
                   "grbl_dwell_step": self.dwell_step,
                   "display_dir": str(self.workdir / "display.dir"),
                   "display_size": list(self.display_size), "display_timeout": 2.0,
                   "display_latency": 0.002}
        if self.hogels is not None:
            return {"hogels": self.hogels, **({"optics": self.optics} if self.optics else {}),
                    "devices": devices,
                    "calibration": {"exposure": red, "settle": self.settle}, "stage": stage}
        return {
            "geometry": {"views": self.views, "slit_width": 3.0, "magnification": 1.3,
                         "viewing_distance": 500.0, "h2_width": 254.0},
            "devices": devices,
            "calibration": {"exposure": {"red": red, "green": green, "blue": blue},
                            "settle": self.settle},
            "stage": stage,
        }

    def write_printer(self) -> Path:
        """Write the description, headed by the commands that bring its simulators back
        (the ports exist only while they run)."""
        lines = ["# A printer wired to simulators. They run only as long as the program that",
                 "# started them (holostream demo --print, a test): once it has finished, the",
                 "# ports below no longer exist. To reuse this file, start the simulators",
                 "# again on the same paths (docs/hardware.md, \"Running a job by hand\"):"]
        for name in [*self.controllers(), "display"]:
            sim = self.sims.get(name) or SimulatorProcess(
                name, self.workdir, *([] if name == "display"
                                      else self._args(name, self.faults.get(name, []))))
            lines.append("#   " + shlex.join(["python", *sim.command()[1:]]) + " &")
        text = "\n".join(lines) + "\n\n" + to_toml(self.printer_dict())
        self.printer_path.write_text(text, encoding="utf-8")
        return self.printer_path

    # ------------------------------------------------------------ what happened

    def physical_exposures(self) -> list[Any]:
        from holostream.hw.simulators.analysis import physical_exposures

        shutter = self.sims[self.shutter].events()
        stage = self.sims[self.stage].events()
        axes = {1: "x", 2: "y"} if self.stage == "smc100" else None
        return physical_exposures(shutter, stage, self.sims["display"].events(), axes)


def run_print_demo(out: str | Path, frames: str | Path | None = None,
                   progress: bool = True) -> int:
    """Expose ``frames`` (default: the demo's ``out/frames.zarr`` if there is one, else a
    synthetic 100-view store) on simulated GRBL and display processes in ``out``; prints
    what the simulators recorded. Returns the exit code."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if frames is None and (out / "frames.zarr").is_dir():
        frames = out / "frames.zarr"
    if frames is None:
        frames = out / "synthetic-frames.zarr"
        synthetic_frames(frames, views=100)
    store = FrameStore(frames)
    store.verify_complete()
    # SIGTERM before (or after) the job: stop the simulators on the way out (the job
    # handles SIGTERM itself while it runs); after a SIGKILL they exit on their own
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _terminated)
    try:
        return _print_demo(out, frames, store, progress)
    except _Terminated:
        print("holostream: demo --print terminated; the simulators were stopped",
              file=sys.stderr)
        return 143
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


class _Terminated(BaseException):
    """SIGTERM outside the exposure job."""


def _terminated(signum: int, frame: Any) -> None:
    raise _Terminated()


def _print_demo(out: Path, frames: str | Path, store: FrameStore, progress: bool) -> int:
    from holostream.hw.expose import run_expose

    with SimulatedPrinter(out / "printer-sim", views=store.views, exposure=(0.05, 0.05, 0.05),
                          settle=0.005, dwell_step=0.05,
                          display_size=(64, 48)) as printer:
        journal = out / "demo.journal.jsonl"
        if journal.exists():
            journal.unlink()
        code = run_expose(frames, printer.printer_path, journal=journal, progress=progress)
        seen = printer.physical_exposures()
    if code == 0:
        moved = sum(1 for e in seen if e.moved)
        print(f"simulators recorded {len(seen)} shutter openings, {moved} while moving; "
              f"printer {printer.printer_path}, journal {journal}")
    return code
