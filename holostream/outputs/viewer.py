"""A static web page that shows a frame store as a hologram would (no server needed).

``write_viewer`` writes a folder::

    OUT/index.html        the page; the view list, the summary and the provenance inlined as JSON
    OUT/viewer.js, .css   from the package's ``viewer_template/``
    OUT/views/view_NNNN.png   each view, 8-bit, post-processed exactly as ``export png``
    OUT/export.json       what was written, from what, with which parameters

Moving the pointer or a finger across the image chooses the view under it (left edge =
view 0, the leftmost eyepoint), as do the arrow keys, Home/End and a slider. A view grid
(``attrs["grid"] = [M, N]`` with ``M > 1``, :mod:`holostream.outputs.grid`) is walked in
two dimensions: the pointer's x picks the column and its y the row (top edge = row 0, the
top eye position), as do ← → and ↑ ↓ and a second slider for the row; the summary names
the grid and the (row, column) shown. A grid page shows the whole grid (no ``views``
subset). The image is
scaled smoothly to the space the window gives it, keeping its aspect. Beside (or below)
it a short summary names the scan, the preset, the views, the view zone and the plate
(:func:`summary_rows`), and the full provenance is folded away, pretty-printed in full
(:func:`provenance_sections`). Everything is read defensively from the store's
attributes: what is missing or malformed is left out, never guessed.
"""

from __future__ import annotations

import dataclasses
import html
import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from holostream.errors import ParameterError
from holostream.outputs.grid import view_grid
from holostream.outputs.images import write_image
from holostream.outputs.output import MANIFEST, OutputDir, manifest, write_manifest
from holostream.outputs.postprocess import PostParams, render_view
from holostream.outputs.sequence import view_name
from holostream.progress import Progress
from holostream.store.frames import FrameStore

TEMPLATE = "viewer_template"
ASSETS = ("viewer.js", "viewer.css")
#: frame-store attributes that are bookkeeping of the render, not provenance
BOOKKEEPING = ("tasks", "done")
#: volume-store attributes left out of the scan's provenance (statistics, not provenance)
SCAN_STATISTICS = ("histogram",)
MINUS = "\u2212"


# ---------------------------------------------------------------- numbers for people

def _num(value: float, decimals: int = 1) -> str:
    """``value`` rounded to ``decimals`` places without trailing zeros, minus as U+2212."""
    text = f"{value:.{decimals}f}"
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    text = "0" if text in ("-0", "") else text
    return text.replace("-", MINUS)


def _sig(value: float) -> str:
    """Three significant digits (voxel sizes: 1.56, 0.488), minus as U+2212."""
    return f"{value:.3g}".replace("-", MINUS)


def _deg(value: float, signed: bool = False) -> str:
    text = _num(value, 1)
    return ("+" + text if signed and text != "0" and not text.startswith(MINUS) else text) + "°"


def _mm(value: float) -> str:
    return f"{_num(value, 1)} mm"


