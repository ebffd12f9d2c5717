"""The task log, a diagnostic of resumable stages: with ``HOLOSTREAM_TASK_LOG=FILE`` in
the environment, every ingest, render step and chain write that runs appends one line
to FILE (``ingest planes 0``, ``step v00000-00004_y00000-00012 15``), so that what a
resumed or recovered run recomputed can be counted (README, "Resuming"). Unset, it
costs one dictionary lookup a task."""

from __future__ import annotations

import os

#: the environment variable naming the task log file
TASK_LOG = "HOLOSTREAM_TASK_LOG"


def log_task(line: str) -> None:
    """Append ``line`` to the task log, if one is set."""
    path = os.environ.get(TASK_LOG)
    if path:
        with open(path, "a") as f:
            f.write(f"{line}\n")
