"""DICOM series reader: a folder of slices (or one file, or enhanced multi-frame files)
as a :class:`~holostream.store.source.PlaneSource`, one plane decoded per read.

Opening reads every file's header (pixel data deferred), groups the images by series,
orders the chosen series by each slice's position projected on the slice normal
(never by file name), and checks sizes, orientations, spacing and pixel-data lengths.
``read_plane(k)`` decodes one slice with pydicom (pylibjpeg plugins for JPEG, JPEG-LS,
JPEG 2000 and RLE) and applies its own Rescale Slope / Intercept.

Only the whitelisted fields below are ever read into the source, its provenance, its
description or its messages; patient, study and institution fields and instance UIDs
never are (the series UID appears only as a hash).
"""

from __future__ import annotations

import hashlib
import math
import os
import threading
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pydicom
from pydicom.dataset import Dataset
from pydicom.errors import InvalidDicomError
from pydicom.pixels import apply_modality_lut, as_pixel_options, get_decoder
from pydicom.uid import (
    UID,
    DeflatedExplicitVRLittleEndian,
    ExplicitVRBigEndian,
    ExplicitVRLittleEndian,
    ImplicitVRLittleEndian,
)

from holostream.errors import InputError
from holostream.store.limits import check_volume_size
from holostream.store.positions import check_positions
from holostream.store.readers._common import check_spacing, library_messages
from holostream.store.readers.options import ReaderOptions
from holostream.store.source import Geometry, PlaneSource, Provenance, Vec3, file_digest
from holostream.store.units import GY, HU

#: the loggers pydicom and its decoding plugins report on (a failing plugin logs its
#: traceback there before pydicom raises): their records go to holostream's debug log
PYDICOM_LOGGERS = ("pydicom", "pylibjpeg", "openjpeg")
#: elements larger than this stay on disk while headers are read
DEFER_BYTES = 4096
#: (tag, keyword) of the pixel data elements, in order of preference
PIXEL_TAGS = ((0x7FE00010, "PixelData"), (0x7FE00008, "FloatPixelData"),
              (0x7FE00009, "DoubleFloatPixelData"))
#: integer output types, smallest first; the first that holds the rescaled range is used
INT_DTYPES = (np.uint8, np.int8, np.uint16, np.int16, np.int32)
#: direction cosines agreeing within this are one orientation
ORIENTATION_TOL = 1e-3
#: pixel spacings agreeing within this fraction are one spacing
SPACING_RTOL = 1e-3
GREYSCALE = ("MONOCHROME1", "MONOCHROME2")


@dataclass
class _File:
    """What one file contributes: where its pixels are and how to decode them."""

    path: Path
    ts: UID
    keyword: str
    value_tell: int
    opts: dict[str, Any]
    rows: int
    cols: int
    photometric: str
    lo: int
    hi: int
    frames: int
    series_uid: str
    series_number: int | None
    modality: str | None
    series_desc: str
    sop_class: str
    thickness: float | None
    between: float | None
    lut: Dataset | None = None
    #: RT Dose's DoseUnits (``GY`` or ``RELATIVE``) when its DoseGridScaling was applied
    dose_units: str | None = None
    #: DICOM SEG: the stored value from which a pixel belongs to its frame's segment
    seg_threshold: float = 1.0
    #: whether the file has a Rescale Intercept (top level or per frame), and its type
    has_rescale: bool = False
    rescale_type: str | None = None
    planes: list[_Plane] = field(default_factory=list)
    #: the file's path relative to the folder opened (its name for a file opened alone)
    name: str = ""

    @property
    def float_data(self) -> bool:
        return self.keyword != "PixelData"


@dataclass
class _Plane:
    """One image (a file, or one frame of a multi-frame file)."""

    file: _File
    frame: int | None
    ipp: np.ndarray | None
    iop: np.ndarray | None
    pixel_spacing: tuple[float, float] | None
    slope: float
    intercept: float
    location: float | None
    instance: int | None
    #: DICOM SEG: the frame's ReferencedSegmentNumber
    segment: int | None = None
    #: DICOM SEG: ``(frame, segment)`` of every frame at this plane's position (merged)
    members: tuple[tuple[int, int], ...] = ()

    @property
    def label(self) -> str:
        name = self.file.name or self.file.path.name
        return name if self.frame is None else f"{name} frame {self.frame + 1}"


