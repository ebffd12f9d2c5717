"""Memory of a process as the operating system counts it: the peak (``VmHWM``) for the
memory tests and benchmarks (tests/memtools.py, scripts/bench_scale.py), the current RSS
and glibc's malloc settings for the stages that plan within ``--memory-limit``. Light
to import (no numba, no zarr).

``ru_maxrss`` of a child started from a large process (pytest after many tests) includes
the parent's resident memory at fork time (Linux keeps the old image's peak at exec), so
it over-reports. ``VmHWM`` in ``/proc/PID/status`` is the high-water mark of the
process's current address space, which exec starts afresh.
"""

from __future__ import annotations

import ctypes
import os


def vmhwm(pid: int | str = "self") -> int:
    """``VmHWM`` of a process in bytes; 0 if it is gone (or not on Linux)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def current_rss() -> int:
    """This process's resident set size in bytes."""
    import psutil

    return int(psutil.Process().memory_info().rss)


def process_age() -> float:
    """Seconds since this process started, to the clock tick (10 ms): ``/proc/uptime``
    less the start time in ``/proc/self/stat`` (field 22, ticks after boot); 0 if not on
    Linux. In a new process, its interpreter start-up and imports so far."""
    try:
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        with open("/proc/self/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()  # after the command's name
        return max(0.0, uptime - int(fields[19]) / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return 0.0


def process_base(allowance: int, floor: int = 0) -> int:
    """The planners' one model of the process's own memory (ingest, gradient/classify,
    render): its resident set now plus ``allowance`` for what the running stage adds
    beyond the buffers it plans (event loops, scheduler, heap slack), at least
    ``floor``. Each planner adds only what is specific to its stage."""
    return max(floor, current_rss() + allowance)


def set_malloc(arenas: int, mmap_threshold: int, trim_threshold: int) -> bool:
    """Set glibc's malloc: at most ``arenas`` heaps, buffers from ``mmap_threshold``
    bytes up mmapped (returned to the OS when freed), heap trimmed above
    ``trim_threshold`` bytes free. Call before threads start; False if not glibc."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        return all([libc.mallopt(-8, arenas),  # M_ARENA_MAX
                    libc.mallopt(-3, mmap_threshold),  # M_MMAP_THRESHOLD
                    libc.mallopt(-1, trim_threshold)])  # M_TRIM_THRESHOLD
    except (OSError, AttributeError):
        return False


#: runs a module (``module NAME ARGS``) or code (``code TEXT ARGS``) as __main__ and, as
#: it exits, writes ``{"peak": VmHWM bytes, "cpu": user + system seconds}`` (JSON) to the
#: file named first: ``python -c WRAPPER REPORT KIND TARGET ARGS...``
WRAPPER = r"""
import runpy, sys
report, kind, target, *rest = sys.argv[1:]
try:
    if kind == "module":
        sys.argv = [target, *rest]
        runpy.run_module(target, run_name="__main__")
    else:
        sys.argv = ["-c", *rest]
        exec(compile(target, "<child>", "exec"), {"__name__": "__main__"})
finally:
    import json, os
    from holostream.memstat import vmhwm
    t = os.times()
    with open(report, "w") as f:
        f.write(json.dumps({"peak": vmhwm(), "cpu": t.user + t.system}))
"""
