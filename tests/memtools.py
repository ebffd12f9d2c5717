"""Peak memory of a child process, read from the operating system.

``ru_maxrss`` of a child started from a large process (pytest after many tests) includes
the parent's resident memory at fork time (Linux keeps the old image's peak at exec), so
it over-reports. ``VmHWM`` in ``/proc/self/status`` is the high-water mark of the
process's current address space, which exec starts afresh: the measured process reads
it itself as it exits.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

#: runs a module (or code) as __main__ and reports VmHWM to the file named in argv[1]
WRAPPER = r"""
import runpy, sys
report, kind, target, *rest = sys.argv[1:]
def peak():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
try:
    if kind == "module":
        sys.argv = [target, *rest]
        runpy.run_module(target, run_name="__main__")
    else:
        sys.argv = ["-c", *rest]
        exec(compile(target, "<child>", "exec"), {"__name__": "__main__"})
finally:
    with open(report, "w") as f:
        f.write(str(peak()))
"""


def run_with_peak(report: Path, *, module: str | None = None, code: str | None = None,
                  args: list[str] = (), timeout: float = 600) -> tuple[int, int, str, str]:
    """Run a module or code in a child; ``(exit code, peak RSS bytes, stdout, stderr)``."""
    kind, target = ("module", module) if module else ("code", code)
    proc = subprocess.run([sys.executable, "-c", WRAPPER, str(report), kind, target, *args],
                          capture_output=True, text=True, timeout=timeout)
    return proc.returncode, int(report.read_text()), proc.stdout, proc.stderr


def peak_json(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])