def _number(value: Any) -> float | None:
    """A finite float, or None for anything else (bools, text, NaN)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def _numbers(value: Any, length: int | None = None) -> list[float] | None:
    if not isinstance(value, list) or not value or (length is not None and len(value) != length):
        return None
    out = [_number(v) for v in value]
    return None if any(v is None for v in out) else out  # type: ignore[return-value]


# ---------------------------------------------------------------- the geometry

@dataclass(frozen=True)
class ViewZone:
    """Where the views are seen from, as a frame store's camera attributes record it.

    ``first``/``last`` are the outermost views' angles (degrees, from the plate normal,
    positive to the right); ``angle`` is the zone's angular width seen from the plate's
    centre. For a stereogram (SPEC §6) the eyepoints are ``e_i = D·tan(angle_i)``, ``p``
    apart on a track at the viewing distance ``D``; view ``i`` is seen across
    ``e_i ± p/2``, so the zone is ``N·p`` wide and spans
    ``atan((e_{N−1} + p/2)/D) − atan((e_0 − p/2)/D)`` (``2·atan(N·p / 2D)`` centred).
    For a turntable the views are rotations; the zone is the range of rotation.
    """

    kind: str
    views: int
    first: float
    last: float
    angle: float
    distance: float
    width: float | None = None
    """zone width in mm (stereogram)"""
    step: float | None = None
    """eyepoint spacing in mm (stereogram) or angle step in degrees (uniform turntable)"""


def view_zone(camera: Any, views: int, eyepoint_spacing: float | None = None
              ) -> ViewZone | None:
    """The :class:`ViewZone` of ``camera`` (frame-store attributes), or None if they do
    not describe ``views`` views of a known kind. ``eyepoint_spacing`` (the printer's
    ``p``) is needed only for a stereogram of one view, whose angles cannot give it."""
    if not isinstance(camera, dict):
        return None
    kind = camera.get("kind")
    distance = _number(camera.get("viewing_distance"))
    angles = _numbers(camera.get("angle"), views)
    if kind not in ("stereogram", "turntable") or angles is None or not distance \
            or distance <= 0:
        return None
    first, last = angles[0], angles[-1]
    if kind == "turntable":
        steps = [b - a for a, b in zip(angles, angles[1:], strict=False)]
        uniform = steps and max(steps) - min(steps) <= 1e-9 * max(1.0, abs(max(steps)))
        return ViewZone(kind, views, first, last, abs(last - first), distance,
                        step=steps[0] if uniform else None)
    eyes = [distance * math.tan(math.radians(a)) for a in angles]
    if views > 1:
        p = (eyes[-1] - eyes[0]) / (views - 1)
    elif eyepoint_spacing is not None:
        p = eyepoint_spacing
    else:
        return None
    left, right = eyes[0] - p / 2.0, eyes[-1] + p / 2.0
    angle = math.degrees(math.atan(right / distance) - math.atan(left / distance))
    return ViewZone(kind, views, first, last, abs(angle), distance, width=abs(right - left),
                    step=abs(p))


def _printer(attrs: dict[str, Any]) -> Any:
    """The render's :class:`PrinterGeometry`, or None if the attributes hold none."""
    from holostream.errors import HolostreamError
    from holostream.params import PrinterGeometry

    printer = attrs.get("printer")
    if not isinstance(printer, dict):
        return None
    known = {f.name for f in dataclasses.fields(PrinterGeometry)}
    try:
        return PrinterGeometry.from_dict({k: v for k, v in printer.items() if k in known})
    except (HolostreamError, TypeError, ValueError):
        return None


# ---------------------------------------------------------------- the scan

def source_volume(frames: FrameStore) -> dict[str, Any] | None:
    """The attributes of the volume store the frames were rendered from, if it is still
    where the render recorded it (or beside the frame store) and holds the same data."""
    from holostream.errors import HolostreamError
    from holostream.store.volume import open_volume

    record = frames.attrs.get("volume")
    if not isinstance(record, dict) or not isinstance(record.get("path"), str):
        return None
    recorded = record["path"]
    if "://" in recorded:  # object storage: never reached out to from a page writer
        return None
    candidates = [Path(recorded)]
    if isinstance(frames.path, Path):  # a local frame store: also the folder it is in
        candidates.append(frames.path.parent / Path(recorded).name)
    for candidate in dict.fromkeys(candidates):
        try:
            store = open_volume(candidate)
        except (HolostreamError, OSError, ValueError, KeyError):
            continue
        if store.content_key == record.get("content_key"):
            return dict(store.group.attrs)
    return None


