"""``holostream expose`` as a library call: plan, check, and run a plate's exposure job.

:func:`run_expose` takes plain arguments (no argparse: the command line in
:mod:`holostream.cli.hardware` only parses them and calls it) and returns the exit code:
0 done, 2 bad input (files, parameters, a plan outside the devices' limits, a journal
for another plan or held by another job, a port that does not exist or is held by
another program, a plate that already has exposures under another journal), 3 a device
fault (the job stopped safely), 4 an interrupted exposure awaits ``assume_exposed`` or
``redo_last``, 130 interrupted before the job could start. Errors are one line on
stderr; a stopped job adds the exact command(s) to go on, one a line.

A job is tied to a plate (:mod:`holostream.hw.plates`): its identifier is recorded in
the journal and in the printer's plate registry; a new journal on a printer whose last
plate has exposures is refused unless ``new_plate`` says a fresh plate is in the holder.
"""

from __future__ import annotations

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
    from holostream.store.location import is_remote, locate

    p = locate(frames)
    if is_remote(p):
        return Path.cwd() / f"{p.name}.{mode}.journal.jsonl"
    p = p.resolve()
    return p.parent / f"{p.name}.{mode}.journal.jsonl"


def resume_command(frames: str | Path, printer_toml: str | Path | None,
                   ports: Mapping[str, str], journal: Path, extra: Sequence[str]) -> str:
    """The ``holostream expose … --resume`` command line that continues this job."""
    words = ["holostream", "expose", str(frames)]
    if printer_toml:
        words += ["--printer", str(printer_toml)]
    for name, path in ports.items():
        words += ["--port", f"{name}={path}"]
    words += [*extra, "--journal", str(journal), "--resume"]
    return " ".join(shlex.quote(w) for w in words)


def report(exc: HolostreamError) -> None:
    """Print an error as one line on stderr, then the command(s) it names to go on (a
    stopped job's ``commands``), each alone on its line, ready to copy."""
    print(f"holostream: error: {exc}", file=sys.stderr)
    for command in getattr(exc, "commands", ()):
        print(command, file=sys.stderr)


