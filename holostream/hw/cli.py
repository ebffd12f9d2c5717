"""Command-line entry points of the hardware layer: ``printer show`` and ``expose``.

The main CLI hooks these in with :func:`add_cli`; :func:`printer_show` and
:func:`run_expose` are the functions behind them (usable from Python).
``python -m holostream.hw.cli expose …`` runs the same commands standalone.
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from holostream.errors import HolostreamError, ParameterError, StoreError

if TYPE_CHECKING:
    from holostream.store.frames import FrameStore

log = logging.getLogger("holostream.hw")


def printer_show(path: str | Path | None = None) -> str:
    """The derived geometry of a printer description (``None``: the thesis default)."""
    from holostream.hw.printer import load_printer
    from holostream.hw.show import format_printer

    return format_printer(load_printer(path))


def default_journal(frames: str | Path, mode: str) -> Path:
    """``<frames>.<mode>.journal.jsonl`` beside a local frame store; for a store at a URL
    in the current folder (a journal is a local file: it is locked while a job runs)."""
    from holostream.store.location import Location, locate

    p = locate(frames)
    if isinstance(p, Location):
        return Path.cwd() / f"{p.name}.{mode}.journal.jsonl"
    p = p.resolve()
    return p.parent / f"{p.name}.{mode}.journal.jsonl"


def _resume_command(frames: str | Path, printer_toml: str | Path | None,
                    ports: Mapping[str, str], journal: Path, extra: Sequence[str]) -> str:
    words = ["holostream", "expose", str(frames)]
    if printer_toml:
        words += ["--printer", str(printer_toml)]
    for name, path in ports.items():
        words += ["--port", f"{name}={path}"]
    words += [*extra, "--journal", str(journal), "--resume"]
    return " ".join(shlex.quote(w) for w in words)


def run_expose(frames: str | Path, printer_toml: str | Path | None = None,
               ports: Mapping[str, str] | Sequence[str] = (), *, dry_run: bool = False,
               resume: bool = False, assume_exposed: bool = False, redo_last: bool = False,
               journal: str | Path | None = None, mode: str = "rainbow",
               separation: str | None = None, calibration: str | Path | None = None,
               display_dir: str | Path | None = None, serpentine: bool = True,
               progress: bool = True) -> int:
    """``holostream expose``: plan, check, and (unless ``dry_run``) run the exposure job.

    ``separation`` (achromatic mode only; default red) is refused in rainbow mode.
    ``calibration`` is merged over the printer's ``[calibration]``.
    Returns the exit code: 0 done, 2 bad input, 3 a device fault (the job stopped safely),
    4 an interrupted exposure needs ``assume_exposed`` or ``redo_last``. Errors are
    printed as one line on stderr.
    """
    from holostream.hw.job import ExposureJob, Interrupted
    from holostream.hw.journal import Journal, JournalError, JournalLocked
    from holostream.hw.plan import make_plan
    from holostream.hw.printer import load_calibration, load_printer
    from holostream.hw.rig import build_rig, resolve_ports
    from holostream.store.location import is_remote

    job: ExposureJob | None = None
    try:
        if separation is not None and mode != "achromatic":
            raise ParameterError(f"--separation only applies to --mode achromatic (the "
                                 f"{mode} mode exposes every band's own separation)")
        printer = load_printer(printer_toml)
        cal = load_calibration(calibration, printer.calibration) if calibration else None
        store = open_frames(frames)
        plan = make_plan(store, printer, cal, mode=mode, separation=separation or "red",
                         serpentine=serpentine)
        plan.check_travel()
        if journal and is_remote(journal):
            raise ParameterError(f"the journal must be a local file (it is locked while the "
                                 f"job runs), not a URL: {journal}")
        journal_path = Path(journal) if journal else default_journal(frames, mode)
        if dry_run:
            print(plan.summary())
            if journal_path.exists():
                try:
                    with Journal.open(journal_path, repair=False) as j:  # locked: exit 2
                        st = j.state()
                    same = "this plan" if st.plan_digest == plan.digest else "ANOTHER plan"
                    print(f"  journal {journal_path}: {len(st.done)} of {st.exposures} "
                          f"exposures done for {same}"
                          + (f"; exposure {st.pending + 1} awaits a decision"
                             if st.pending is not None else ""))
                except JournalLocked:
                    raise
                except JournalError as exc:
                    print(f"  journal: {exc}")
            print("dry run: the plan fits the stage travel; no device was touched")
            return 0
        chosen = resolve_ports(printer, ports)
        if display_dir is None:
            display_dir = printer.devices.display_dir or (
                journal_path.parent / (journal_path.stem + ".display"))
        extra = ["--mode", mode] + (["--separation", separation] if separation else [])
        if calibration:
            extra += ["--calibration", str(calibration)]
        job = ExposureJob(plan, store, journal_path,
                          lambda: build_rig(printer, chosen, display_dir),
                          resume=resume, assume_exposed=assume_exposed, redo_last=redo_last,
                          progress=progress,
                          resume_command=_resume_command(frames, printer_toml, chosen,
                                                         journal_path, extra))
        result = job.run()  # handles SIGINT and SIGTERM itself while it runs
        if result.exposed:
            print(f"exposed {result.exposed} of {len(plan)}; the plate is complete "
                  f"(journal {result.journal})")
        else:
            print(f"the plate was already complete (journal {result.journal})")
        return 0
    except HolostreamError as exc:
        print(f"holostream: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except (KeyboardInterrupt, Interrupted):
        if job is not None and job.touched:
            what = ("interrupted while the job was stopping; CHECK THE SHUTTER BY HAND and "
                    f"the journal {job.journal_path}")
        elif job is not None and job.journal is not None:
            what = "interrupted before any device was driven; nothing was exposed"
        else:
            what = "interrupted before the job started; no device was touched"
        print(f"holostream: {what}", file=sys.stderr)
        return 130


def open_frames(path: str | Path) -> FrameStore:
    """The frame store at ``path`` (a folder or URL); an interrupted render is refused
    naming its missing views (rather than as "no such frames store")."""
    from holostream.store.frames import KIND, FrameStore, partial_frames_path
    from holostream.store.location import Location, locate
    from holostream.store.volume import interrupted

    final = locate(path)
    if isinstance(final, Location):  # written in place there, marked complete last
        unfinished = interrupted(final, KIND)
    else:
        unfinished = not final.exists() and partial_frames_path(final).exists()
    if unfinished:
        try:
            partial = FrameStore(path, allow_partial=True)
            missing = partial.missing_views()
            total = partial.views
        except (HolostreamError, OSError, ValueError, KeyError):
            missing, total = [], 0
        if missing:
            shown = ", ".join(str(v) for v in missing[:10]) + (", …" if len(missing) > 10
                                                               else "")
            what = f"views {shown} ({len(missing)} of {total}) are missing"
        else:
            what = "it was never published"
        raise StoreError(f"the render is incomplete: {what}; resume the render to finish "
                         "it before exposing", path)
    return FrameStore(path)


# ---------------------------------------------------------------- argparse

def _cmd_printer_show(args: argparse.Namespace) -> int:
    if args.toml:
        from holostream.hw.printer import load_printer, to_toml

        print(to_toml(load_printer(args.printer).to_dict()))
    else:
        print(printer_show(args.printer))
    return 0


def _cmd_expose(args: argparse.Namespace) -> int:
    return run_expose(args.frames, args.printer, args.port or (), dry_run=args.dry_run,
                      resume=args.resume, assume_exposed=args.assume_exposed,
                      redo_last=args.redo_last, journal=args.journal, mode=args.mode,
                      separation=args.separation, calibration=args.calibration,
                      display_dir=args.display_dir, serpentine=not args.no_serpentine,
                      progress=not getattr(args, "quiet", False))


def add_cli(subparsers: argparse._SubParsersAction) -> None:
    """Register ``printer show`` and ``expose`` on the main CLI's subparsers."""
    p = subparsers.add_parser("printer", help="printer descriptions",
                              description="Inspect a printer description (TOML).")
    sub = p.add_subparsers(dest="printer_command", metavar="ACTION", required=True)
    s = sub.add_parser("show", help="print the derived geometry as a table",
                       description="Print the camera track, slit positions, the colour "
                       "bands from the grating equations, stage travel and devices. "
                       "Without a file: the thesis's 100 × 3 mm flat-format printer.")
    s.add_argument("printer", nargs="?", help="printer description (TOML)")
    s.add_argument("--toml", action="store_true",
                   help="print the full description as TOML instead (a starting point)")
    s.set_defaults(func=_cmd_printer_show)

    e = subparsers.add_parser("expose", help="expose a frame store on the printer",
                              description="Plan the exposures of a plate from a frame store "
                              "and run them on the printer, journalled and resumable.")
    e.add_argument("frames", help="frame store (a folder or a URL such as s3://bucket/f.zarr)")
    e.add_argument("--printer", help="printer description (TOML); default: the thesis's")
    e.add_argument("--port", action="append", metavar="NAME=PATH",
                   help="serial port of a controller (grbl, sc10, smc100); repeatable")
    e.add_argument("--dry-run", action="store_true",
                   help="check the plan against the stage travel and estimate its duration")
    e.add_argument("--resume", action="store_true", help="continue a journalled job")
    e.add_argument("--assume-exposed", action="store_true",
                   help="with --resume: count an interrupted exposure as done")
    e.add_argument("--redo-last", action="store_true",
                   help="with --resume: expose an interrupted exposure again")
    e.add_argument("--journal", help="journal file, always local (default "
                   "FRAMES.MODE.journal.jsonl beside FRAMES; for a URL in this folder)")
    e.add_argument("--mode", choices=["rainbow", "achromatic"], default="rainbow")
    e.add_argument("--separation", choices=["red", "green", "blue"],
                   help="achromatic mode only: the separation to expose (default red)")
    e.add_argument("--calibration",
                   help="calibration TOML, merged over the printer's [calibration]")
    e.add_argument("--display-dir", help="directory the display program watches")
    e.add_argument("--no-serpentine", action="store_true",
                   help="every band left to right (default: alternate directions)")
    e.set_defaults(func=_cmd_expose)
