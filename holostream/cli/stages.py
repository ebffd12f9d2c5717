"""The stage commands: ``demo``, ``ingest``, ``info``, ``gradient``, ``classify``,
``render`` and ``plan``; each parses its arguments, calls :mod:`holostream.api` and
prints."""

from __future__ import annotations

import argparse
import logging
from typing import Any

from holostream import api
from holostream.config import PRESET_NAMES
from holostream.params import (
    A_MAX,
    SLAB_PLANES,
    Execution,
    classify_params,
    gradient_params,
    numbers,
    whole_numbers,
)


def _floats(text: str, n: tuple[int, ...], what: str) -> tuple[float, ...]:
    return numbers(text, n, what)


def _ints(text: str, n: tuple[int, ...], what: str) -> tuple[int, ...]:
    return whole_numbers(text, n, what)


def _bytes(text: str | None) -> int | None:
    return api.parse_byte_size(text) if text else None


# ---------------------------------------------------------------- ingest

def _add_ingest(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ingest", help="read a scan into a volume store",
                       description="Read a scan (DICOM folder, NIfTI, MetaImage, raw, raw "
                       "slice series, TIFF, HDF5, npy, Zarr), preprocess it plane by plane "
                       "and write a volume store.")
    p.add_argument("src", help="scan file or folder (HDF5: file.h5:/dataset)")
    p.add_argument("-o", "--output", required=True, help="volume store to write (a folder)")
    p.add_argument("--config", help="TOML parameter file; its [ingest] table")
    p.add_argument("--overwrite", action="store_true", help="replace an existing store")
    p.add_argument("--compressor", choices=["lz4", "zstd", "none"], default=None)
    r = p.add_argument_group("reading")
    r.add_argument("--format", help="force a format instead of detecting it")
    r.add_argument("--shape", help="raw: Z,Y,X; raw slice series: Y,X")
    r.add_argument("--dtype", help="raw: sample type, e.g. uint16, int16, float32")
    r.add_argument("--byte-order", choices=["little", "big"])
    r.add_argument("--header-bytes", type=int, help="raw: bytes to skip in each file")
    r.add_argument("--input-spacing", help="override the source's spacing: SZ,SY,SX mm")
    r.add_argument("--series", help="DICOM: series UID or its number in the listing")
    r.add_argument("--allow-gaps", action="store_true", default=None,
                   help="DICOM: resample across missing slices instead of refusing")
    r.add_argument("--dataset", help="HDF5/Zarr: dataset path inside the file")
    r.add_argument("--level", type=int,
                   help="OME-Zarr: resolution level to read (0: full, 1: half ...)")
    q = p.add_argument_group("preprocessing (in this order)")
    q.add_argument("--nan-to", type=float, help="replace NaN/Inf by this value")
    q.add_argument("--spacing", help="resample planes to SZ mm (or SZ,SY,SX)")
    q.add_argument("--isotropic", nargs="?", const="auto", default=None,
                   help="resample to isotropic voxels (of MM, default: the pixel spacing)")
    q.add_argument("--size", help="resample each plane to Y,X pixels")
    q.add_argument("--view", choices=["anterior", "posterior", "left", "right", "superior",
                                      "inferior"], help="reorient so planes face this viewer")
    q.add_argument("--axes", help="explicit reorientation, e.g. y,-z,x (new z,y,x from old)")
    q.add_argument("--crop", help="crop box z0:z1,y0:y1,x0:x1 (parts may be empty)")
    q.add_argument("--auto-crop", type=float, metavar="THRESHOLD",
                   help="crop to the voxels above THRESHOLD")
    q.add_argument("--crop-margin", type=int, help="voxels kept around an automatic crop")
    q.add_argument("--lowpass", type=float, metavar="SIGMA", help="2-D Gaussian per plane")
    q.add_argument("--box", type=int, choices=[3, 5], help="3-D box filter of 3 or 5 voxels")
    q.add_argument("--window", help="clip values to LO:HI")
    q.add_argument("--out-dtype", help="store dtype (default: the input's)")
    # values and interpolation (issues 13, 14)
    q.add_argument("--rescale", metavar="SLOPE,INTERCEPT",
                   help="raw values to Hounsfield units: v * SLOPE + INTERCEPT (e.g. 1,-1024)")
    q.add_argument("--interpolation", choices=["nearest", "linear", "cubic"],
                   help="for every resampling (default: linear; nearest for labels)")
    q.add_argument("--labels", action="store_true", default=None,
                   help="the volume is a label map: nearest resampling, marked as labels")
    x = p.add_argument_group("execution")
    _add_execution(x)
    x.add_argument("--restart", action="store_true",
                   help="discard an interrupted ingest of this output instead of resuming it")
    p.set_defaults(func=_cmd_ingest)