def _scan_rows(attrs: dict[str, Any], scan: dict[str, Any] | None) -> list[list[str]]:
    record = attrs.get("volume") if isinstance(attrs.get("volume"), dict) else {}
    rows: list[list[str]] = []
    description = (scan or {}).get("description")
    if isinstance(description, str) and description.strip():
        text = " ".join(description.split())
        modality = (scan or {}).get("modality")
        if isinstance(modality, str) and modality and modality not in text:
            text += f" ({modality})"
        rows.append(["Scan", text])
    elif isinstance(record.get("path"), str):
        rows.append(["Scan", Path(record["path"]).name])
    shape = _numbers(record.get("shape"), 3)
    spacing = _numbers(record.get("spacing"), 3)
    if shape and spacing:
        (nz, ny, nx), (sz, sy, sx) = shape, spacing
        size = f"{nx:.0f} × {ny:.0f} × {nz:.0f} voxels"
        if sx == sy == sz:
            size += f" of {_sig(sx)} mm"
        else:
            size += f" of {_sig(sx)} × {_sig(sy)} × {_sig(sz)} mm"
        rows.append(["Volume", size])
    return rows


# ---------------------------------------------------------------- the page's text

def summary_rows(frames: FrameStore, views: list[int], scan: dict[str, Any] | None = None,
                 shown: tuple[int, int] | None = None) -> list[list[str]]:
    """The short human summary: ``[[label, text], …]`` (scan, preset, views, view zone
    and angles, viewing distance, plate, master), units always given; ``shown`` is the
    post-processed images' ``(height, width)`` when it differs from the frames'."""
    attrs = frames.attrs
    n, height, width = frames.shape
    rows = _scan_rows(attrs, scan)
    if "preset" in attrs:
        preset = attrs["preset"]
        rows.append(["Preset", preset if isinstance(preset, str) and preset
                     else "none (custom mapping and shading)"])
    else:
        rows.append(["Preset", "not recorded"])
    grid = view_grid(frames)
    text = f"{n} · {width} × {height} px each"
    if shown is not None and tuple(shown) != (height, width):
        text += f", shown at {shown[1]} × {shown[0]} px"
    if len(views) != n:
        text += f" · {len(views)} shown"
    rows.append(["Views", text])
    if grid is not None:
        rows.append([f"{_grid_noun(frames).capitalize()} grid",
                     f"{_count(grid[0], 'row')} × {_count(grid[1], 'column')}"])
    printer = _printer(attrs)
    zone = view_zone(attrs.get("camera"), n,
                     printer.eyepoint_spacing if printer is not None else None) \
        if grid is None or grid[0] == 1 else None  # the zone of one row of eyepoints
    camera = attrs.get("camera") if isinstance(attrs.get("camera"), dict) else {}
    if zone is not None and zone.kind == "stereogram":
        assert zone.width is not None and zone.step is not None
        rows.append(["View zone", f"{_deg(zone.angle)} · {_mm(zone.width)} wide"])
        rows.append(["View angles", f"{_deg(zone.first, True)} … {_deg(zone.last, True)} · "
                     f"eyepoints {_mm(zone.step)} apart" if zone.views > 1
                     else f"{_deg(zone.first, True)} (one view)"])
    elif zone is not None:
        rows.append(["View zone", f"{_deg(zone.angle)} of rotation (turntable)"])
        angles = f"{_deg(zone.first, True)} … {_deg(zone.last, True)}"
        if zone.step is not None and zone.views > 1:
            angles += f" · {_deg(abs(zone.step))} apart"
        rows.append(["View angles", angles])
    distance = zone.distance if zone is not None else (
        printer.viewing_distance if printer is not None else None)
    if distance is not None:
        rows.append(["Viewing distance", _mm(distance)])
    pitch = _number(camera.get("dx", [None])[0]) if isinstance(camera.get("dx"), list) else None
    if zone is not None and zone.kind == "stereogram" and pitch and printer is not None:
        plate_w, plate_h = printer.h2_width, height * pitch
        subtends = math.degrees(2.0 * math.atan(plate_w / (2.0 * zone.distance)))
        rows.append(["Plate (H2)", f"{_num(plate_w)} × {_num(plate_h)} mm · "
                     f"subtends {_deg(subtends)}"])
        if printer.views == n:
            rows.append(["Master (H1)", f"{n} slits × {_mm(printer.slit_width)} · "
                         f"magnification {_num(printer.magnification, 3)}"])
    software = attrs.get("software")
    if isinstance(software, str):
        key = attrs.get("render_key")
        rows.append(["Rendered by", f"holostream {software}"
                     + (f" · key {key[:8]}" if isinstance(key, str) else "")])
    return rows


