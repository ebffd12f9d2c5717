"""The Python API of holostream: one function per stage, re-exported from
:mod:`holostream` (``import holostream as h; h.render(...)``).

Each takes paths (local folders or fsspec URLs) and either a parameter object from
:mod:`holostream.params` or plain keyword arguments; the ``holostream`` command line is a
thin layer over these. A stage run::

    import holostream as h

    h.ingest("head.nii.gz", "head.zarr")
    h.classify("head.zarr", h.classify_params(preset="thesis-skull"))
    params, _ = h.render_params(preset="thesis-skull", views=100)
    frames = h.render("head.zarr", "frames.zarr", params)
    h.export("frames.zarr", "gif", "head.gif")
    h.view("frames.zarr", "viewer")

Errors a user can cause are :class:`~holostream.errors.HolostreamError` (one line naming
the file and the problem).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from holostream.errors import ParameterError
from holostream.params import (
    ClassifyParams,
    DisplayGeometry,
    Execution,
    GradientParams,
    HogelGeometry,
    IngestParams,
    PrinterGeometry,
    RenderParams,
    classify_params,
    gradient_params,
    ingest_params,
)
from holostream.params import render_params as _render_params

if TYPE_CHECKING:
    from holostream.outputs.postprocess import PostParams
    from holostream.raycast.derive import ClassifyResult
    from holostream.store.frames import FrameStore
    from holostream.store.volume import VolumeStore

log = logging.getLogger("holostream")

__all__ = [
    "ClassifyParams", "DisplayGeometry", "Execution", "GradientParams", "IngestParams",
    "PrinterGeometry", "RenderParams", "classify", "classify_params", "composite", "demo",
    "display_names", "export", "export_formats", "expose", "gradient", "gradient_params",
    "histogram_png", "info", "ingest", "ingest_params", "load_display",
    "load_printer_geometry", "open_frames", "open_volume", "parse_byte_size",
    "parse_image_size", "plan",
    "post_choices", "post_params", "print_demo", "printer_show", "printer_toml",
    "quilt_displays", "quilt_summary",
    "render", "render_params", "sigterm_as_interrupt", "view",
]


# ---------------------------------------------------------------- ingest and stores

def ingest(src: str | Path, out: str | Path, params: IngestParams | None = None, *,
           overwrite: bool = False, restart: bool = False, progress: bool = True,
           memory_limit: int | None = None, workers: int | None = None,
           scheduler: str | None = None) -> VolumeStore:
    """Read a scan (DICOM folder, NIfTI, MetaImage, raw, raw slices, TIFF, HDF5, npy,
    Zarr), preprocess it plane by plane and write the volume store ``out``.

    ``params`` (see :func:`holostream.params.ingest_params`) says how to read, preprocess
    and compress; ``memory_limit`` bytes bound each process (planned, or refused with the
    minimum); ``workers`` runs on a local Dask cluster of that many processes,
    ``scheduler`` on a running one. An interrupted ingest resumes (``restart`` discards
    it). Returns the store."""
    from holostream.store.ingest import ingest as run

    p = params or IngestParams(None, None)
    return run(src, out, reader=p.reader, preprocess=p.preprocess, overwrite=overwrite,
               compressor=p.compressor, progress=progress, restart=restart,
               workers=workers, scheduler=scheduler, memory_limit=memory_limit)


def open_volume(store: str | Path) -> VolumeStore:
    """A volume store to read (``read_plane``, ``read_band``, its arrays and keys)."""
    from holostream.store.volume import open_volume as open_store

    return open_store(store)


def open_frames(frames: str | Path) -> FrameStore:
    """A frame store to read (``color``, ``coverage``, ``flatten(view)``, attributes)."""
    from holostream.store.frames import open_frames as open_store

    return open_store(frames)


def info(store: str | Path, *, as_json: bool = False) -> str:
    """The facts of a volume store as text (shape, spacing, orientation, histogram,
    derived arrays and whether they are current), or as JSON."""
    from holostream.info import format_info, info_dict
    from holostream.store.volume import open_volume

    volume = open_volume(store)
    return json.dumps(info_dict(volume), indent=2) if as_json else format_info(volume)


def histogram_png(store: str | Path, png: str | Path) -> Path:
    """Write the value histogram of a volume store as a PNG; returns its path."""
    from holostream.info import plot_histogram
    from holostream.store.volume import open_volume

    if Path(png).suffix.lower() != ".png":
        raise ParameterError("--plot must name a .png file", png)
    try:
        return Path(plot_histogram(open_volume(store), png))
    except OSError as exc:
        raise ParameterError(f"cannot write the plot: {exc.strerror or exc}", png) from None


# ---------------------------------------------------------------- gradient, classify

def gradient(store: str | Path, params: GradientParams | None = None, *,
             force: bool = False, progress: bool = True,
             execution: Execution | None = None) -> bool:
    """Write the gradient volume (value per mm, SPEC §2) of a store unless a current one
    with these parameters exists (``force`` recomputes). Returns whether it was
    computed."""
    from holostream.raycast.derive import compute_gradient

    done, _ = compute_gradient(store, params, force=force, progress=progress,
                               execution=execution or Execution())
    return done


def classify(store: str | Path, params: ClassifyParams, *,
             gradient: GradientParams | None = None, force: bool = False,
             progress: bool = True, execution: Execution | None = None) -> ClassifyResult:
    """Write ``opacity``, ``occupancy`` and ``plane_max`` for the mapping ``params``
    (SPEC §3), computing the gradient first if missing or stale. With
    ``params.shard_rows`` the gradient is stored in the same row chunks (a render's bands
    then decode only their rows). Returns the g_ref used and what was recomputed."""
    from holostream.raycast.derive import classify as run
    from holostream.raycast.derive import stored_gradient_params

    if gradient is None and params.shard_rows is not None:
        gradient = dataclasses.replace(stored_gradient_params(store),
                                       shard_rows=params.shard_rows)
    return run(store, params, gradient, force=force, progress=progress,
               execution=execution or Execution())


# ---------------------------------------------------------------- render

def load_printer_geometry(path: str | Path) -> PrinterGeometry:
    """The camera track of a printer description (TOML, docs/hardware.md)."""
    from holostream.hw.printer import Printer, load_printer

    printer = load_printer(path)
    if not isinstance(printer, Printer):  # a one-step printer: hogel cameras, no track
        raise ParameterError("is a one-step printer ([hogels]): it has hogel cameras, not "
                             "a flat-format camera track ([geometry])", path)
    return printer.geometry


def one_step_hogels(path: str | Path) -> HogelGeometry | None:
    """The hogels of a one-step printer description (its ``[hogels]`` table), or None for
    a flat-format printer's; the whole description is read and checked
    (:func:`holostream.hw.printer.load_printer`)."""
    from holostream.hw.printer import OneStepPrinter, load_printer

    printer = load_printer(path)
    return printer.hogels if isinstance(printer, OneStepPrinter) else None


def display_names() -> tuple[str, ...]:
    """The built-in display descriptions :func:`render_params` takes by name
    (``holostream/displays/*.toml``)."""
    from holostream.displays import DISPLAY_NAMES

    return DISPLAY_NAMES


def load_display(source: str | Path) -> DisplayGeometry:
    """A display description (a TOML file with a ``[display]`` table, or a built-in's
    name, :func:`display_names`)."""
    from holostream.displays import load_display as load

    return load(source)


def render_params(preset: str | None = None, config: str | Path | None = None, *,
                  printer: PrinterGeometry | str | Path | None = None,
                  views: int | None = None,
                  display: DisplayGeometry | str | Path | None = None, **flags: Any
                  ) -> tuple[RenderParams, ClassifyParams | None]:
    """``(RenderParams, ClassifyParams or None)`` from preset ⊕ config ⊕ ``flags``
    (:func:`holostream.params.render_params`); ``printer`` may be a printer description
    file, whose camera track is used, or a one-step printer's (a ``[hogels]`` table),
    whose hogels give the hogel camera. ``display`` (a display description file, a
    built-in's name such as ``"looking-glass-portrait"``, or a
    :class:`~holostream.params.DisplayGeometry`) gives its perspective views across its
    view cone (``width`` then sets the view width; the views, the camera and a grid come
    from the display). Framing flags: ``scale`` (mm of plate per mm of
    object, or ``"fit"``: the largest that shows the whole object in every view) and
    ``supersample`` (rays a column, box-filtered), e.g.
    ``render_params("thesis-skull", scale="fit", supersample=2)``."""
    if display is not None:
        if views is not None or flags.get("grid") is not None or \
                flags.get("camera") not in (None, "perspective"):
            raise ParameterError("--display sets the views and the camera (its perspective "
                                 "views across its view cone); drop --views and --camera")
        flags["display"] = display if isinstance(display, DisplayGeometry) else \
            load_display(display)
        flags.pop("camera", None)
    if printer is not None and not isinstance(printer, PrinterGeometry):
        hogels = one_step_hogels(printer)
        if hogels is not None:
            from holostream.raycast.rays import check_hogel_field

            check_hogel_field(hogels, printer)  # before any work, naming the file
            flags["hogels"] = hogels
            printer = None
        else:
            printer = load_printer_geometry(printer)
    return _render_params(preset, config, printer=printer, views=views, **flags)


def render(store: str | Path, out: str | Path, params: RenderParams | None = None, *,
           classify_params: ClassifyParams | None = None, memory_limit: int | None = None,
           init_from: str | Path | None = None, overwrite: bool = False,
           restart: bool = False, progress: bool = True, view_group: int | None = None,
           band_rows: int | None = None, workers: int | None = None,
           scheduler: str | None = None) -> FrameStore:
    """Render every view of a stereogram (or a turntable) in one streaming sweep per view
    group, from a classified volume store into the frame store ``out``.

    Parameters
    ----------
    store, out : volume store to read, frame store to write (folders or URLs).
    params : cameras (printer geometry or turntable), sampling, shading (SPEC §4-6),
        framing: ``params.scale`` renders the scene at that scale (the volume's spacing
        times S in the camera and the kernel; the stereogram's width becomes
        ``round(h2_width / (S·sy))``), ``"fit"`` picks the largest that shows the whole
        object; ``params.supersample`` N sweeps N rays a column and box-filters them.
        An object the frame cuts is reported in one line (the log's warning) with its
        size, the frame's, the views and the scale ``--fit`` would use; the frame store
        records ``scale``, ``pixel_pitch`` (mm on the plate), ``supersample`` and
        ``framing`` (:mod:`holostream.raycast.framing`).
    classify_params : the mapping to classify with first, if the store's opacity is
        missing, stale or of another mapping; without it an unclassified store is
        refused (run :func:`classify`).
    memory_limit : bytes for the whole process (per worker on a cluster); the planner
        picks view groups and row bands to fit (``view_group``, ``band_rows`` force them).
    init_from : an earlier render's frames to start from (the part in front).
    overwrite, restart : replace an existing output; discard an interrupted render in
        the way instead of resuming it.
    workers, scheduler : run on a local Dask cluster of that many processes, or on the
        running scheduler at that address.

    Returns
    -------
    FrameStore
        ``color`` (V, H, W, 3) premultiplied and ``coverage`` (V, H, W), float32.
    """
    from holostream.raycast.render import render as run

    for name, value in (("view_group", view_group), ("band_rows", band_rows),
                        ("workers", workers)):
        if value is not None and value < 1:
            raise ParameterError(f"--{name.replace('_', '-')} must be at least 1, not {value}")
    return run(store, out, params, classify_params=classify_params,
               memory_limit=memory_limit, init_from=init_from, overwrite=overwrite,
               restart=restart, progress=progress, group=view_group, band=band_rows,
               workers=workers, scheduler=scheduler)


def plan(shape: Sequence[int], views: int, width: int, *, height: int | None = None,
         memory_limit: int | None = None, workers: int | None = None,
         slab: int | None = None, cores: int | None = None,
         chunk_rows: int | None = None) -> str:
    """The memory planner's split of a render of a ``shape`` (Z, Y, X) volume into
    ``views`` frames of ``height`` (default Y) × ``width``, without a store: view
    groups, row bands, chains and tasks, bytes read, the planned peak by part.
    ``chunk_rows``: the rows of the store's chunks (default: those of a store classified
    with the default layout, :func:`~holostream.store.layout.default_shard_rows`)."""
    from holostream.paper_plan import describe_plan, paper_plan
    from holostream.params import SLAB_PLANES
    from holostream.store.layout import default_shard_rows

    shape3 = tuple(int(v) for v in shape)
    for name, value in (("views", views), ("width", width), ("height", height),
                        ("workers", workers), ("cores", cores), ("chunk_rows", chunk_rows)):
        if value is not None and value < 1:
            raise ParameterError(f"--{name.replace('_', '-')} must be at least 1, not {value}")
    slab = SLAB_PLANES if slab is None else slab
    if slab < 2:
        raise ParameterError(f"--slab must be at least 2, not {slab}")
    if chunk_rows is None:
        chunk_rows = default_shard_rows(shape3[1], shape3[2])
    p = paper_plan(shape3, views, width, height=height, memory_limit=memory_limit,  # type: ignore[arg-type]
                   workers=workers, slab=slab, cores=cores or os.cpu_count() or 1,
                   chunk_rows=chunk_rows)
    return "\n".join(describe_plan(p, shape3, width, chunk_rows=chunk_rows))  # type: ignore[arg-type]


# ---------------------------------------------------------------- outputs

def post_params(config: str | Path | None = None, *,
                defaults: Mapping[str, Any] | None = None, **flags: Any) -> PostParams:
    """Post-processing (background, pad, resize, exposure, tone, gamma, bits) from
    ``defaults`` ⊕ the ``[post]`` table of ``config`` ⊕ ``flags`` (None: not given)."""
    from holostream.outputs.postprocess import PostParams
    from holostream.params import resolve

    table = {**(defaults or {}), **resolve("post", config=config, flags=flags)}
    return PostParams.from_dict(table)


def sigterm_as_interrupt() -> Any:
    """A context in which SIGTERM raises an interrupt, so that an output stage removes
    its partial output as on Ctrl-C."""
    from holostream.outputs.output import sigterm_as_interrupt as context

    return context()


def post_choices() -> dict[str, tuple[str, ...]]:
    """The names the post-processing accepts: ``filter`` and ``tone``."""
    from holostream.outputs.postprocess import FILTERS, TONES

    return {"filter": tuple(FILTERS), "tone": tuple(TONES)}


def parse_image_size(text: str, what: str) -> tuple[int, int]:
    """``"WxH"`` as ``(W, H)`` pixels (post-processing sizes)."""
    from holostream.outputs.postprocess import parse_image_size as parse

    return parse(text, what)


def parse_byte_size(text: str) -> int:
    """A memory size such as ``"1GiB"``, ``"512MB"`` or ``"2e9"`` in bytes."""
    from holostream.store.limits import parse_byte_size as parse

    return parse(text)


def export_formats() -> tuple[str, ...]:
    """The formats :func:`export` writes."""
    from holostream.outputs.export import EXPORT_FORMATS

    return tuple(EXPORT_FORMATS)


def export(frames: str | Path, fmt: str, out: str | Path, post: PostParams | None = None,
           *, memory_mib: float | None = None, **options: Any) -> Path:
    """Export a frame store as ``fmt`` (:func:`export_formats`: image sequences,
    separations, gif/mp4, quilt, hogels, contact sheets) to ``out``, one view at a time;
    ``options`` as :func:`holostream.outputs.export.export` (views, allow_partial,
    overwrite, progress, fps, swing, columns, rows, display, row (a view grid's row for a
    quilt), tile_width, image_format, memory in bytes, or ``memory_mib``). Returns what
    was written."""
    from holostream.outputs.export import export as run

    if memory_mib is not None:
        from holostream.outputs.hogel import memory_from_mib

        options["memory"] = memory_from_mib(memory_mib)
    return run(frames, fmt, out, post, **options)


def quilt_displays() -> tuple[str, ...]:
    """The Looking Glass displays whose preset quilt :func:`export` can write: the quilt
    presets and the built-in display descriptions (:func:`display_names`)."""
    from holostream.displays import DISPLAY_NAMES
    from holostream.outputs.quilt import DISPLAYS

    return (*DISPLAYS, *DISPLAY_NAMES)


def quilt_summary(quilt: str | Path) -> str:
    """One line describing a written quilt (layout, size, views), from its record."""
    from holostream.outputs.quilt import quilt_summary as summary

    path = Path(quilt)
    return summary(json.loads(path.with_name(path.name + ".json").read_text()))


def composite(frames: str | Path, out: str | Path, *, over: str | Path | None = None,
              background: str | Path | None = None, post: PostParams | None = None,
              views: str | None = None, allow_partial: bool = False,
              image_format: str = "png", overwrite: bool = False,
              progress: bool = True) -> Path:
    """With ``over``: the front render ``frames`` over the back render ``over``, as a
    new frame store (both complete, of one camera). With ``background`` (a colour or an
    image file): each view onto it, post-processed, as an image sequence. Returns the
    path written."""
    from holostream.outputs.composite import composite_background, composite_over
    from holostream.outputs.postprocess import PostParams
    from holostream.outputs.source import open_frame_source, parse_views

    if (over is None) == (background is None):
        raise ParameterError("give --background or --over (one of them)")
    if over is not None:
        # opened as they are; composite_over refuses an incomplete one, saying so plainly
        front, _ = open_frame_source(frames, allow_partial=True)
        back, _ = open_frame_source(over, allow_partial=True)
        return Path(str(composite_over(front, back, out, overwrite=overwrite,
                                       progress=progress).path))
    source, available = open_frame_source(frames, allow_partial)
    chosen = parse_views(views, available, source.views)
    assert background is not None
    return composite_background(source, chosen, background, out, post or PostParams(),
                                image_format=image_format, overwrite=overwrite,
                                progress=progress)


def view(frames: str | Path, out: str | Path, post: PostParams | None = None, *,
         views: str | None = None, allow_partial: bool = False, title: str | None = None,
         overwrite: bool = False, progress: bool = True) -> Path:
    """Write a static web page (``out/index.html``) that shows the views as a hologram
    would: the pointer, a finger or the arrow keys change the view. Returns the page."""
    from holostream.outputs.source import open_frame_source, parse_views
    from holostream.outputs.viewer import write_viewer

    source, available = open_frame_source(frames, allow_partial)
    chosen = parse_views(views, available, source.views)
    return write_viewer(source, chosen, out, post, title=title, overwrite=overwrite,
                        progress=progress)


# ---------------------------------------------------------------- printer

def printer_show(path: str | Path | None = None) -> str:
    """The derived geometry of a printer description (``None``: the thesis default)."""
    from holostream.hw.expose import printer_show as show

    return show(path)


def printer_toml(path: str | Path | None = None) -> str:
    """The full printer description as TOML (a starting point for a new one)."""
    from holostream.hw.printer import load_printer, to_toml

    return to_toml(load_printer(path).to_dict())


def expose(frames: str | Path, printer: str | Path | None = None,
           ports: Mapping[str, str] | Sequence[str] = (), **options: Any) -> int:
    """Plan the exposures of a plate from a frame store, check them against the stage
    travel and (unless ``dry_run``) run them on the printer, journalled and resumable;
    ``options`` as :func:`holostream.hw.expose.run_expose`. Returns the exit code (0
    done, 2 bad input, 3 a device fault, 4 an interrupted exposure needs a decision)."""
    from holostream.hw.expose import run_expose

    return run_expose(frames, printer, ports, **options)


# ---------------------------------------------------------------- demos

def demo(out: str | Path, *, size: int = 128, views: int = 100, progress: bool = True
         ) -> Path:
    """The whole pipeline on the built-in head phantom into the folder ``out``."""
    from holostream.pipeline_demo import run_demo

    if size < 8 or views < 1:
        raise ParameterError("--size must be at least 8 and --views at least 1")
    if Path(out).exists() and not Path(out).is_dir():
        raise ParameterError("--out must be a folder; a file of that name exists", out)
    return run_demo(Path(out), size=size, views=views, progress=progress)


def print_demo(out: str | Path, *, progress: bool = True) -> int:
    """Expose the demo's frames on the simulated printer (in ``out``); the exit code."""
    from holostream.hw.print_demo import run_print_demo

    return run_print_demo(Path(out), progress=progress)
