"""Running the ``holostream`` command line in-process from tests."""

from __future__ import annotations

import logging
import sys

import pytest

from holostream.cli import main


def run_cli(capsys: pytest.CaptureFixture[str], *args: object,
            level: int = logging.INFO) -> tuple[int, str, str]:
    """``holostream ARGS`` in-process: ``(exit code, stdout, stderr)``, with the
    ``holostream`` log at ``level`` on stderr as the CLI's handler puts it there."""
    capsys.readouterr()
    log = logging.getLogger("holostream")
    handler = logging.StreamHandler(sys.stderr)
    old = log.level
    log.setLevel(level)
    log.addHandler(handler)
    try:
        rc = main([str(a) for a in args])
    except SystemExit as exc:
        rc = int(exc.code or 0)
    finally:
        log.removeHandler(handler)
        log.setLevel(old)
    out, err = capsys.readouterr()
    return rc, out, err
