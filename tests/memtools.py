"""Peak memory of a child process, read from the operating system (``VmHWM``, which the
measured process reads itself as it exits: see :mod:`holostream.memstat` for why not
``ru_maxrss``).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from holostream.memstat import WRAPPER


def run_with_peak(report: Path, *, module: str | None = None, code: str | None = None,
                  args: list[str] = (), timeout: float = 600) -> tuple[int, int, str, str]:
    """Run a module or code in a child; ``(exit code, peak RSS bytes, stdout, stderr)``."""
    kind, target = ("module", module) if module else ("code", code)
    proc = subprocess.run([sys.executable, "-c", WRAPPER, str(report), kind, target, *args],
                          capture_output=True, text=True, timeout=timeout)
    return proc.returncode, json.loads(report.read_text())["peak"], proc.stdout, proc.stderr


def peak_json(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])
