"""TIFF stacks: one multi-page file (page k = plane k), or a folder of single-page files
in natural numeric order, read with tifffile one page at a time.

Spacing comes from ImageJ metadata (``spacing`` and ``unit``) and the XResolution /
YResolution tags (with ResolutionUnit centimetre or inch, or ImageJ's unit), else from
``--input-spacing``, else 1 mm (noted).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from holostream.errors import InputError
from holostream.store.limits import check_volume_size
from holostream.store.readers._common import (
    ReaderSource,
    library_messages,
    natural_key,
    resolve_spacing,
    store_dtype,
    unit_to_mm,
)
from holostream.store.readers.options import ReaderOptions
from holostream.store.source import Geometry

TIFF_SUFFIXES = (".tif", ".tiff")
#: the loggers tifffile reports damaged files on
TIFF_LOGGERS = ("tifffile",)


def _tifffile() -> Any:
    import tifffile

    return tifffile


def _open(path: Path) -> Any:
    tifffile = _tifffile()
    try:
        return tifffile.TiffFile(str(path))
    except FileNotFoundError:
        raise InputError("no such file", path) from None
    except (tifffile.TiffFileError, OSError, ValueError, EOFError) as exc:
        raise InputError(f"not a readable TIFF file ({exc})", path) from None


def _check_page(page: Any, where: str, path: Path) -> None:
    if int(getattr(page, "samplesperpixel", 1)) > 1:
        raise InputError(f"{where} has {page.samplesperpixel} samples per pixel (RGB or "
                         "multi-channel); holostream reads single-channel images", path)
    if len(page.shape) != 2:
        raise InputError(f"{where} has shape {page.shape}, not a 2-D image", path)


class TiffStackSource(ReaderSource):
    """Pages of one TIFF file (kept open), or one page from each file of a folder."""

    def __init__(self, files: list[Path], tif: Any | None) -> None:
        self._files = files
        self._tif = tif
        self._pages: list[Any] | None = None

    def read_plane(self, k: int) -> np.ndarray:
        k = self._check_index(k)
        try:
            with self._lock, library_messages("tifffile", TIFF_LOGGERS, self.notes):
                if self._tif is not None:
                    assert self._pages is not None
                    arr = self._pages[k].asarray()
                    where, path = f"page {k}", self._files[0]
                else:
                    path, where = self._files[k], "page 0"
                    with _open(path) as tif:
                        arr = tif.pages[0].asarray()
        except InputError:
            raise
        except Exception as exc:  # codec missing, corrupt strip ...
            raise InputError(f"cannot decode {where} ({exc})", path) from None
        if arr.shape != self.shape[1:]:
            raise InputError(f"{where} has shape {arr.shape}, expected {self.shape[1:]}", path)
        return np.array(arr, dtype=self.dtype)

    def close(self) -> None:
        with self._lock:
            if self._tif is not None:
                self._tif.close()
                self._tif = None


def _spacing_from_tags(page: Any, imagej: dict[str, Any] | None) -> dict[str, float]:
    """Whatever of sz, sy, sx (mm) the tags and ImageJ metadata give; ``inch`` = 1 marks
    sizes from a resolution in dots per inch (often a writer's default, so noted)."""
    out: dict[str, float] = {}
    ij_mm = unit_to_mm(imagej.get("unit")) if imagej else None
    if imagej and ij_mm is not None and imagej.get("spacing"):
        out["sz"] = float(imagej["spacing"]) * ij_mm
    tags = page.tags
    unit_tag = tags.get("ResolutionUnit")
    unit = int(unit_tag.value) if unit_tag is not None else 2
    per_unit = {2: 25.4, 3: 10.0}.get(unit, ij_mm if unit == 1 else None)
    if per_unit is None:
        return out
    if unit == 2 and tags.get("XResolution") is not None:
        out["inch"] = 1.0
    for name, key in (("XResolution", "sx"), ("YResolution", "sy")):
        tag = tags.get(name)
        if tag is None:
            continue
        num, den = tag.value if isinstance(tag.value, tuple) else (tag.value, 1)
        if num and den and num / den > 0:
            out[key] = per_unit * den / num
    return out


def open_tiff(path: str, options: ReaderOptions) -> TiffStackSource:
    """A multi-page TIFF file or a folder of single-page TIFF files.

    What tifffile logs goes into the provenance notes, never to stderr; a file whose
    pages or page data end early is refused as truncated, naming the page."""
    _tifffile()  # imported before its logger is redirected
    notes: list[str] = []
    with library_messages("tifffile", TIFF_LOGGERS, notes) as caught:
        return _open_tiff(Path(path), options, notes, caught)


def _open_tiff(p: Path, options: ReaderOptions, notes: list[str],
               caught: list[str]) -> TiffStackSource:
    if p.is_dir():
        files = sorted((f for f in p.iterdir() if f.is_file() and
                        f.suffix.lower() in TIFF_SUFFIXES and not f.name.startswith(".")),
                       key=lambda f: natural_key(f.name))
        if not files:
            raise InputError("folder holds no .tif / .tiff files", p)
        first_shape = first_dtype = None
        tags: dict[str, float] = {}
        for i, f in enumerate(files):
            with _open(f) as tif:
                if len(tif.pages) != 1:
                    raise InputError(f"holds {len(tif.pages)} pages; a folder of TIFFs must "
                                     "hold one slice per file", f)
                page = tif.pages[0]
                _check_page(page, "page 0", f)
                _check_extent(page, "page 0", f)
                if first_shape is None:
                    first_shape, first_dtype = page.shape, page.dtype
                    tags = _spacing_from_tags(page, tif.imagej_metadata)
                elif page.shape != first_shape or page.dtype != first_dtype:
                    raise InputError(f"slice {i} is {page.shape[0]}x{page.shape[1]} "
                                     f"{page.dtype}, but {files[0].name} is "
                                     f"{first_shape[0]}x{first_shape[1]} {first_dtype}", f)
        shape = (len(files), *first_shape)
        disk, tif_open, pages = np.dtype(first_dtype), None, []
        src_files = files
        desc = f"{len(files)} TIFF files {files[0].name} … {files[-1].name}"
    else:
        tif_open = _open(p)
        try:
            _check_page_chain(tif_open, p, caught)
            shape, disk, tags, pages = _inspect_file(tif_open, p)
            for i, page in enumerate(pages):
                _check_extent(page, f"page {i}", p)
        except BaseException:
            tif_open.close()
            raise
        src_files = [p]
        desc = f"TIFF {p.name} ({shape[0]} pages)"
    dtype = store_dtype(disk, p, notes)
    try:
        check_volume_size(shape, disk, p, options.out_dir)
    except BaseException:
        if tif_open is not None:
            tif_open.close()
        raise
    from_file = None
    if tags.pop("inch", None) and "sx" in tags and options.spacing is None:
        notes.append(f"pixel size {tags['sx']:.4g} mm from the TIFF resolution tags "
                     f"({25.4 / tags['sx']:.0f} dpi); if that is a writer's default, "
                     "give --input-spacing")
    if "sx" in tags or "sy" in tags:
        sx = tags.get("sx", tags.get("sy"))
        sy = tags.get("sy", sx)
        sz = tags.get("sz")
        if sz is None:
            sz = sx
            if options.spacing is None:
                notes.append("slice spacing not in the TIFF; assumed equal to the pixel width "
                             "(give it with --input-spacing)")
        from_file = (sz, sy, sx)
    elif "sz" in tags:
        notes.append("only the slice spacing is in the TIFF; pixel size assumed 1 mm "
                     "(give it with --input-spacing)")
        from_file = (tags["sz"], 1.0, 1.0)
    spacing = resolve_spacing(options, from_file, notes, "the TIFF tags",
                              field="the resolution / spacing tags", where=p)
    src = TiffStackSource(src_files, tif_open)
    if tif_open is not None:
        src._pages = pages
    src._setup(fmt="tiff", shape=shape, dtype=dtype, geometry=Geometry(spacing=spacing),
               files=src_files, notes=notes, params={"spacing": list(spacing)},
               description=f"{desc}, {shape[1]}x{shape[2]} {disk.name}")
    try:  # decode one page now: a missing codec (LZW, JPEG need imagecodecs) fails here
        src.read_plane(0)
    except BaseException:
        src.close()
        raise
    return src


#: tifffile's messages when the chain of pages (IFDs) breaks: an offset past the end
#: of the file, or a page whose tags cannot be read
_PAST_END = re.compile(r"invalid (page offset|offset to page|next page)")
_DAMAGED = re.compile(r"corrupted tag list|invalid circular reference")


def _check_page_chain(tif: Any, path: Path, caught: list[str]) -> None:
    """Refuse a multi-page file whose chain of pages ends early (tifffile only logs it)."""
    readable = len(tif.pages)  # reads every page's offset
    if any(_PAST_END.search(m) for m in caught):
        what = "truncated"
    elif any(_DAMAGED.search(m) for m in caught):
        what = "truncated or damaged"
    else:
        return
    declared = ""
    try:
        shape = tif.series[0].shape
        n = int(np.prod(shape[:-2])) if len(shape) > 2 else 1
        if n > readable:
            declared = f" of the {n} its metadata declares"
    except Exception:  # the metadata is as damaged as the pages: say nothing of it
        pass
    pages = "page" if readable == 1 else "pages"
    raise InputError(f"{what}: page {readable} cannot be read ({readable} {pages} "
                     f"readable{declared})", path)


def _check_extent(page: Any, where: str, path: Path) -> None:
    """Refuse a page whose image data lies (partly) past the end of the file."""
    offsets = getattr(page, "dataoffsets", ()) or ()
    counts = getattr(page, "databytecounts", ()) or ()
    end = max((int(o) + int(c) for o, c in zip(offsets, counts, strict=False)), default=0)
    size = path.stat().st_size
    if end > size:
        raise InputError(f"truncated: {where} needs bytes up to {end}, the file has {size}",
                         path)


def _inspect_file(tif: Any, path: Path) -> tuple[tuple[int, int, int], np.dtype,
                                                  dict[str, float], list[Any]]:
    """Shape, dtype, tag spacing and pages of a multi-page file; all pages must agree."""
    if len(tif.pages) == 0:
        raise InputError("TIFF has no pages", path)
    first = tif.pages[0]
    _check_page(first, "page 0", path)
    if len(tif.series) == 1:  # tifffile groups pages of equal shape and type in a series
        series = tif.series[0]
        pages = list(series.pages)
        if len(series.shape) < 2 or int(np.prod(series.shape[:-2])) != len(pages) or \
                tuple(series.shape[-2:]) != tuple(first.shape):
            raise InputError(f"TIFF series of shape {series.shape} ({series.axes}) is not a "
                             "stack of 2-D slices", path)
    else:  # several series: find the page that differs
        tif.pages.useframes = False
        pages = list(tif.pages)
        for i, page in enumerate(pages[1:], start=1):
            _check_page(page, f"page {i}", path)
            if page.shape != first.shape or page.dtype != first.dtype:
                raise InputError(f"page {i} is {'x'.join(map(str, page.shape))} "
                                 f"{page.dtype}, but page 0 is "
                                 f"{'x'.join(map(str, first.shape))} {first.dtype}", path)
    if len(pages) == 1:
        raise InputError("TIFF holds a single 2-D image; a volume needs a multi-page TIFF "
                         "or a folder of slices", path)
    shape = (len(pages), int(first.shape[0]), int(first.shape[1]))
    return shape, np.dtype(first.dtype), _spacing_from_tags(first, tif.imagej_metadata), pages
