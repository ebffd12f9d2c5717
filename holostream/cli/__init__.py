"""The ``holostream`` command line: parses arguments, calls :mod:`holostream.api`, prints.

Commands live in :mod:`.stages` (demo, ingest, info, gradient, classify, render, plan),
:mod:`.outputs` (export, composite, view) and :mod:`.hardware` (printer show, expose);
none imports the engine's packages (store, raycast, hw, outputs) directly. Every user
error is a :class:`~holostream.errors.HolostreamError`, printed as one line without a
traceback; the exit code is non-zero (2 for bad input or parameters).
"""

from __future__ import annotations

import argparse
import gc
import logging
import re
import signal
import sys
import warnings
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

from holostream import __version__
from holostream.cli import hardware, outputs, stages
from holostream.errors import HolostreamError, ParameterError

log = logging.getLogger("holostream")

COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [
    *stages.COMMANDS, outputs.add_cli, hardware.add_cli]


class UsageError(ParameterError):
    """A command line argparse cannot parse; :func:`main` prints it as one line (argparse
    would print the whole usage first)."""

    def __init__(self, prog: str, message: str) -> None:
        self.prog, self.message = prog, message
        super().__init__(f"{prog}: {message}")

    def line(self, argv: Sequence[str]) -> str:
        """The one-line message; an option whose value starts with ``-`` (``--resize
        -5x10``: argparse takes ``-5x10`` for an option) is told to use ``=``."""
        text = self.message
        m = re.match(r"argument (\S+): expected one argument", text)
        if m:
            for name in m.group(1).split("/"):
                if name in argv:
                    i = list(argv).index(name)
                    if i + 1 < len(argv) and argv[i + 1].startswith("-"):
                        text += (f" (a value that starts with '-' must be joined with '=': "
                                 f"{name}={argv[i + 1]})")
                        break
        return f"{self.prog}: error: {text}; see {self.prog} --help"


class _Parser(argparse.ArgumentParser):
    """argparse with one-line usage errors (raised as :class:`UsageError`)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(self.prog, message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="holostream", description="Medical scans to holographic stereogram views.")
    parser.add_argument("--version", action="version", version=f"holostream {__version__}")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress or summaries")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    # -q / -v also after the command ("holostream render ... -q")
    common = _Parser(add_help=False)
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS)
    add_parser = sub.add_parser

    def with_common(*args: Any, **kwargs: Any) -> argparse.ArgumentParser:
        kwargs["parents"] = [common, *kwargs.get("parents", [])]
        return add_parser(*args, **kwargs)

    sub.add_parser = with_common  # type: ignore[method-assign]
    for add in COMMANDS:
        add(sub)
    return parser


def _terminate(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:
        print(exc.line(argv), file=sys.stderr)
        return exc.exit_code
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING if args.quiet
                        else logging.INFO, format="%(message)s", stream=sys.stderr)
    for noisy in ("distributed", "bokeh", "tornado", "asyncio", "botocore", "aiobotocore",
                  "s3fs", "fsspec"):
        logging.getLogger(noisy).setLevel(logging.DEBUG if args.verbose else logging.ERROR)
    signal.signal(signal.SIGTERM, _terminate)  # stop as cleanly as on Ctrl-C
    # a Ctrl-C that lands inside zarr's event loop can leave a coroutine unawaited; its
    # warning, printed as the interpreter exits, would bury the one-line message
    warnings.filterwarnings("ignore", message="coroutine .* was never awaited",
                            category=RuntimeWarning)
    try:
        return int(args.func(args) or 0)
    except HolostreamError as exc:
        print(f"holostream: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("holostream: interrupted; nothing incomplete was left behind", file=sys.stderr)
        return 130


def run() -> NoReturn:
    """The ``holostream`` process: :func:`main`, then exit with its code. The objects
    left at exit are frozen out of the interpreter's last garbage collection
    (``gc.freeze``): numba's compiler state and the imported modules made it take
    ~0.4-0.6 s of a render's process (docs/perf-notes.md, issue 16); atexit handlers
    and the objects freed by reference counting are finalised as before."""
    code = main()
    gc.freeze()
    sys.exit(code)