def run_expose(frames: str | Path, printer_toml: str | Path | None = None,
               ports: Mapping[str, str] | Sequence[str] = (), *, dry_run: bool = False,
               resume: bool = False, assume_exposed: bool = False, redo_last: bool = False,
               journal: str | Path | None = None, mode: str | None = None,
               separation: str | None = None, calibration: str | Path | None = None,
               display_dir: str | Path | None = None, serpentine: bool = True,
               progress: bool = True, plate: str | None = None, new_plate: bool = False,
               plates: str | Path | None = None) -> int:
    """Plan, check, and (unless ``dry_run``) run the exposure job of one plate.

    ``frames``: the frame store; ``printer_toml``: the printer description (``None``:
    the thesis's); ``ports``: ``NAME=PATH`` items or a mapping (over ``[devices]
    ports``); ``journal``: default :func:`default_journal`; ``mode``: ``rainbow``
    (default) or ``achromatic`` for a flat-format printer, ``one-step`` (the only one,
    the default) for a one-step printer (``[hogels]``: one exposure per hogel,
    :mod:`holostream.hw.one_step_plan`); ``separation`` (achromatic mode only, default
    red; one-step: default the laser's colour) is refused in rainbow mode;
    ``serpentine``: alternate directions (``False``: every band or hogel row left to
    right); ``calibration`` is merged over the printer's ``[calibration]``. ``plate``:
    the plate's identifier (default: made up and printed for a new plate, the journal's
    on a resume); ``new_plate``: a fresh plate is in the holder (needed when the
    printer's last plate has exposures);
    ``plates``: the plate registry (default beside the printer description, see
    :func:`holostream.hw.plates.registry_path`). Returns the exit code (module doc).
    """
    from holostream.hw.exposure_plan import make_plan
    from holostream.hw.job import ExposureInterrupted, ExposureJob
    from holostream.hw.journal import Journal, JournalError, JournalLocked
    from holostream.hw.one_step_plan import MODE as ONE_STEP
    from holostream.hw.one_step_plan import make_hogel_plan
    from holostream.hw.plates import PlateRegistry, registry_path
    from holostream.hw.printer import OneStepPrinter, load_calibration, load_printer
    from holostream.hw.rig import build_rig, resolve_ports
    from holostream.store.location import is_remote

    job: ExposureJob | None = None
    try:
        printer = load_printer(printer_toml)
        one_step = isinstance(printer, OneStepPrinter)
        if one_step:
            if mode not in (None, ONE_STEP):
                raise ParameterError(f"--mode {mode} is for flat-format printers; "
                                     f"{printer_toml} is a one-step printer ([hogels]): it "
                                     "exposes each hogel once")
            mode = ONE_STEP
        else:
            mode = mode or "rainbow"
            if separation is not None and mode != "achromatic":
                raise ParameterError(f"--separation only applies to --mode achromatic (the "
                                     f"{mode} mode exposes every band's own separation)")
        cal = load_calibration(calibration, printer.calibration) if calibration else None
        store = open_complete_frames(frames)
        if isinstance(printer, OneStepPrinter):
            plan = make_hogel_plan(store, printer, cal, separation=separation,  # type: ignore[arg-type]
                                   serpentine=serpentine)
        else:
            plan = make_plan(store, printer, cal, mode=mode,  # type: ignore[arg-type]
                             separation=separation or "red", serpentine=serpentine)
        plan.check_travel()
        if journal and is_remote(journal):
            raise ParameterError(f"the journal must be a local file (it is locked while the "
                                 f"job runs), not a URL: {journal}")
        journal_path = Path(journal) if journal else default_journal(frames, mode)
        registry = PlateRegistry(Path(plates) if plates else registry_path(printer_toml))
        if dry_run:
            print(plan.summary())
            if journal_path.exists():
                try:
                    with Journal.open(journal_path, repair=False) as j:  # locked: exit 2
                        st = j.state()
                        plate_id = j.header.get("plate")
                    same = "this plan" if st.plan_digest == plan.digest else "ANOTHER plan"
                    print(f"  journal {journal_path}: plate {plate_id or '(none)'}, "
                          f"{len(st.done)} of {st.exposures} exposures done for {same}"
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
        extra = ([] if one_step else ["--mode", mode]) + (
            ["--separation", separation] if separation else [])
        if not serpentine:
            extra += ["--no-serpentine"]
        if calibration:
            extra += ["--calibration", str(calibration)]
        if plates:
            extra += ["--plates", str(plates)]
        job = ExposureJob(plan, store, journal_path,
                          lambda: build_rig(printer, chosen, display_dir),
                          resume=resume, assume_exposed=assume_exposed, redo_last=redo_last,
                          progress=progress, plate=plate, new_plate=new_plate,
                          registry=registry, announce=lambda p, new: print(
                              f"plate {p}" + (" (write it on the plate's holder)" if new
                                              else "") + f", journal {journal_path}",
                              flush=True),
                          resume_command=resume_command(frames, printer_toml, chosen,
                                                        journal_path, extra))
        result = job.run()  # handles SIGINT and SIGTERM itself while it runs
        if result.exposed:
            print(f"exposed {result.exposed} of {len(plan)}; plate {result.plate} is "
                  f"complete (journal {result.journal})")
        else:
            print(f"plate {result.plate} was already complete (journal {result.journal})")
        return 0
    except HolostreamError as exc:
        report(exc)
        return exc.exit_code
    except (KeyboardInterrupt, ExposureInterrupted):
        if job is not None and job.touched:
            what = ("interrupted while the job was stopping; CHECK THE SHUTTER BY HAND and "
                    f"the journal {job.journal_path}")
        elif job is not None and job.journal is not None:
            what = "interrupted before any device was driven; nothing was exposed"
        else:
            what = "interrupted before the job started; no device was touched"
        print(f"holostream: {what}", file=sys.stderr)
        return 130


def open_complete_frames(path: str | Path) -> FrameStore:
    """The frame store at ``path`` (a folder or URL); an interrupted render is refused
    naming its missing views (rather than as "no such frames store")."""
    from holostream.store.frames import KIND, FrameStore, partial_frames_path
    from holostream.store.location import is_remote, locate
    from holostream.store.volume import interrupted

    final = locate(path)
    if is_remote(final):  # written in place there, marked complete last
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
    store = FrameStore(path)
    store.verify_complete()  # a plate is never exposed from holes (missing chunks)
    return store
