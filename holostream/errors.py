"""The one error family that users can cause (bad files, bad parameters, full disks).

The CLI prints a :class:`HolostreamError` as a single line, without a traceback, and
exits with :attr:`HolostreamError.exit_code`.
"""

from __future__ import annotations

from pathlib import Path


class HolostreamError(Exception):
    """An error the user can act on. ``str(err)`` is one line naming what and where."""

    exit_code = 2

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        self.path = None if path is None else str(path)
        text = message if self.path is None else f"{self.path}: {message}"
        super().__init__(" ".join(text.split()))


class InputError(HolostreamError):
    """A scan file or folder that cannot be read as a volume."""


class StoreError(HolostreamError):
    """A store that is missing, incomplete, foreign, stale or unwritable."""


class ReadOnlyStoreError(StoreError):
    """A store that must be written (a derived array made) but cannot be."""


class ParameterError(HolostreamError):
    """A parameter or configuration value that makes no sense."""


class Interrupted(HolostreamError):
    """A stage stopped by Ctrl-C; the message says how to resume."""

    exit_code = 130