def open_dicom(path: str, options: ReaderOptions) -> PlaneSource:
    """Open a DICOM series (a folder, or one file) as a plane source.

    Raises :class:`InputError` naming the file or folder for anything that stops the
    series being read as a volume.
    """
    return DicomSource(path, options)


class DicomSource(PlaneSource):
    """A DICOM series ordered by slice position; planes decoded one at a time."""

    def __init__(self, path: str | Path, options: ReaderOptions | None = None) -> None:
        opts = options or ReaderOptions()
        root = Path(path)
        self.path = root
        files = _scan(root)
        series = _pick_series(files, opts.series, root)
        planes = [p for f in series for p in f.planes]
        _check_consistent(planes)
        notes: list[str] = []
        planes = merge_segments(planes, notes)
        planes, positions, ordering, normal = _order(planes, root, notes)
        gap_note = check_positions(positions, root, opts.allow_gaps, [p.label for p in planes])
        if gap_note:
            notes.append(gap_note)

        first = planes[0]
        rows, cols = first.file.rows, first.file.cols
        rel = tuple(float(p - positions[0]) for p in positions)
        steps = np.diff(positions)
        sz = float(np.median(steps)) if steps.size else _single_step(first.file, notes)
        if first.pixel_spacing is not None:
            sy, sx = first.pixel_spacing
        else:
            sy = sx = 1.0
            notes.append("no PixelSpacing: pixels taken as 1 mm (give it with --input-spacing)")
        spacing: Vec3 = (sz, sy, sx)
        geo_positions: tuple[float, ...] | None = rel
        if opts.spacing is not None:
            spacing = check_spacing(opts.spacing)
            geo_positions = None
            notes.append(f"spacing {list(spacing)} mm given by the user replaces the header's")
        axes = None
        if first.iop is not None and normal is not None:
            row, col = _unit(first.iop[:3]), _unit(first.iop[3:])
            axes = (_vec3(normal), _vec3(col), _vec3(row))
        origin = _vec3(first.ipp) if ordering == "ImagePositionPatient" else (0.0, 0.0, 0.0)
        self.geometry = Geometry(spacing=spacing, origin=origin, axes=axes,
                                 positions=geo_positions)
        if ordering == "ImagePositionPatient" and normal is not None:
            _note_shear(planes, normal, min(sy, sx), notes)

        self._planes = planes
        self.dtype = _output_dtype(planes)
        if any(p.members for p in planes):  # merged segmentation: segment numbers
            top = max(seg for p in planes for _, seg in p.members)
            self.dtype = np.dtype(np.uint8 if top <= 255 else np.uint16)
        self.shape = (len(planes), rows, cols)
        check_volume_size(self.shape, self.dtype, root, opts.out_dir)
        self.modality = first.file.modality
        used = list(dict.fromkeys(p.file.path for p in planes))
        if "MONOCHROME1" in {p.file.photometric for p in planes}:
            notes.append("MONOCHROME1 (displayed inverted): values kept as stored, not inverted")
        mf = any(f.frames > 1 for f in series)
        self.units = value_units(series, self.modality)
        self.labels = any(is_segmentation(f) for f in series)
        if self.modality == "CT" and self.units is None:
            notes.append("CT without a Rescale Intercept in HU: values taken as raw "
                         "(convert them with --rescale SLOPE,INTERCEPT)")
        self._used = used
        self._provenance: Provenance | None = None
        self._params = _params(series, planes, self.dtype, ordering, rel)
        self._notes = notes
        self._lock = threading.Lock()
        self.description = (f"DICOM {self.modality or 'unknown-modality'} series, "
                            f"{len(planes)} slices of {rows} x {cols}"
                            + (" (multi-frame)" if mf else ""))

    @property  # type: ignore[override]
    def provenance(self) -> Provenance:
        """Format, files with digests (hashed on first use: a full read), params, notes."""
        with self._lock:
            if self._provenance is None:
                self._provenance = Provenance(
                    format="dicom", files=[file_digest(f) for f in self._used],
                    params=self._params, notes=self._notes)
            return self._provenance

    def read_plane(self, k: int) -> np.ndarray:
        if not 0 <= k < len(self._planes):
            raise IndexError(f"plane {k} outside 0..{len(self._planes) - 1}")
        plane = self._planes[k]
        f = plane.file
        if plane.members:
            return self._label_plane(plane)
        arr = _decode(f, plane.frame)
        if arr.shape != (f.rows, f.cols):
            raise InputError(f"decoded pixel data has shape {arr.shape}, expected "
                             f"{f.rows} x {f.cols} single-sample", f.path)
        return self._rescale(arr, plane)

    def _label_plane(self, plane: _Plane) -> np.ndarray:
        """A merged SEG plane: each pixel the number of the (highest) segment whose frame
        marks it (BINARY: non-zero; FRACTIONAL: at least half the maximum)."""
        f = plane.file
        out = np.zeros((f.rows, f.cols), self.dtype)
        for frame, segment in plane.members:  # in increasing segment number
            arr = _decode(f, frame)
            out[arr >= f.seg_threshold] = segment
        return out

    def _rescale(self, arr: np.ndarray, plane: _Plane) -> np.ndarray:
        if self.dtype.kind == "f":
            if plane.file.lut is not None:
                out = apply_modality_lut(arr, plane.file.lut)
            elif plane.slope != 1 or plane.intercept != 0:
                out = arr.astype(np.float64) * plane.slope + plane.intercept
            else:
                out = arr
            return np.array(out, dtype=np.float32)
        out = arr.astype(np.int64) + int(plane.intercept) if plane.intercept else arr
        info = np.iinfo(self.dtype)
        if out.size and (out.min() < info.min or out.max() > info.max):
            out = np.clip(out, info.min, info.max)
        return np.array(out, dtype=self.dtype)