def _cmd_ingest(args: argparse.Namespace) -> int:

    flags: dict[str, Any] = {key: getattr(args, key) for key in (
        "format", "dtype", "byte_order", "header_bytes", "series", "allow_gaps", "dataset",
        "level",
        "nan_to", "view", "axes", "crop", "auto_crop", "crop_margin", "box", "out_dtype",
        "compressor", "lowpass", "interpolation", "labels")}
    if args.shape:
        flags["shape"] = _ints(args.shape, (2, 3), "--shape")
    if args.input_spacing:
        flags["input_spacing"] = _floats(args.input_spacing, (3,), "--input-spacing")
    if args.spacing:
        spacing = _floats(args.spacing, (1, 3), "--spacing")
        flags["spacing"] = spacing[0] if len(spacing) == 1 else spacing
    if args.isotropic is not None:
        flags["isotropic"] = True if args.isotropic == "auto" else _floats(
            args.isotropic, (1,), "--isotropic")[0]
    if args.size:
        flags["size"] = _ints(args.size, (2,), "--size")
    if args.window:
        flags["window"] = _floats(args.window.replace(":", ","), (2,), "--window")
    if args.rescale:
        flags["rescale"] = _floats(args.rescale, (2,), "--rescale")
    ex = _execution(args)
    store = api.ingest(args.src, args.output, api.ingest_params(args.config, **flags),
                       overwrite=args.overwrite, progress=not args.quiet,
                       restart=args.restart, workers=ex.workers, scheduler=ex.scheduler,
                       memory_limit=ex.memory_limit)
    if not args.quiet:
        print(api.info(store.path))
    return 0


# ---------------------------------------------------------------- info

def _add_info(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="describe a store")
    p.add_argument("store")
    p.add_argument("--plot", metavar="PNG", help="also write the histogram as a PNG")
    p.add_argument("--json", action="store_true", help="print the facts as JSON")
    p.set_defaults(func=_cmd_info)


def _cmd_info(args: argparse.Namespace) -> int:
    print(api.info(args.store, as_json=args.json))
    if args.plot:
        print(f"histogram written to {api.histogram_png(args.store, args.plot)}")
    return 0


# ---------------------------------------------------------------- gradient, classify