def _flat(value: Any) -> bool:
    """Scalars, or a list of scalars or of lists of scalars: printed on one line."""
    def scalar(v: Any) -> bool:
        return v is None or isinstance(v, str | int | float | bool)
    return scalar(value) or (isinstance(value, list) and all(
        scalar(v) or (isinstance(v, list) and all(scalar(w) for w in v)) for v in value))


def _compact(value: Any) -> str:
    return json.dumps(value, ensure_ascii=False, default=str)


def _wrapped(tokens: list[str], column: int, indent: int, width: int) -> str:
    """``[t0, t1, …]`` starting at ``column``, broken after commas before ``width``,
    continuation lines indented by ``indent`` spaces."""
    lines, line, col = [], "[", column + 1
    for i, token in enumerate(tokens):
        piece = token + ("," if i < len(tokens) - 1 else "]")
        if col + 1 + len(piece) > width and (line != "[" or column + 1 > indent):
            lines.append(line)
            line, col = " " * indent + piece, indent + len(piece)
        else:
            sep = "" if line in ("[", "") else " "
            line, col = line + sep + piece, col + len(sep) + len(piece)
    lines.append(line)
    return "\n".join(lines)


def pretty_json(value: Any, indent: int = 0, width: int = 54, column: int = 0) -> str:
    """``value`` as JSON, objects indented two spaces a level; lists of scalars (and of
    short scalar lists, like per-view vectors) filled into lines of ``width`` with a
    hanging indent. Every value in full: ``json.loads`` gives ``value`` back."""
    pad, inner = "  " * indent, "  " * (indent + 1)
    if isinstance(value, dict):
        if not value:
            return "{}"
        items = []
        for k, v in value.items():
            head = f"{inner}{_compact(str(k))}: "
            items.append(head + pretty_json(v, indent + 1, width, len(head)))
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(value, list | tuple):
        if not value:
            return "[]"
        if _flat(list(value)):
            tokens = [_compact(v) for v in value]
            return _wrapped(tokens, column, len(inner), width)
        items = [inner + pretty_json(v, indent + 1, width, len(inner)) for v in value]
        return "[\n" + ",\n".join(items) + "\n" + pad + "]"
    return _compact(value)


def provenance_sections(frames: FrameStore, post: PostParams,
                        scan: dict[str, Any] | None = None) -> list[dict[str, str]]:
    """The folded-away provenance: ``[{"title": …, "text": pretty JSON}, …]``."""
    attrs = {k: v for k, v in frames.attrs.items() if k not in BOOKKEEPING}
    sections = [{"title": f"Frame store {frames.path.name} (the render's attributes)",
                 "text": pretty_json(attrs)}]
    if scan is not None:
        sections.append({"title": "Scan (the source volume store's attributes)",
                         "text": pretty_json({k: v for k, v in scan.items()
                                              if k not in SCAN_STATISTICS})})
    sections.append({"title": "This page's post-processing of the views",
                     "text": pretty_json(post.to_dict())})
    return sections


def _kind(frames: FrameStore) -> str | None:
    camera = frames.attrs.get("camera")
    return camera.get("kind") if isinstance(camera, dict) else None