# --- reading headers ----------------------------------------------------------------


def _scan(root: Path) -> list[_File]:
    """Every DICOM image file of ``root``: one file, or a folder searched recursively
    (hidden folders and Zarr stores skipped)."""
    if root.is_dir():
        candidates = _walk(root)
    elif root.is_file():
        candidates = [root]
    else:
        raise InputError("no such file or folder", root)
    files = []
    for p in candidates:
        info = _read_file(p)
        if info is not None:
            info.name = p.relative_to(root).as_posix() if root.is_dir() else p.name
            files.append(info)
    if not files:
        raise InputError("no DICOM images in folder or its subfolders" if root.is_dir() else
                         "not a DICOM image file", root)
    return files


def _walk(root: Path) -> list[Path]:
    """The files below ``root`` in sorted order, not entering hidden folders or Zarr
    stores."""
    found: list[Path] = []
    for folder, dirs, names in os.walk(root):
        dirs[:] = sorted(d for d in dirs if not d.startswith(".")
                         and not d.lower().endswith(".zarr"))
        here = Path(folder)
        found.extend(p for p in (here / n for n in sorted(names)) if p.is_file())
    return found


def _read_file(path: Path) -> _File | None:
    """A file's header, or ``None`` for a non-DICOM file or a DICOM file without an image.

    What pydicom warns or logs while reading it (its values are parsed when first
    used, so the whole header is taken here) goes to the debug log, not to stderr."""
    with library_messages(f"pydicom ({path.name})", PYDICOM_LOGGERS) as caught:
        try:
            ds = pydicom.dcmread(path, defer_size=DEFER_BYTES)
        except InvalidDicomError:
            return None
        except Exception as exc:
            raise InputError(f"cannot read the DICOM header ({type(exc).__name__})",
                             path) from None
        if any("End of file" in m for m in caught):
            raise InputError("pixel data truncated (end of file before its end)", path)
        found = [(tag, kw) for tag, kw in PIXEL_TAGS if tag in ds]
        if not found:
            sop = str(ds.get("SOPClassUID") or ds.file_meta.get("MediaStorageSOPClassUID", ""))
            if "Rows" in ds or "Image Storage" in UID(sop).name:
                raise InputError("DICOM image without its pixel data (file truncated?)", path)
            return None  # DICOMDIR, structured report, presentation state ...
        try:
            return _file_info(path, ds, *found[0])
        except InputError:
            raise
        except Exception as exc:
            raise InputError(f"malformed DICOM header ({type(exc).__name__})", path) from None


