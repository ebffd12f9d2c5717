"""Progress for long stages: a bar with ETA on a terminal, plain log lines otherwise."""

from __future__ import annotations

import logging
import sys
import time
from types import TracebackType

log = logging.getLogger("holostream")


class Progress:
    """``with Progress("ingest", total=n, unit="planes") as p: p.update(1)``."""

    def __init__(self, label: str, total: int, unit: str = "planes",
                 enabled: bool = True) -> None:
        self.label, self.total, self.unit = label, max(int(total), 0), unit
        self.done = 0
        self.enabled = enabled
        self._bar = None
        self._t0 = time.monotonic()
        self._next_log = 0.1
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, desc=label, unit=f" {unit}", file=sys.stderr,
                             leave=False, dynamic_ncols=True)

    def update(self, n: int = 1) -> None:
        self.done += n
        if self._bar is not None:
            self._bar.update(n)
        elif self.enabled and self.total and self.done / self.total >= self._next_log:
            elapsed = time.monotonic() - self._t0
            if elapsed < 2.0:  # short stages: only the closing line
                return
            eta = elapsed * (self.total - self.done) / max(self.done, 1)
            log.info("%s: %d/%d %s (%.0f%%), ETA %.0f s", self.label, self.done, self.total,
                     self.unit, 100.0 * self.done / self.total, eta)
            while self._next_log <= self.done / self.total:
                self._next_log += 0.1

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._bar is not None:
            self._bar.close()
        if exc_type is None and self.enabled:
            log.info("%s: %d %s in %.1f s", self.label, self.done, self.unit,
                     time.monotonic() - self._t0)
