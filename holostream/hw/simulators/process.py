"""Run a simulator in its own process and read its event log (for tests and demos).

``with SimulatorProcess("grbl", workdir, "--set", "110=60000") as sim: sim.link`` starts
``python -m holostream.hw.simulators.grbl --pty-link … --log …``, waits until its port
exists, and stops it (SIGTERM, then SIGKILL) on exit.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from types import TracebackType
from typing import Any


class SimulatorProcess:
    """One simulator process; ``link`` is the serial port path to open."""

    def __init__(self, device: str, workdir: str | Path, *args: str,
                 name: str | None = None) -> None:
        self.device = device
        self.name = name or device
        self.workdir = Path(workdir)
        self.args = [str(a) for a in args]
        self.link = self.workdir / (f"{self.name}.dir" if device == "display"
                                    else f"{self.name}.tty")
        self.log = self.workdir / f"{self.name}.events.jsonl"
        self.stderr = self.workdir / f"{self.name}.stderr"
        self.process: subprocess.Popen[bytes] | None = None
        self._ready_before = 0

    def command(self) -> list[str]:
        if self.device == "display":
            return [sys.executable, "-m", "holostream.hw.simulators.display",
                    "--dir", str(self.link), "--log", str(self.log), *self.args]
        return [sys.executable, "-m", f"holostream.hw.simulators.{self.device}",
                "--pty-link", str(self.link), "--log", str(self.log), *self.args]

    def launch(self) -> SimulatorProcess:
        """Start the process without waiting (see :meth:`wait_ready`)."""
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._ready_before = len(self.events("ready"))  # a restart appends to the same log
        with open(self.stderr, "ab") as err:
            self.process = subprocess.Popen(self.command(), stdin=subprocess.DEVNULL,
                                            stdout=subprocess.DEVNULL, stderr=err,
                                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        return self

    def wait_ready(self, timeout: float = 20.0) -> SimulatorProcess:
        """Wait until the simulator's port exists."""
        assert self.process is not None
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"simulator {self.name} exited: "
                                   f"{self.stderr.read_text()[-2000:]}")
            if len(self.events("ready")) > self._ready_before:
                return self
            time.sleep(0.005)
        self.stop()
        raise RuntimeError(f"simulator {self.name} did not start within {timeout:g} s")

    def start(self, timeout: float = 20.0) -> SimulatorProcess:
        return self.launch().wait_ready(timeout)

    def events(self, kind: str | None = None) -> list[dict[str, Any]]:
        """The event log so far (optionally only events of one kind)."""
        if not self.log.exists():
            return []
        out = []
        for line in self.log.read_text(encoding="utf-8").splitlines():
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue
            if kind is None or record.get("event") == kind:
                out.append(record)
        return out

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def stop(self) -> None:
        if self.process is None:
            return
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)
        self.process = None

    def __enter__(self) -> SimulatorProcess:
        return self.start() if self.process is None else self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