def _file_info(path: Path, ds: Dataset, tag: int, keyword: str) -> _File:
    ts = _transfer_syntax(ds)
    try:
        decoder = get_decoder(ts)
    except NotImplementedError:
        raise InputError(f"transfer syntax {ts.name} ({ts}) cannot be decoded", path) from None
    if not decoder.is_available:
        need = "; ".join(decoder.missing_dependencies) or "a decoding plugin"
        raise InputError(f"transfer syntax {ts.name} ({ts}) needs {need}", path)
    if "Rows" not in ds or "Columns" not in ds:
        raise InputError("image without Rows / Columns", path)
    rows, cols = int(ds.Rows), int(ds.Columns)
    spp = int(ds.get("SamplesPerPixel") or 1)
    photometric = str(ds.get("PhotometricInterpretation") or "MONOCHROME2").strip().upper()
    if spp != 1 or photometric not in GREYSCALE:
        raise InputError(f"colour image ({photometric}, {spp} samples per pixel): only "
                         "greyscale (MONOCHROME1/2) series are read", path)
    frames = int(ds.get("NumberOfFrames") or 1)
    bits_alloc = int(ds.get("BitsAllocated") or (32 if keyword == "FloatPixelData" else 64
                                                  if keyword != "PixelData" else 16))
    bits = int(ds.get("BitsStored") or bits_alloc)
    signed = int(ds.get("PixelRepresentation") or 0) == 1
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)

    raw = ds.get_item(tag, keep_deferred=True)
    value_tell = int(getattr(raw, "value_tell", 0) or 0)
    length = int(getattr(raw, "length", 0) or 0)
    if decoder.is_native and length != 0xFFFFFFFF and ts != DeflatedExplicitVRLittleEndian:
        expected = math.ceil(rows * cols * frames * bits_alloc / 8)
        have = min(length, path.stat().st_size - value_tell)
        if have < expected:
            raise InputError(f"pixel data truncated: {max(have, 0)} of {expected} bytes", path)

    opts = as_pixel_options(ds, transfer_syntax_uid=ts, pixel_keyword=keyword)
    if not ts.is_implicit_VR and getattr(raw, "VR", None) in ("OB", "OW", "OF", "OD"):
        opts["pixel_vr"] = raw.VR
    number = ds.get("SeriesNumber")
    info = _File(
        path=path, ts=ts, keyword=keyword, value_tell=value_tell, opts=opts, rows=rows,
        cols=cols, photometric=photometric, lo=lo, hi=hi, frames=frames,
        series_uid=str(ds.get("SeriesInstanceUID") or ""),
        series_number=None if number in (None, "") else int(number),
        modality=str(ds.get("Modality") or "").strip() or None,
        series_desc=" ".join(str(ds.get("SeriesDescription") or "").split()),
        sop_class=UID(str(ds.get("SOPClassUID") or "")).name,
        thickness=_float(ds.get("SliceThickness")),
        between=_float(ds.get("SpacingBetweenSlices")))
    if "ModalityLUTSequence" in ds and "RescaleSlope" not in ds and keyword == "PixelData":
        info.lut = Dataset()
        info.lut.ModalityLUTSequence = ds.ModalityLUTSequence
    slope = _float(ds.get("RescaleSlope"), 1.0)
    intercept = _float(ds.get("RescaleIntercept"), 0.0)
    info.has_rescale = "RescaleIntercept" in ds
    info.rescale_type = str(ds.get("RescaleType") or "").strip().upper() or None
    if "DoseGridScaling" in ds and "RescaleSlope" not in ds:  # RT Dose: dose = value * scaling
        slope = _float(ds.get("DoseGridScaling"), 1.0)
        info.dose_units = str(ds.get("DoseUnits") or "").strip().upper() or None
    location = _float(ds.get("SliceLocation"))
    instance = ds.get("InstanceNumber")
    instance = None if instance in (None, "") else int(instance)
    per = ds.get("PerFrameFunctionalGroupsSequence")
    if per is not None:
        shared = ds.get("SharedFunctionalGroupsSequence")
        shared_item = shared[0] if shared else None
        if len(per) != frames:
            raise InputError(f"multi-frame image with {len(per)} per-frame groups for "
                             f"{frames} frames", path)
        for i, item in enumerate(per):
            def fg(seq: str, attr: str, item: Dataset = item) -> Any:
                return _group_value(item, shared_item, seq, attr)
            if fg("PixelValueTransformationSequence", "RescaleIntercept") is not None:
                info.has_rescale = True
                rtype = fg("PixelValueTransformationSequence", "RescaleType")
                info.rescale_type = str(rtype).strip().upper() if rtype else info.rescale_type
            thickness = _float(fg("PixelMeasuresSequence", "SliceThickness"))
            info.thickness = info.thickness if thickness is None else thickness
            between = _float(fg("PixelMeasuresSequence", "SpacingBetweenSlices"))
            info.between = info.between if between is None else between
            info.planes.append(_Plane(
                file=info, frame=i if frames > 1 else None,
                ipp=_floats(fg("PlanePositionSequence", "ImagePositionPatient")
                            or ds.get("ImagePositionPatient"), 3, "ImagePositionPatient", path),
                iop=_floats(fg("PlaneOrientationSequence", "ImageOrientationPatient")
                            or ds.get("ImageOrientationPatient"), 6,
                            "ImageOrientationPatient", path),
                pixel_spacing=_spacing(fg("PixelMeasuresSequence", "PixelSpacing")
                                       or ds.get("PixelSpacing"), path),
                slope=_float(fg("PixelValueTransformationSequence", "RescaleSlope"), slope),
                intercept=_float(fg("PixelValueTransformationSequence", "RescaleIntercept"),
                                 intercept),
                location=None, instance=instance,
                segment=_int(fg("SegmentIdentificationSequence", "ReferencedSegmentNumber"))))
        if str(ds.get("SegmentationType") or "").upper() == "FRACTIONAL":
            info.seg_threshold = max(1.0, float(ds.get("MaximumFractionalValue") or 255) / 2)
    elif frames > 1 and "GridFrameOffsetVector" in ds:
        ipp = _floats(ds.get("ImagePositionPatient"), 3, "ImagePositionPatient", path)
        iop = _floats(ds.get("ImageOrientationPatient"), 6, "ImageOrientationPatient", path)
        spacing = _spacing(ds.get("PixelSpacing"), path)
        for i, p in enumerate(grid_frame_positions(ds.GridFrameOffsetVector, frames, ipp,
                                                   iop, path)):
            info.planes.append(_Plane(file=info, frame=i, ipp=p, iop=iop,
                                      pixel_spacing=spacing, slope=slope,
                                      intercept=intercept, location=None, instance=instance))
    elif frames > 1:
        raise InputError(f"multi-frame DICOM ({frames} frames) without per-frame positions "
                         "(neither Per-frame Functional Groups nor GridFrameOffsetVector) is "
                         "not supported", path)
    else:
        info.planes.append(_Plane(
            file=info, frame=None,
            ipp=_floats(ds.get("ImagePositionPatient"), 3, "ImagePositionPatient", path),
            iop=_floats(ds.get("ImageOrientationPatient"), 6, "ImageOrientationPatient", path),
            pixel_spacing=_spacing(ds.get("PixelSpacing"), path), slope=slope,
            intercept=intercept, location=location, instance=instance))
    return info


