"""``holostream info``: what a store holds, in words, and its histogram as a plot."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from holostream.config import fitting_presets
from holostream.store.ngff import levels_info
from holostream.store.units import describe_units, is_label_volume, value_units
from holostream.store.volume import VolumeStore

_LETTERS = {(0, 1): "L", (0, -1): "R", (1, 1): "P", (1, -1): "A", (2, 1): "S", (2, -1): "I"}
_WORDS = {"L": "left", "R": "right", "P": "posterior", "A": "anterior", "S": "superior",
          "I": "inferior"}
#: named views as the LPS letters their index axes z, y, x point to
VIEWS = {"anterior": "PIL", "posterior": "AIR", "left": "RIP", "right": "LIA",
         "superior": "IPR", "inferior": "SPL"}


def orientation_code(axes: Any) -> str | None:
    """``'PIL'``: the patient direction each index axis (z, y, x) points to most."""
    if axes is None:
        return None
    code = ""
    for vec in axes:
        v = np.asarray(vec, float)
        i = int(np.argmax(np.abs(v)))
        code += _LETTERS[(i, 1 if v[i] > 0 else -1)]
    return code


def describe_orientation(axes: Any) -> str:
    code = orientation_code(axes)
    if code is None:
        return "unknown (the source has no patient orientation)"
    words = ", ".join(f"{a} → {_WORDS[c]}" for a, c in zip("zyx", code, strict=True))
    view = next((name for name, c in VIEWS.items() if c == code), None)
    article = "an" if view and view[0] in "aeiou" else "a"
    return f"{code} ({words})" + (f"; planes face {article} {view} viewer" if view else "")


def info_dict(store: VolumeStore) -> dict[str, Any]:
    """The facts ``holostream info`` prints, as a dict (also for ``--json``)."""
    a = store.attrs
    return {
        "path": str(store.path),
        "shape": list(store.shape),
        "dtype": str(store.dtype),
        "spacing_mm": list(store.spacing),
        "origin_mm": a.get("origin"),
        "orientation": orientation_code(store.geometry.axes),
        "modality": a.get("modality"),
        "value_range": a.get("value_range"),
        "units": value_units(store),
        "labels": is_label_volume(store),
        "presets": [] if is_label_volume(store) else fitting_presets(value_units(store)),
        "description": a.get("description"),
        "content_key": store.content_key,
        "compressor": a.get("compressor"),
        "provenance_format": a.get("provenance", {}).get("format"),
        "notes": a.get("provenance", {}).get("notes", []),
        "ome_zarr": levels_info(store.group),
        "arrays": [{"name": s.name, "shape": list(s.shape), "dtype": s.dtype,
                    "current": s.current, "reason": s.reason} for s in store.status()],
    }


def format_info(store: VolumeStore, width: int = 50, rows: int = 16) -> str:
    """A human-readable summary with a text plot of the histogram."""
    d = info_dict(store)
    z, y, x = d["shape"]
    sz, sy, sx = d["spacing_mm"]
    lo, hi = _value_range(d["value_range"])
    lines = [
        f"volume store  {d['path']}",
        f"  shape       {z} planes x {y} rows x {x} columns (z, y, x)",
        f"  spacing     {sz:g} x {sy:g} x {sx:g} mm"
        f"  (extent {z * sz:.1f} x {y * sy:.1f} x {x * sx:.1f} mm)",
        f"  dtype       {d['dtype']}",
        f"  values      {lo:g} .. {hi:g}",
        f"  units       {describe_units(d['units'])}"
        + ("; a label volume (segmentation)" if d["labels"] else ""),
        f"  presets     {', '.join(d['presets']) or 'none (classify with --labels)'}"
        " (the shipped mappings that fit these values)",
        f"  modality    {d['modality'] or 'unknown'}",
        f"  orientation {describe_orientation(store.geometry.axes)}",
        f"  origin      {_vec(d['origin_mm'])} mm (LPS)",
        f"  source      {d['provenance_format']}: {d['description']}",
        f"  content key {d['content_key']}",
        f"  OME-Zarr    {_levels(d['ome_zarr'])}",
    ]
    for note in d["notes"]:
        lines.append(f"  note        {note}")
    lines.append("  arrays")
    for arr in d["arrays"]:
        state = "current" if arr["current"] else arr["reason"] or "stale"
        shape = " x ".join(str(n) for n in arr["shape"])
        lines.append(f"    {arr['name']:<10} {shape:<22} {arr['dtype']:<8} {state}")
    lines.append("  histogram (log counts)")
    lines.extend("    " + row for row in text_histogram(store.attrs.get("histogram"), width, rows))
    return "\n".join(lines)


def _levels(ome: dict[str, Any] | None) -> str:
    if ome is None:
        return "no (a store of an older holostream)"
    return f"NGFF {ome['version']}, levels " + ", ".join(
        f"{lv['path']} {'x'.join(map(str, lv['shape']))}" for lv in ome["levels"])


def _vec(v: Any) -> str:
    return "(" + ", ".join(f"{c:.2f}" for c in v) + ")" if v else "unknown"


def _value_range(value: Any) -> tuple[float, float]:
    """``(lo, hi)`` from the stored value range, NaN for anything missing or malformed."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        return math.nan, math.nan
    return lo, hi


