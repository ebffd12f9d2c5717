"""A static web page that shows a frame store as a hologram would (no server needed).

``write_viewer`` writes a folder::

    OUT/index.html        the page; the view list and the information panel inlined as JSON
    OUT/viewer.js, .css   from the package's ``viewer_template/``
    OUT/views/view_NNNN.png   each view, 8-bit, post-processed exactly as ``export png``
    OUT/export.json       what was written, from what, with which parameters

Moving the pointer or a finger across the image chooses the view under it (left edge =
view 0, the leftmost eyepoint), as do the arrow keys, Home/End and a slider. Beside it
a panel shows the camera (view zone, viewing distance), the printer geometry and the
render's provenance, read defensively from the store's attributes: whatever is there.
"""

from __future__ import annotations

import dataclasses
import html
import json
import math
from importlib import resources
from pathlib import Path
from typing import Any

from holostream.outputs.images import write_image
from holostream.outputs.output import MANIFEST, OutputDir, manifest, write_manifest
from holostream.outputs.postprocess import PostParams, background_of, render_view
from holostream.outputs.sequence import view_name
from holostream.progress import Progress
from holostream.store.frames import FrameStore

TEMPLATE = "viewer_template"
ASSETS = ("viewer.js", "viewer.css")
_UNITS = {"slit_width": "mm", "viewing_distance": "mm", "h2_width": "mm", "h1_width": "mm",
          "eyepoint_spacing": "mm", "view_zone_width": "mm", "z_c": "mm", "x_c": "mm",
          "field_of_view": "°", "angle": "°", "angles": "°"}
_HIDDEN = {"tasks", "done", "camera", "printer", "holostream", "background", "render_key",
           "software"}


def _number(value: float) -> str:
    return f"{value:.6g}" if isinstance(value, float) else str(value)


def format_value(key: str, value: Any, limit: int = 240) -> str:
    """A readable one-line form of an attribute value (lists summarised, units added)."""
    unit = _UNITS.get(key, "")
    if isinstance(value, bool):
        text = "yes" if value else "no"
    elif isinstance(value, int | float):
        if isinstance(value, float) and not math.isfinite(value):
            text = str(value)
        else:
            text = _number(value) + (f" {unit}" if unit and unit != "°" else unit)
    elif value is None:
        text = "—"
    elif isinstance(value, list) and value and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        if len(value) <= 6:
            text = ", ".join(_number(v) for v in value)
        else:
            text = f"{_number(min(value))} … {_number(max(value))} ({len(value)} values)"
        text += f" {unit}" if unit and unit != "°" else unit
    elif isinstance(value, str):
        text = value
    else:
        text = json.dumps(value, default=str, separators=(", ", ": "))
    text = " ".join(text.split())
    return text if len(text) <= limit else text[:limit - 1] + "…"


def _rows(mapping: Any) -> list[list[str]]:
    if isinstance(mapping, dict):
        return [[str(k), format_value(str(k), v)] for k, v in mapping.items()]
    return [["value", format_value("", mapping)]] if mapping is not None else []


def viewing_rows(attrs: dict[str, Any]) -> list[list[str]]:
    """View zone, viewing distance and the like, from the printer geometry if readable,
    else from whatever the camera attributes hold."""
    from holostream.errors import HolostreamError
    from holostream.params import PrinterGeometry

    rows: list[list[str]] = []
    printer, camera = attrs.get("printer"), attrs.get("camera")
    if isinstance(printer, dict):
        try:
            geo = PrinterGeometry.from_dict(
                {k: v for k, v in printer.items()
                 if k in {f.name for f in dataclasses.fields(PrinterGeometry)}})
        except (HolostreamError, TypeError, ValueError):
            geo = None
        if geo is not None:
            rows += [["view zone width", format_value("view_zone_width", geo.view_zone_width)],
                     ["viewing distance", format_value("viewing_distance",
                                                       geo.viewing_distance)],
                     ["eyepoint spacing", format_value("eyepoint_spacing",
                                                       geo.eyepoint_spacing)],
                     ["field of view", format_value("field_of_view", geo.field_of_view)],
                     ["hologram (H2) width", format_value("h2_width", geo.h2_width)]]
    have = {r[0] for r in rows}
    if isinstance(camera, dict):
        for key, label in (("view_zone_width", "view zone width"),
                           ("viewing_distance", "viewing distance"),
                           ("kind", "camera"), ("angle", "view angles")):
            if key in camera and label not in have:
                rows.append([label, format_value(key, camera[key])])
    return rows


def viewer_info(frames: FrameStore, views: list[int], post: PostParams,
                shown: tuple[int, int]) -> list[dict[str, Any]]:
    """The information panel's sections: ``[{"title": …, "rows": [[key, text], …]}, …]``."""
    attrs = frames.attrs
    v, h, w = frames.shape
    hologram = [["views", f"{len(views)} shown of {v}"], ["frame size", f"{w} × {h} px"],
                ["shown size", f"{shown[1]} × {shown[0]} px"],
                ["background", format_value("", list(background_of(frames, post)))]]
    sections = [{"title": "Hologram", "rows": hologram}]
    viewing = viewing_rows(attrs)
    if viewing:
        sections.append({"title": "Viewing", "rows": viewing})
    for key, title in (("camera", "Camera"), ("printer", "Printer")):
        if attrs.get(key) is not None:
            sections.append({"title": title, "rows": _rows(attrs[key])})
    marker = attrs.get("holostream") if isinstance(attrs.get("holostream"), dict) else {}
    provenance = [["render key", format_value("", attrs.get("render_key"))],
                  ["software", format_value("", attrs.get("software",
                                                          marker.get("software")))],
                  ["store", frames.path.name]]
    if marker:
        provenance.append(["format", f"{marker.get('format')} v{marker.get('version')}"])
    provenance += [[str(k), format_value(str(k), val)] for k, val in attrs.items()
                   if k not in _HIDDEN]
    sections.append({"title": "Provenance", "rows": provenance})
    sections.append({"title": "Post-processing", "rows": _rows(post.to_dict())})
    return sections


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
    """Write the viewer folder ``out`` (see the module); returns its ``index.html``."""
    post = dataclasses.replace(post or PostParams(), bits=8)
    title = title or f"holostream — {frames.path.name}"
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
            entries.append({"view": v, "src": name})
            bar.update()
        assert shown is not None
        data = {"title": title, "width": shown[1], "height": shown[0], "views": entries,
                "info": viewer_info(frames, views, post, shown)}
        for asset in ASSETS:
            (tmp / asset).write_text(_template(asset), "utf-8")
        (tmp / "index.html").write_text(page(title, data), "utf-8")
        write_manifest(tmp / MANIFEST, manifest("viewer", frames, views=views,
                                                post=post.to_dict(),
                                                files=["index.html", *ASSETS,
                                                       *(e["src"] for e in entries)]))
    return Path(out) / "index.html"
