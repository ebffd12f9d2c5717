"""Exposure orchestration, the library behind ``holostream expose`` and ``holostream
printer show``: plan a plate from a frame store, check it, and run the journalled job
on the printer (:func:`run_expose`); the printer's derived geometry as text
(:func:`printer_show`).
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
    from holostream.hw.exposure_plan import make_plan
    from holostream.hw.job import ExposureInterrupted, ExposureJob
    from holostream.hw.journal import Journal, JournalError, JournalLocked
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
        store = open_complete_frames(frames)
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
    return FrameStore(path)