def grid_frame_positions(offsets: Any, frames: int, ipp: np.ndarray | None,
                         iop: np.ndarray | None, path: Path) -> list[np.ndarray]:
    """Each frame's Image Position of a multi-frame RT Dose (C.8.8.3.2):
    ``ipp + offset[k] * normal`` when the vector is relative (its first value 0), or,
    for axial frames only, ``offset[k]`` as each frame's z coordinate (the absolute form,
    whose first value equals the position's z)."""
    off = _floats(offsets, frames, "GridFrameOffsetVector", path)
    if off is None or ipp is None or iop is None:
        raise InputError("multi-frame RT Dose needs GridFrameOffsetVector, "
                         "ImagePositionPatient and ImageOrientationPatient", path)
    normal = _unit(np.cross(_unit(iop[:3]), _unit(iop[3:])))
    if abs(off[0]) <= 1e-6:
        return [ipp + o * normal for o in off]
    if abs(abs(normal[2]) - 1.0) <= ORIENTATION_TOL and abs(off[0] - ipp[2]) <= 1e-3:
        return [np.array([ipp[0], ipp[1], o]) for o in off]
    raise InputError(f"GridFrameOffsetVector starts at {off[0]:g}: neither relative (first "
                     f"value 0) nor the axial absolute form (first value = the z of "
                     f"ImagePositionPatient, {ipp[2]:g})", path)


def _int(value: Any) -> int | None:
    return None if value in (None, "") else int(value)


