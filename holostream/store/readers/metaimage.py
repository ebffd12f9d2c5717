"""MetaImage (ITK/VTK ``.mhd`` + data file, or ``.mha`` with the data inline).

The header is ``Key = Value`` text ending at ``ElementDataFile``. Uncompressed data
are read plane by plane with seek; compressed data (``CompressedData = True``, a zlib
stream, ``.zraw``) are inflated in blocks, planes in order (asking for an earlier plane
restarts the stream). Geometry is ITK's: LPS, ``TransformMatrix`` triples are the
directions of index axes x, y, z.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from holostream.errors import InputError
from holostream.store.limits import check_volume_size
from holostream.store.readers._common import ReaderSource, resolve_spacing, store_dtype
from holostream.store.readers.options import ReaderOptions
from holostream.store.readers.raw import RawPlaneSource
from holostream.store.source import Geometry, Vec3

#: MetaIO element types (sizes as MetaIO defines them: MET_LONG is 4 bytes)
ELEMENT_TYPES: dict[str, str] = {
    "MET_CHAR": "i1", "MET_UCHAR": "u1", "MET_SHORT": "i2", "MET_USHORT": "u2",
    "MET_INT": "i4", "MET_UINT": "u4", "MET_LONG": "i4", "MET_ULONG": "u4",
    "MET_LONG_LONG": "i8", "MET_ULONG_LONG": "u8", "MET_FLOAT": "f4", "MET_DOUBLE": "f8",
}
MODALITIES = {"MET_MOD_CT": "CT", "MET_MOD_MR": "MR", "MET_MOD_NM": "NM", "MET_MOD_US": "US"}
#: ITK's AnatomicalOrientation letters name where an axis comes *from* ("RAI" = identity)
_FROM = {"R": (1.0, 0.0, 0.0), "L": (-1.0, 0.0, 0.0), "A": (0.0, 1.0, 0.0),
         "P": (0.0, -1.0, 0.0), "I": (0.0, 0.0, 1.0), "S": (0.0, 0.0, -1.0)}
#: header fields recorded in the provenance (never free-form ones that may name a patient)
_PARAM_KEYS = {"ndims", "dimsize", "elementtype", "elementspacing", "elementsize", "offset",
               "position", "origin", "transformmatrix", "orientation", "rotation",
               "anatomicalorientation", "binarydatabyteordermsb", "elementbyteordermsb",
               "headersize", "compresseddata", "compresseddatasize", "elementdatafile",
               "modality", "elementnumberofchannels"}
_MAX_HEADER = 1 << 20
_BLOCK = 1 << 18  # compressed bytes read at a time


@dataclass
class Header:
    """A parsed MetaImage header: fields by lower-case key, where the inline data start
    (for ``LOCAL``), and the file list (for ``LIST``)."""

    fields: dict[str, str]
    data_start: int
    listed: list[str]


def read_header(path: Path) -> Header:
    """Parse the text header of ``path``; InputError if it is not a MetaImage header."""
    fields: dict[str, str] = {}
    listed: list[str] = []
    try:
        f = path.open("rb")
    except OSError as exc:
        raise InputError(f"cannot open ({exc.strerror})", path) from None
    with f:
        while True:
            raw = f.readline(8192)
            if not raw:
                break
            too_long = len(raw) == 8192 and not raw.endswith((b"\n", b"\r"))
            if f.tell() > _MAX_HEADER or b"\0" in raw or too_long:
                raise InputError("not a MetaImage header (binary data before "
                                 "ElementDataFile)", path)
            line = raw.decode("utf-8", "replace").strip()
            if not line or line.startswith("#"):
                continue
            key, eq, value = line.partition("=")
            if not eq:
                raise InputError(f"not a MetaImage header (line {line[:40]!r} has no '=')",
                                 path)
            fields[key.strip().lower()] = value.strip()
            if key.strip().lower() == "elementdatafile":
                data_start = f.tell()
                if value.strip().upper().startswith("LIST"):
                    listed = [ln.strip() for ln in f.read(_MAX_HEADER).decode(
                        "utf-8", "replace").splitlines() if ln.strip()]
                return Header(fields, data_start, listed)
    if "ndims" not in fields and "dimsize" not in fields:
        raise InputError("not a MetaImage header (no NDims / DimSize)", path)
    raise InputError("MetaImage header has no ElementDataFile line", path)


def _numbers(h: Header, keys: tuple[str, ...], n: int, path: Path, kind: type = float
             ) -> list | None:
    for key in keys:
        if key in h.fields:
            parts = h.fields[key].split()
            try:
                vals = [kind(float(v)) if kind is int else kind(v) for v in parts]
            except ValueError:
                raise InputError(f"{key} = {h.fields[key]!r} is not {n} numbers", path) from None
            if len(vals) < n:
                raise InputError(f"{key} = {h.fields[key]!r} needs {n} values", path)
            return vals[:n]
    return None


def _bool(h: Header, *keys: str) -> bool | None:
    for key in keys:
        if key in h.fields:
            return h.fields[key].strip().lower() in ("true", "1", "yes")
    return None


class ZlibPlaneSource(ReaderSource):
    """Planes inside zlib (or gzip) streams, inflated in order in blocks.

    ``segments`` are ``(file, offset, declared compressed size or None, planes)``: one
    stream holding every plane, or one stream per file of a LIST. The declared size
    (``CompressedDataSize``) is only a hint: writers get it wrong (VTK's own example
    data declare fewer bytes than their complete stream), so a stream is inflated until
    its planes are complete or the stream really ends, whichever comes first."""

    def __init__(self, disk_dtype: np.dtype,
                 segments: list[tuple[Path, int, int | None, int]]) -> None:
        self._disk_dtype = np.dtype(disk_dtype)
        self._segments = segments
        self._starts = np.cumsum([0] + [s[3] for s in segments])
        self._fh: BinaryIO | None = None
        self._seg = -1
        self._next = 0  # next plane the open stream will yield
        self._left = 0  # bytes of the file after the stream's start not yet read
        self._decoded = 0  # bytes inflated from the open stream
        self._inflate: zlib._Decompress | None = None

    def _open_segment(self, i: int) -> None:
        self.close()
        path, offset, _, _ = self._segments[i]
        try:
            self._fh = path.open("rb")
        except OSError as exc:
            raise InputError(f"cannot open ({exc.strerror})", path) from None
        self._fh.seek(offset)
        self._left = max(0, path.stat().st_size - offset)
        self._inflate = zlib.decompressobj(zlib.MAX_WBITS | 32)  # zlib or gzip header
        self._seg = i
        self._next = int(self._starts[i])
        self._decoded = 0

    def _shortfall(self, filled: int, need: int) -> InputError:
        """Why plane ``self._next`` cannot be completed: the stream ended complete but
        short, or the file ends inside the stream."""
        path, offset, csize, planes = self._segments[self._seg]
        total = planes * need
        got = self._decoded + filled
        declared = "" if csize is None else f"; CompressedDataSize = {csize}"
        assert self._inflate is not None
        if self._inflate.eof:
            return InputError(f"the zlib stream ends complete after {got} of the {total} "
                              f"bytes the header's DimSize and ElementType need (in plane "
                              f"{self._next}){declared}", path)
        return InputError(f"truncated: the file ends inside the zlib stream, after {got} of "
                          f"{total} bytes were inflated (in plane {self._next}){declared}", path)

    def _inflate_into(self, out: memoryview) -> None:
        path = self._segments[self._seg][0]
        assert self._inflate is not None and self._fh is not None
        filled = 0
        while filled < len(out):
            data = self._inflate.unconsumed_tail
            if not data:
                if self._inflate.eof or self._left <= 0:
                    raise self._shortfall(filled, len(out))
                data = self._fh.read(min(_BLOCK, self._left))
                if not data:
                    raise self._shortfall(filled, len(out))
                self._left -= len(data)
            try:
                chunk = self._inflate.decompress(data, len(out) - filled)
            except zlib.error as exc:
                raise InputError(f"corrupt compressed data near plane {self._next} ({exc})",
                                 path) from None
            out[filled:filled + len(chunk)] = chunk
            filled += len(chunk)
        self._decoded += filled

    def read_plane(self, k: int) -> np.ndarray:
        k = self._check_index(k)
        seg = int(np.searchsorted(self._starts, k, side="right") - 1)
        out = np.empty(self.shape[1:], dtype=self._disk_dtype)
        view = memoryview(out).cast("B")
        with self._lock:
            if seg != self._seg or k < self._next:
                self._open_segment(seg)
            while self._next < k:  # skip planes
                self._inflate_into(view)
                self._next += 1
            self._inflate_into(view)
            self._next += 1
        return out if out.dtype == self.dtype else out.astype(self.dtype)

    def close(self) -> None:
        with self._lock:
            if self._fh is not None:
                self._fh.close()
            self._fh = None
            self._inflate = None
            self._seg = -1


def _data_files(h: Header, path: Path) -> tuple[list[Path], bool]:
    """The data files and whether they hold one plane each (LIST / pattern)."""
    value = h.fields["elementdatafile"]
    if value.upper() == "LOCAL":
        return [path], False
    if value.upper().startswith("LIST"):
        if not h.listed:
            raise InputError("ElementDataFile = LIST but no file names follow", path)
        return [_relative(path, n) for n in h.listed], True
    parts = value.split()
    if len(parts) >= 3 and "%" in parts[0]:  # printf pattern: name min max [step]
        try:
            lo, hi = int(parts[1]), int(parts[2])
            step = int(parts[3]) if len(parts) > 3 else 1
            names = [parts[0] % i for i in range(lo, hi + 1, step)]
        except (ValueError, TypeError):
            raise InputError(f"ElementDataFile pattern {value!r} is not valid", path) from None
        return [_relative(path, n) for n in names], True
    return [_relative(path, value)], False


def _relative(header: Path, name: str) -> Path:
    p = Path(name)
    return p if p.is_absolute() else header.parent / p


def _geometry(h: Header, path: Path, options: ReaderOptions, notes: list[str]) -> Geometry:
    spacing_xyz = _numbers(h, ("elementspacing", "elementsize"), 3, path)
    spacing = resolve_spacing(options, None if spacing_xyz is None else spacing_xyz[::-1],
                              notes, "the MetaImage header",
                              field="ElementSpacing" if "elementspacing" in h.fields
                              else "ElementSize", where=path)
    origin = _numbers(h, ("offset", "position", "origin"), 3, path) or [0.0, 0.0, 0.0]
    matrix = _numbers(h, ("transformmatrix", "orientation", "rotation"), 9, path)
    axes: tuple[Vec3, Vec3, Vec3] | None = None
    if matrix is not None:
        m = np.asarray(matrix, dtype=float).reshape(3, 3)  # row i = direction of axis i
        norms = np.linalg.norm(m, axis=1)
        if np.all(norms > 1e-9) and abs(np.linalg.det(m / norms[:, None])) > 1e-6:
            m = m / norms[:, None]
            axes = tuple(tuple(float(c) for c in m[i]) for i in (2, 1, 0))  # type: ignore
        else:
            notes.append(f"TransformMatrix {matrix} is degenerate; orientation ignored")
    else:
        code = h.fields.get("anatomicalorientation", "").strip().upper()
        if len(code) == 3 and all(c in _FROM for c in code) and \
                len({_FROM[c].index(max(_FROM[c], key=abs)) for c in code}) == 3:
            axes = tuple(_FROM[c] for c in code[::-1])  # type: ignore[assignment]
            notes.append(f"orientation from AnatomicalOrientation {code} (ITK convention)")
    return Geometry(spacing=spacing, origin=tuple(float(o) for o in origin),  # type: ignore
                    axes=axes)


def open_metaimage(path: str, options: ReaderOptions) -> ReaderSource:
    """Open a ``.mhd`` / ``.mha`` MetaImage as a plane source."""
    p = Path(path)
    h = read_header(p)
    f = h.fields
    if f.get("objecttype", "Image").strip().lower() != "image":
        raise InputError(f"MetaImage ObjectType {f['objecttype']!r} is not an Image", p)
    ndims = _numbers(h, ("ndims",), 1, p, int)
    dims = _numbers(h, ("dimsize",), 3 if ndims is None else max(1, ndims[0]), p, int)
    if ndims is None or dims is None:
        raise InputError("MetaImage header lacks NDims or DimSize", p)
    nd = ndims[0]
    if nd == 4 and dims[3] == 1:
        dims = dims[:3]
    elif nd != 3:
        raise InputError(f"MetaImage has NDims = {nd}; holostream reads 3-D volumes", p)
    channels = _numbers(h, ("elementnumberofchannels",), 1, p, int)
    if channels is not None and channels[0] > 1:
        raise InputError(f"MetaImage has {channels[0]} channels per voxel; holostream reads "
                         "single-channel volumes", p)
    etype = f.get("elementtype", "").strip().upper().removesuffix("_ARRAY")
    if etype not in ELEMENT_TYPES:
        raise InputError(f"MetaImage ElementType {f.get('elementtype')!r} not supported "
                         f"(supported: {', '.join(ELEMENT_TYPES)})", p)
    if _bool(h, "binarydata") is False:
        raise InputError("MetaImage with ASCII data (BinaryData = False) is not supported", p)
    msb = _bool(h, "binarydatabyteordermsb", "elementbyteordermsb")
    disk = np.dtype(ELEMENT_TYPES[etype])
    if disk.itemsize > 1:
        disk = disk.newbyteorder(">" if msb else "<")
    shape = (dims[2], dims[1], dims[0])
    notes: list[str] = []
    dtype = store_dtype(disk, p, notes)
    check_volume_size(shape, disk, p, options.out_dir)

    files, per_plane = _data_files(h, p)
    if per_plane and len(files) != shape[0]:
        raise InputError(f"MetaImage lists {len(files)} data files for {shape[0]} planes", p)
    for df in files:
        if not df.is_file():
            raise InputError(f"data file {df.name} named by the header does not exist", p)
    compressed = bool(_bool(h, "compresseddata"))
    csize_f = _numbers(h, ("compresseddatasize",), 1, p, int)
    csize = None if csize_f is None or per_plane else csize_f[0]
    header_size = (_numbers(h, ("headersize",), 1, p, int) or [0])[0]
    plane = shape[1] * shape[2] * disk.itemsize
    per_file = plane if per_plane else plane * shape[0]
    inline = f["elementdatafile"].upper() == "LOCAL"

    def start(df: Path, payload: int) -> int:
        size = df.stat().st_size
        if header_size > 0:
            return header_size
        if header_size == -1:
            return size - payload
        return h.data_start if inline else 0

    src: ReaderSource
    if compressed:
        segs = []
        for df in files:
            size = df.stat().st_size
            if header_size == -1 and csize is None:
                raise InputError("HeaderSize = -1 with compressed data needs "
                                 "CompressedDataSize", p)
            off = start(df, csize or 0)
            if off < 0 or off >= size:
                raise InputError(f"truncated: no compressed data at offset {off} (the file "
                                 f"has {size} bytes)", df)
            segs.append((df, off, csize, 1 if per_plane else shape[0]))
        src = ZlibPlaneSource(disk, segs)
    else:
        offsets = []
        for df in files:
            size = df.stat().st_size
            off = start(df, per_file)
            if off < 0 or off + per_file > size:
                raise InputError(f"truncated: expected {max(off, 0) + per_file} bytes, "
                                 f"file has {size} ({'x'.join(map(str, dims))} {etype} "
                                 f"from offset {max(off, 0)})", df)
            offsets.append(off)
        if per_plane:
            src = RawPlaneSource(disk, lambda k: (files[k], offsets[k]))
        else:
            src = RawPlaneSource(disk, lambda k: (files[0], offsets[0] + k * plane))
    geometry = _geometry(h, p, options, notes)
    modality = MODALITIES.get(f.get("modality", "").strip().upper())
    src_files = [p] + [df for df in files if df != p]
    src._setup(fmt="metaimage", shape=shape, dtype=dtype, geometry=geometry, files=src_files,
               notes=notes, modality=modality,
               params={"spacing": list(geometry.spacing),
                       "header": {k: v for k, v in f.items() if k in _PARAM_KEYS}},
               description=f"MetaImage {p.name} ({'x'.join(map(str, dims))} {etype}"
                           f"{', zlib' if compressed else ''})")
    return src