def _count(n: int, noun: str) -> str:
    """``1 row``, ``3 rows``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def _grid_noun(frames: FrameStore) -> str:
    return "hogel" if _kind(frames) == "hogel" else "view"


def subtitle(frames: FrameStore) -> str:
    """``Holographic stereogram · 100 views`` (or turntable views); a grid's
    ``Full-parallax stereogram · 4 × 16 views`` (or ``Hogels · 64 × 64 hogels``)."""
    what = {"stereogram": "Holographic stereogram", "turntable": "Turntable views",
            "sheared-grid": "Full-parallax stereogram", "perspective": "Perspective views",
            "hogel": "Hogels"}.get(_kind(frames), "Views")
    grid = view_grid(frames)
    if grid is None:
        return f"{what} · {frames.views} views"
    return f"{what} · {grid[0]} × {grid[1]} {_grid_noun(frames)}s"


def view_angles(frames: FrameStore) -> list[float] | None:
    """Each view's angle (degrees) from the camera attributes, if they hold one per view."""
    camera = frames.attrs.get("camera")
    return _numbers(camera.get("angle"), frames.views) if isinstance(camera, dict) else None


# ---------------------------------------------------------------- the folder

def _template(name: str) -> str:
    return (resources.files("holostream.outputs") / TEMPLATE / name).read_text("utf-8")


def page(title: str, data: dict[str, Any]) -> str:
    """``index.html`` with the title and the data (JSON, safe inside ``<script>``)."""
    blob = json.dumps(data, default=str).replace("<", "\\u003c").replace(">", "\\u003e")
    blob = blob.replace("&", "\\u0026")
    return _template("index.html").replace("{{TITLE}}", html.escape(title)) \
        .replace("{{DATA}}", blob)


def write_viewer(frames: FrameStore, views: list[int], out: str | Path,
                 post: PostParams | None = None, title: str | None = None,
                 overwrite: bool = False, progress: bool = True) -> Path:
    """Write the viewer folder ``out`` (see the module); returns its ``index.html``.

    The default title is the scan's description (else the frame store's name)."""
    post = dataclasses.replace(post or PostParams(), bits=8)
    grid = view_grid(frames)
    if grid is not None and grid[0] > 1 and list(views) != list(range(frames.views)):
        raise ParameterError(f"the viewer walks the whole {grid[0]} × {grid[1]} view grid: "
                             f"{len(views)} of its {frames.views} views are selected; drop "
                             "--views (and render the missing views)", frames.path)
    scan = source_volume(frames)
    if title is None:
        described = (scan or {}).get("description")
        title = " ".join(described.split()) if isinstance(described, str) and \
            described.strip() else frames.path.name
    angles = view_angles(frames)
    entries = []
    shown = None
    with OutputDir(out, overwrite) as tmp, Progress("viewer", len(views), "views",
                                                    enabled=progress) as bar:
        (tmp / "views").mkdir()
        for v in views:
            image = render_view(frames, v, post)
            shown = image.shape[:2]
            name = f"views/{view_name(v, frames.views, '.png')}"
            write_image(tmp / name, image)
            entry: dict[str, Any] = {"view": v, "src": name}
            if grid is not None:
                entry["row"], entry["column"] = divmod(v, grid[1])
            if angles is not None:
                entry["angle"] = _deg(angles[v], True)
            entries.append(entry)
            bar.update()
        assert shown is not None
        data = {"title": title, "subtitle": subtitle(frames), "width": shown[1],
                "height": shown[0],
                "views": entries, "summary": summary_rows(frames, views, scan, shown),
                **({"grid": list(grid), "noun": _grid_noun(frames)}
                   if grid is not None and grid[0] > 1 else {}),
                "provenance": provenance_sections(frames, post, scan)}
        for asset in ASSETS:
            (tmp / asset).write_text(_template(asset), "utf-8")
        (tmp / "index.html").write_text(page(title, data), "utf-8")
        write_manifest(tmp / MANIFEST, manifest("viewer", frames, views=views,
                                                post=post.to_dict(),
                                                files=["index.html", *ASSETS,
                                                       *(e["src"] for e in entries)]))
    return Path(out) / "index.html"