def merge_segments(planes: list[_Plane], notes: list[str]) -> list[_Plane]:
    """A DICOM SEG's frames merged into one label plane per position: frames of several
    segments at one position become one plane whose pixels hold segment numbers.

    Planes of other images, and a SEG whose frames name no segment, pass unchanged."""
    if not planes or not is_segmentation(planes[0].file) or all(
            p.segment is None for p in planes):
        return planes
    groups: dict[tuple[float, ...], list[_Plane]] = {}
    for p in planes:
        if p.ipp is None:
            raise InputError("Segmentation frame without ImagePositionPatient", p.file.path)
        groups.setdefault(tuple(np.round(p.ipp, 3)), []).append(p)
    merged = []
    for group in groups.values():
        members = tuple(sorted(((int(p.frame or 0), int(p.segment or 1)) for p in group),
                               key=lambda m: (m[1], m[0])))
        first = group[0]
        merged.append(_Plane(first.file, first.frame, first.ipp, first.iop,
                             first.pixel_spacing, 1.0, 0.0, None, None, None, members))
    segments = sorted({p.segment for p in planes if p.segment is not None})
    notes.append(f"segmentation: {len(planes)} frames of {len(segments)} segment(s) "
                 f"{segments} merged into {len(merged)} label planes (pixel = segment number; "
                 "where segments overlap, the higher number)")
    return merged


def value_units(files: list[_File], modality: str | None) -> str | None:
    """The units of the series' values once rescaled: HU for CT with a Rescale Intercept
    (and no Rescale Type other than HU), Gy for an RT Dose in GY; else None (raw or
    unknown)."""
    if modality == "CT" and all(f.has_rescale and f.rescale_type in (None, "HU")
                                for f in files):
        return HU
    if modality == "RTDOSE" and all(f.dose_units == "GY" for f in files):
        return GY
    return None


def is_segmentation(f: _File) -> bool:
    """A DICOM SEG (Segmentation Storage, modality SEG): a label volume."""
    return f.modality == "SEG" or "Segmentation" in f.sop_class


def _transfer_syntax(ds: Dataset) -> UID:
    ts = ds.file_meta.get("TransferSyntaxUID")
    if ts:
        return UID(str(ts))
    implicit, little = ds.original_encoding
    if implicit:
        return ImplicitVRLittleEndian
    return ExplicitVRLittleEndian if little else ExplicitVRBigEndian


def _group_value(item: Dataset, shared: Dataset | None, seq: str, attr: str) -> Any:
    """``attr`` of the first item of functional group ``seq``, per-frame before shared."""
    for group in (item, shared):
        if group is None:
            continue
        s = group.get(seq)
        if s and attr in s[0]:
            return s[0].get(attr)
    return None


def _float(value: Any, default: float | None = None) -> Any:
    if value is None or value == "":
        return default
    return float(value)