def _clean_histogram(hist: Any) -> tuple[np.ndarray, np.ndarray]:
    """Edges and counts of a stored histogram, made safe to show: counts that are
    negative, NaN or Inf become 0; missing or mismatched edges become bin numbers."""
    try:
        counts = np.asarray(hist.get("counts", []), float).ravel()
        edges = np.asarray(hist.get("edges", []), float).ravel()
    except (AttributeError, TypeError, ValueError):
        counts, edges = np.zeros(0), np.zeros(0)
    counts = np.where(np.isfinite(counts) & (counts > 0), counts, 0.0)
    if edges.size != counts.size + 1:
        edges = np.arange(counts.size + 1, dtype=float)
    return edges, counts


def _regroup(hist: Any, rows: int) -> tuple[np.ndarray, np.ndarray]:
    edges, counts = _clean_histogram(hist)
    n = len(counts)
    if n <= rows:
        return edges, counts
    groups = np.array_split(np.arange(n), rows)
    return (np.array([edges[g[0]] for g in groups] + [edges[-1]]),
            np.array([counts[g].sum() for g in groups]))


def text_histogram(hist: Any, width: int = 50, rows: int = 16) -> list[str]:
    """One line per bin group: value range, a bar of log-scaled length, the count.

    Never fails on a malformed histogram (NaN/Inf edges, negative or zero counts)."""
    edges, counts = _regroup(hist, max(int(rows), 1))
    if counts.size == 0:
        return ["(no histogram)"]
    top = math.log10(float(counts.max()) + 1)
    out = []
    for i, c in enumerate(counts):
        bar = "#" * int(round(width * math.log10(c + 1) / top)) if top > 0 else ""
        out.append(f"{edges[i]:>9.6g} .. {edges[i + 1]:<9.6g} {bar:<{width}} {int(c)}")
    return out


def plot_histogram(store: VolumeStore, png: str | Path, size: tuple[int, int] = (640, 320)
                   ) -> Path:
    """Write the histogram as a PNG bar chart (log counts) with Pillow."""
    from PIL import Image, ImageDraw

    edges, counts = _clean_histogram(store.attrs.get("histogram"))
    if counts.size == 0:
        counts, edges = np.zeros(1), np.zeros(2)
    w, h = size
    margin = 30
    img = Image.new("RGB", size, "white")
    draw = ImageDraw.Draw(img)
    logc = np.log10(counts + 1)
    top = float(logc.max()) or 1.0
    bw = (w - 2 * margin) / len(counts)
    for i, c in enumerate(logc):
        x0 = margin + i * bw
        draw.rectangle([x0, h - margin - (h - 2 * margin) * c / top, x0 + max(bw - 1, 1),
                        h - margin], fill=(40, 90, 160))
    draw.line([margin, h - margin, w - margin, h - margin], fill="black")
    draw.text((margin, h - margin + 5), f"{edges[0]:g}", fill="black")
    draw.text((w - margin - 40, h - margin + 5), f"{edges[-1]:g}", fill="black")
    draw.text((margin, 5), f"{store.path.name}: value histogram (log counts)",
              fill="black")
    png = Path(png)
    img.save(png)
    return png