def _add_gradient(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("gradient", help="compute the gradient volume of a store",
                       description="Compute (or confirm current) the gradient volume: "
                       "grey-level gradients in value per mm, one plane per chunk (or per shard "
                       "with --shard-rows).")
    p.add_argument("store")
    p.add_argument("--config", help="TOML parameter file; its [gradient] table")
    p.add_argument("--method", choices=["central", "forward", "sobel"],
                   help="central differences (default), forward, or the 3-D Sobel filter "
                   "(smooth across voxel boundaries)")
    p.add_argument("--smooth", type=int, choices=[3, 5], help="3-D box smoothing")
    p.add_argument("--gradient-dtype", dest="dtype", choices=["float32", "float16"])
    _add_shard_rows(p)
    p.add_argument("--force", action="store_true", help="recompute even if current")
    _add_execution(p)
    p.set_defaults(func=_cmd_gradient)


def _add_shard_rows(p: argparse.ArgumentParser) -> None:
    p.add_argument("--shard-rows", type=int, metavar="R",
                   help="store each plane as one shard of R-row chunks, so a render's row "
                   "bands decode only their rows (default: so for planes from 1024² up, in "
                   "chunks of <= 4 MiB of gradient; R >= the rows: whole planes; see "
                   "docs/scaling.md)")


def _add_execution(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    p.add_argument("--memory-limit", help="bound for the whole process, e.g. 1GiB")
    p.add_argument("--workers", type=int, help="run on a local Dask cluster of N processes")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a Dask cluster, e.g. tcp://host:8786")


def _execution(args: argparse.Namespace) -> Any:
    return Execution(workers=args.workers, scheduler=args.scheduler,
                     memory_limit=_bytes(args.memory_limit))


def _gradient_params(args: argparse.Namespace) -> Any:
    return gradient_params(args.config, **{key: getattr(args, key, None) for key in (
        "method", "smooth", "dtype", "shard_rows")})


def _cmd_gradient(args: argparse.Namespace) -> int:
    done = api.gradient(args.store, _gradient_params(args), force=args.force,
                        progress=not args.quiet, execution=_execution(args))
    if not args.quiet:
        print("gradient computed" if done else "gradient is current; nothing to do")
    return 0


def _add_classify(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("classify", help="compute the opacity volume of a store",
                       description="Map values to opacities (piecewise-linear breakpoints) "
                       "scaled by gradient magnitude; records per-row occupancy for the "
                       "renderer. Computes the gradient first if missing or stale.")
    p.add_argument("store")
    p.add_argument("--config", help="TOML parameter file; its [classify] table")
    p.add_argument("--tf", help='breakpoints "value:opacity,...", e.g. "0:0,1200:0,1300:1", '
                   'or percentiles of the store\'s histogram, e.g. "p60:0,p90:1"')
    p.add_argument("--preset", choices=PRESET_NAMES, help="a shipped mapping (`holostream "
                   "info STORE` lists those that fit the store)")
    p.add_argument("--labels", metavar="TABLE.toml",
                   help="a label volume: opacity and colour per label from this table")
    p.add_argument("--gradient-scale", help="auto (default), off, or g_ref in value/mm")
    p.add_argument("--percentile", type=float, help="percentile of |grad| for auto g_ref")
    p.add_argument("--smooth-opacity", type=int, choices=[3, 5], help="3-D box smoothing")
    p.add_argument("--gradient-method", choices=["central", "forward", "sobel"],
                   help="the gradient estimate (default: the stored gradient's, or the "
                   "preset's; central when neither names one)")
    _add_shard_rows(p)
    p.add_argument("--force", action="store_true", help="recompute even if current")
    _add_execution(p)
    p.set_defaults(func=_cmd_classify)


def _cmd_classify(args: argparse.Namespace) -> int:
    params = classify_params(args.preset, args.config, tf=args.tf, labels=args.labels, **{
        key: getattr(args, key) for key in ("gradient_scale", "percentile", "smooth_opacity",
                                             "shard_rows", "gradient_method")})
    result = api.classify(args.store, params, force=args.force, progress=not args.quiet,
                          execution=_execution(args))
    if params.gradient_scale == "off":
        g = "off"
    elif result.g_ref is None:
        g = "none: no voxel has a non-zero mapped opacity"
    else:
        g = f"{result.g_ref:.6g} per mm"
    state = "computed" if result.opacity_computed else "current; nothing to do"
    if not args.quiet:
        tf = params.tf.text()
        if result.tf and result.tf != tf:  # percentiles, resolved against the histogram
            tf = f"{tf} = {result.tf}"
        print(f"opacity {state} (transfer function {tf}, g_ref {g})")
    return 0


# ---------------------------------------------------------------- render

def _add_render(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="render all views in one streaming sweep",
                       description="Render the view sequence of a holographic stereogram "
                       "(or a turntable) from a classified volume store into a frame store.")
    p.add_argument("store")
    p.add_argument("-o", "--output", required=True, help="frame store to write")
    p.add_argument("--preset", choices=PRESET_NAMES, help="the thesis's mapping and shading")
    p.add_argument("--config", help="TOML parameter file ([classify], [render] tables)")
    p.add_argument("--printer", metavar="PRINTER.toml", help="take the camera geometry from "
                   "the printer description that will expose the frames (a one-step "
                   "printer's [hogels] table gives the hogel camera)")
    p.add_argument("--views", metavar="N|NxM", help="number of views (printer geometry), or "
                   "a full-parallax grid of N horizontal x M vertical views")
    p.add_argument("--camera", choices=("sheared", "perspective"),
                   help="the view family of a --views NxM grid (default sheared)")
    p.add_argument("--display", metavar="NAME|DISPLAY.toml", help="the perspective views of "
                   "a multi-view display across its view cone: a display description (a "
                   "[display] table) or a built-in one (looking-glass-portrait); export "
                   "--format quilt then makes its quilt")
    p.add_argument("--width", type=int, help="image columns (default: the H2 width)")
    p.add_argument("--samples-per-voxel", type=int)
    p.add_argument("--no-opacity-correction", action="store_true",
                   help="the thesis's behaviour: one opacity per sample whatever its length")
    p.add_argument("--a-max", type=float,
                   help=f"early ray termination coverage ({A_MAX})")
    p.add_argument("--shear-plane", type=float, metavar="MM",
                   help="depth of the image plane from plane 0 (default: volume centre)")
    p.add_argument("--turntable", metavar="DEG,...", help="orthographic views at these "
                   "angles instead of the stereogram's sheared views (|angle| <= 60)")
    p.add_argument("--planes", metavar="K0:K1", help="render only planes K0..K1 (multi-pass)")
    f = p.add_mutually_exclusive_group()
    f.add_argument("--scale", type=float, metavar="S", help="mm of plate per mm of object, "
                   "across, down and in depth (default 1)")
    f.add_argument("--fit", action="store_true", help="the largest scale that shows the "
                   "whole object in every view (stereogram without --width)")
    p.add_argument("--supersample", type=int, metavar="N", help="N rays per image column, "
                   "box-filtered (smoother silhouettes; about N times the sweep's time)")
    p.add_argument("--memory-limit", help="bound for the whole render process, e.g. 1GiB; "
                   "with --workers or --scheduler, for each worker process")
    p.add_argument("--init-from", metavar="FRAMES", help="start from an earlier render's "
                   "colour and coverage (the part in front)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")
    p.add_argument("--restart", action="store_true",
                   help="discard an interrupted render in the way instead of resuming it")
    p.add_argument("--workers", type=int, help="run on a local Dask cluster of N processes "
                   "(--memory-limit is then per worker)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on a Dask cluster, e.g. tcp://host:8786")
    p.add_argument("--view-group", type=int, help="views per sweep (default: the planner's)")
    p.add_argument("--band-rows", type=int, help="rows per band (default: the planner's)")
    p.set_defaults(func=_cmd_render)


def render_params_from_args(args: argparse.Namespace) -> tuple[Any, Any]:
    """``(RenderParams, ClassifyParams or None)`` from preset ⊕ config ⊕ flags."""
    planes = None
    if args.planes:
        planes = _ints(args.planes.replace(":", ","), (2,), "--planes") if \
            not args.planes.startswith("0:") else (0, int(args.planes.split(":")[1]))
    views = grid = None
    if getattr(args, "views", None) is not None:
        from holostream.params import parse_views

        views = parse_views(str(args.views))
        if isinstance(views, tuple):
            views, grid = None, views
    return api.render_params(
        args.preset, args.config, printer=getattr(args, "printer", None), views=views,
        grid=grid, camera=getattr(args, "camera", None),
        display=getattr(args, "display", None),
        width=args.width,
        samples_per_voxel=args.samples_per_voxel, a_max=args.a_max,
        shear_plane=args.shear_plane,
        opacity_correction=False if args.no_opacity_correction else None,
        turntable=_floats(args.turntable, tuple(range(1, 10000)), "--turntable")
        if args.turntable else None, planes=planes,
        scale="fit" if getattr(args, "fit", False) else getattr(args, "scale", None),
        supersample=getattr(args, "supersample", None))


def _cmd_render(args: argparse.Namespace) -> int:
    params, cparams = render_params_from_args(args)
    frames = api.render(args.store, args.output, params, classify_params=cparams,
                        memory_limit=_bytes(args.memory_limit), init_from=args.init_from,
                        overwrite=args.overwrite, restart=args.restart,
                        progress=not args.quiet, view_group=args.view_group,
                        band_rows=args.band_rows, workers=args.workers,
                        scheduler=args.scheduler)
    v, h, w = frames.shape
    if not args.quiet:
        scale = frames.attrs.get("scale", 1.0)
        fit = (frames.attrs.get("framing") or {}).get("fit", False)
        at = "" if scale == 1.0 and not fit else (
            f" at scale {scale:g}{' (--fit)' if fit else ''}, "
            f"{frames.attrs['pixel_pitch']:.4g} mm pixels")
        print(f"rendered {v} views of {w} x {h}{at} into {frames.path}")
    return 0


# ---------------------------------------------------------------- plan

def _add_plan(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plan", help="print the memory planner's split of a render, no store "
                       "needed", description="Print the plan the memory planner would make "
                       "for rendering a volume of a given shape: view groups, row bands, "
                       "chains and tasks, bytes read per load (decoded, and compressed at "
                       "the head phantom's ratios) and the planned peak by part.")
    p.add_argument("--shape", required=True, metavar="Z,Y,X", help="volume shape in voxels")
    p.add_argument("--views", type=int, required=True, help="number of views")
    p.add_argument("--width", type=int, required=True, help="image columns")
    p.add_argument("--height", type=int, help="image rows (default: Y)")
    p.add_argument("--memory-limit", help="bound for the render process, or for each worker "
                   "process with --workers (default: half the available memory)")
    p.add_argument("--workers", type=int, help="plan for N worker processes (the limit is "
                   "per worker)")
    p.add_argument("--cores", type=int, help="cores of a machine (default: this one's)")
    p.add_argument("--slab", type=int, default=SLAB_PLANES,
                   help=f"planes per slab (default {SLAB_PLANES})")
    p.add_argument("--chunk-rows", type=int, metavar="R", help="rows of the arrays' chunks, "
                   "as classify --shard-rows R writes them (default: classify's default "
                   "layout for planes of this size: whole planes up to 512², else row "
                   "chunks); the Y of --shape for one chunk a plane")
    p.add_argument("--band-rows", type=int, dest="chunk_rows", help=argparse.SUPPRESS)
    p.set_defaults(func=_cmd_plan)


def _cmd_plan(args: argparse.Namespace) -> int:
    shape = _ints(args.shape, (3,), "--shape")
    if not args.verbose:  # the plan is the output; the planner's log lines repeat it
        logging.getLogger("holostream").setLevel(logging.WARNING)
    print(api.plan(shape, args.views, args.width, height=args.height,
                   memory_limit=_bytes(args.memory_limit), workers=args.workers,
                   slab=args.slab, cores=args.cores, chunk_rows=args.chunk_rows))
    return 0


# ---------------------------------------------------------------- demo

def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the pipeline on a built-in head phantom")
    p.add_argument("--out", default="holostream-demo", help="output folder")
    p.add_argument("--size", type=int, default=128, help="phantom voxels a side")
    p.add_argument("--views", type=int, default=100, help="views to render")
    p.add_argument("--print", dest="print_", action="store_true",
                   help="then expose the frames on the simulated printer")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> int:
    api.demo(args.out, size=args.size, views=args.views, progress=not args.quiet)
    if args.print_:
        return api.print_demo(args.out, progress=not args.quiet)
    return 0


COMMANDS = [_add_demo, _add_ingest, _add_info, _add_gradient, _add_classify, _add_render,
            _add_plan]