def _floats(value: Any, n: int, keyword: str, path: Path) -> np.ndarray | None:
    if value is None or value == "":
        return None
    arr = np.asarray([float(v) for v in value], dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise InputError(f"{keyword} has {arr.size} values, expected {n} numbers", path)
    return arr


def _spacing(value: Any, path: Path) -> tuple[float, float] | None:
    arr = _floats(value, 2, "PixelSpacing", path)
    if arr is None:
        return None
    if np.any(arr <= 0):
        raise InputError(f"PixelSpacing {arr.tolist()} is not positive", path)
    return float(arr[0]), float(arr[1])


# --- choosing, checking and ordering a series --------------------------------------


def _pick_series(files: list[_File], wanted: str | None, root: Path) -> list[_File]:
    """The files of the one series in ``files``, or of the one ``wanted`` names."""
    groups: dict[str, list[_File]] = {}
    for f in files:
        groups.setdefault(f.series_uid, []).append(f)
    uids = sorted(groups, key=lambda u: (groups[u][0].series_number is None,
                                         groups[u][0].series_number or 0, groups[u][0].path))
    if wanted is None and len(uids) == 1:
        return groups[uids[0]]
    listing = "; ".join(f"{i}) {_summary(groups[u])}" for i, u in enumerate(uids, 1))
    if wanted is None:
        raise InputError(f"folder holds {len(uids)} DICOM series: {listing}; choose one with "
                         "--series UID-or-number (the number from this list)", root)
    key = str(wanted).strip()
    if key in groups:
        return groups[key]
    if key.isdigit() and 1 <= int(key) <= len(uids):
        return groups[uids[int(key) - 1]]
    shown = f" {key}" if key.isdigit() else ""
    raise InputError(f"no series{shown} matches --series (give a series UID or a number "
                     f"from 1 to {len(uids)}): {listing}", root)


def _summary(files: list[_File]) -> str:
    """One series in a listing: numbers, modality, sizes, description; no patient data."""
    f = files[0]
    n = sum(len(x.planes) for x in files)
    rows, cols = Counter((x.rows, x.cols) for x in files).most_common(1)[0][0]
    desc = f.series_desc if len(f.series_desc) <= 40 else f.series_desc[:39] + "…"
    number = "no series number" if f.series_number is None else f"series {f.series_number}"
    text = f"{number}, {f.modality or 'unknown modality'}, {n} slices of {rows} x {cols}"
    return text + (f", '{desc}'" if desc else "")


def _check_consistent(planes: list[_Plane]) -> None:
    """One image size, orientation and pixel spacing for the whole series."""
    rows, cols = Counter((p.file.rows, p.file.cols) for p in planes).most_common(1)[0][0]
    for p in planes:
        if (p.file.rows, p.file.cols) != (rows, cols):
            raise InputError(f"image size {p.file.rows} x {p.file.cols} differs from the "
                             f"series' {rows} x {cols}", p.file.path)
    ref = next((p for p in planes if p.iop is not None), None)
    for p in planes:
        if ref is None:
            break
        if p.iop is None:
            raise InputError("image without ImageOrientationPatient in a series that has it",
                             p.file.path)
        if np.max(np.abs(p.iop - ref.iop)) > ORIENTATION_TOL:
            raise InputError(f"mixed orientations: ImageOrientationPatient {_fmt(p.iop)} "
                             f"differs from {_fmt(ref.iop)} of {ref.label}", p.file.path)
    ref_s = next((p for p in planes if p.pixel_spacing is not None), None)
    for p in planes:
        if ref_s is None:
            break
        if p.pixel_spacing is None or not np.allclose(p.pixel_spacing, ref_s.pixel_spacing,
                                                      rtol=SPACING_RTOL, atol=0):
            raise InputError(f"PixelSpacing {p.pixel_spacing} differs from "
                             f"{ref_s.pixel_spacing} of {ref_s.label}", p.file.path)


def _order(planes: list[_Plane], root: Path, notes: list[str],
           ) -> tuple[list[_Plane], np.ndarray, str, np.ndarray | None]:
    """Planes sorted along the slice normal, their positions (mm), how, and the normal."""
    iop = planes[0].iop
    normal = None
    if iop is not None:
        n = np.cross(_unit(iop[:3]), _unit(iop[3:]))
        if np.linalg.norm(n) < 0.5:
            raise InputError(f"ImageOrientationPatient {_fmt(iop)} has parallel row and "
                             "column directions", planes[0].file.path)
        normal = _unit(n)
    if normal is not None and all(p.ipp is not None for p in planes):
        pos = np.array([float(np.dot(p.ipp, normal)) for p in planes])
        how = "ImagePositionPatient"
    elif all(p.location is not None for p in planes):
        pos = np.array([float(p.location) for p in planes])  # type: ignore[arg-type]
        how = "SliceLocation"
    elif all(p.instance is not None for p in planes):
        step = planes[0].file.between or planes[0].file.thickness or 1.0
        pos = np.array([float(p.instance) * step for p in planes])  # type: ignore[arg-type]
        how = "InstanceNumber"
    elif len(planes) == 1:
        pos, how = np.zeros(1), "single image"
    else:
        raise InputError("cannot order the slices: no ImagePositionPatient, SliceLocation or "
                         "InstanceNumber", root)
    if how not in ("ImagePositionPatient", "single image"):
        notes.append(f"slices have no usable ImagePositionPatient: ordered by {how}")
    order = np.argsort(pos, kind="stable")
    return [planes[i] for i in order], pos[order], how, normal


def _single_step(f: _File, notes: list[str]) -> float:
    step = f.between or f.thickness
    if step and step > 0:
        return float(step)
    notes.append("one slice without SliceThickness: slice spacing taken as 1 mm "
                 "(give it with --input-spacing)")
    return 1.0


def _note_shear(planes: list[_Plane], normal: np.ndarray, pixel: float,
                notes: list[str]) -> None:
    """Note slices displaced within their plane (e.g. CT gantry tilt)."""
    d = np.array([p.ipp - planes[0].ipp for p in planes])  # type: ignore[operator]
    off = d - np.outer(d @ normal, normal)
    worst = float(np.max(np.linalg.norm(off, axis=1)))
    if worst > 0.5 * pixel:
        notes.append(f"slice origins drift up to {worst:.2f} mm within the slice plane "
                     "(gantry tilt?): the volume is stored unsheared")


# --- values ---------------------------------------------------------------------------


def _output_dtype(planes: list[_Plane]) -> np.dtype:
    """Integer when every plane's slope is 1 and intercept whole, else float32.

    The integer type is the smallest of :data:`INT_DTYPES` holding the stored range
    (from BitsStored and PixelRepresentation) plus each plane's intercept.
    """
    if any(p.file.float_data or p.file.lut is not None for p in planes):
        return np.dtype(np.float32)
    if all(p.slope == 1 and float(p.intercept).is_integer() for p in planes):
        lo = min(p.file.lo + int(p.intercept) for p in planes)
        hi = max(p.file.hi + int(p.intercept) for p in planes)
        for dt in INT_DTYPES:
            info = np.iinfo(dt)
            if info.min <= lo and hi <= info.max:
                return np.dtype(dt)
    return np.dtype(np.float32)


def _decode(f: _File, frame: int | None) -> np.ndarray:
    """One frame of ``f``'s pixel data, decoded by pydicom from the file on disk.

    The pixel data is decoded straight from its offset in the file; a deflated file
    (whose offsets are inside the compressed stream), or one that the direct path
    cannot decode, is read whole as a dataset and decoded from that."""
    with library_messages(f"pydicom ({f.path.name})", PYDICOM_LOGGERS):
        first: Exception | None = None
        if f.ts != DeflatedExplicitVRLittleEndian:
            try:
                with f.path.open("rb") as fh:
                    fh.seek(f.value_tell)
                    arr, _ = get_decoder(f.ts).as_array(fh, index=frame, **f.opts)
                return arr
            except Exception as exc:
                first = exc
        try:
            ds = pydicom.dcmread(f.path)
            arr, _ = get_decoder(f.ts).as_array(ds, index=frame, raw=True)
            return arr
        except Exception as exc:
            raise _decode_error(f, first or exc) from None


def _decode_error(f: _File, exc: Exception) -> InputError:
    text = " ".join(str(exc).split())
    text = text if len(text) <= 200 else text[:199] + "…"
    return InputError(f"cannot decode pixel data ({f.ts.name}): {type(exc).__name__}: "
                      f"{text}", f.path)


def _params(series: list[_File], planes: list[_Plane], dtype: np.dtype, ordering: str,
            positions: tuple[float, ...]) -> dict[str, Any]:
    """Provenance parameters: whitelisted, non-identifying fields only."""
    f = series[0]
    slopes = [float(p.slope) for p in planes]
    intercepts = [float(p.intercept) for p in planes]
    if len(set(slopes)) == 1 and len(set(intercepts)) == 1:
        rescale: dict[str, Any] = {"slope": slopes[0], "intercept": intercepts[0]}
    else:
        rescale = {"slope": slopes, "intercept": intercepts, "per_slice": True}
    thick = {x.thickness for x in series if x.thickness is not None}
    return {
        "series_uid_sha256": hashlib.sha256(f.series_uid.encode()).hexdigest()[:16],
        "series_number": f.series_number,
        "sop_class": f.sop_class,
        "transfer_syntax": sorted({str(x.ts) for x in series}),
        "transfer_syntax_name": sorted({x.ts.name for x in series}),
        "photometric": sorted({x.photometric for x in series}),
        "stored_range": [min(x.lo for x in series), max(x.hi for x in series)],
        "rescale": rescale,
        "modality_lut": any(x.lut is not None for x in series),
        "dtype": dtype.name,
        "ordering": ordering,
        "slice_thickness": sorted(thick)[0] if len(thick) == 1 else sorted(thick),
        "positions_mm": list(positions),
        "multi_frame": any(x.frames > 1 for x in series),
    }


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def _vec3(v: Any) -> Vec3:
    return (float(v[0]) + 0.0, float(v[1]) + 0.0, float(v[2]) + 0.0)  # no -0.0


def _fmt(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"
