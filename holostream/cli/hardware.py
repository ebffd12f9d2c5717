"""The hardware commands: ``printer show`` and ``expose``; each parses its arguments and
calls :mod:`holostream.api` (the exposure itself: :func:`holostream.hw.expose.run_expose`)."""

from __future__ import annotations

import argparse

from holostream import api


def _cmd_printer_show(args: argparse.Namespace) -> int:
    print(api.printer_toml(args.printer) if args.toml else api.printer_show(args.printer))
    return 0


def _cmd_expose(args: argparse.Namespace) -> int:
    return api.expose(args.frames, args.printer, args.port or (), dry_run=args.dry_run,
                      resume=args.resume, assume_exposed=args.assume_exposed,
                      redo_last=args.redo_last, journal=args.journal, mode=args.mode,
                      separation=args.separation, calibration=args.calibration,
                      display_dir=args.display_dir, serpentine=not args.no_serpentine,
                      progress=not getattr(args, "quiet", False), plate=args.plate,
                      new_plate=args.new_plate, plates=args.plates)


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
    e.add_argument("--mode", choices=["rainbow", "achromatic", "one-step"],
                   help="flat format: rainbow (default) or achromatic; a one-step printer "
                   "([hogels]) has only one-step, one exposure per hogel")
    e.add_argument("--separation", choices=["red", "green", "blue"],
                   help="achromatic mode: the separation to expose (default red); one-step: "
                   "the separation of each hogel's frame (default the laser's colour)")
    e.add_argument("--calibration",
                   help="calibration TOML, merged over the printer's [calibration]")
    e.add_argument("--display-dir", help="directory the display program watches")
    e.add_argument("--no-serpentine", action="store_true",
                   help="every band (one-step: every hogel row) left to right "
                   "(default: alternate directions)")
    e.add_argument("--plate", metavar="ID",
                   help="the plate's identifier (default: made up and printed for a new "
                   "plate; write it on the plate's holder)")
    e.add_argument("--new-plate", action="store_true",
                   help="a fresh plate is in the holder (needed when the printer's last "
                   "plate has exposures under another journal)")
    e.add_argument("--plates", metavar="FILE",
                   help="the plate registry (default PRINTER.plates.jsonl beside the "
                   "printer description)")
    e.set_defaults(func=_cmd_expose)
