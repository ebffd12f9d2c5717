"""A volume store as an OME-Zarr image (OME-NGFF 0.5 on Zarr v3; specification:
https://ngff.openmicroscopy.org/0.5/, sections "multiscales" and "coordinateTransformations").

The store's group carries, beside holostream's own attributes, the ``ome`` attribute of
an NGFF 0.5 image: one ``multiscales`` entry with axes z, y, x (type ``space``, unit
``millimeter``) whose level 0 is the full-resolution array ``data`` itself and whose
downsampled levels are the arrays ``ngff/1``, ``ngff/2`` ... (paths relative to the
group, as NGFF's ``datasets[].path`` are). Every level has one plane per chunk, like
``data``, and ``dimension_names`` z, y, x (NGFF 0.5 requires them to match the axes).

Level ``L`` is level ``L - 1`` downsampled by 2 in z, y and x (:func:`downsample_pair`):

- ``mean`` (intensities): voxel ``(k, j, i)`` of level ``L`` is the mean of the
  2 x 2 x 2 block of level ``L - 1`` starting at ``(2k, 2j, 2i)``; at an odd size the
  last plane, row or column is repeated (edge replication), so level ``L`` has
  ``ceil(n / 2)`` voxels along each axis and covers the whole volume. Integers are
  rounded to the nearest (half to even). Block centres give the NGFF transform:
  ``scale_L = 2**L * spacing``, ``translation_L = t_0 + (2**L - 1) / 2 * spacing``.
- ``nearest`` (label volumes): voxel ``(2k, 2j, 2i)`` of level ``L - 1``;
  ``translation_L = t_0``.

``t_0`` is the store's origin in the frame of its index axes (NGFF 0.5 has no rotation):
``t_0[a] = origin . axis_a`` (LPS mm), exact for the orthonormal axes of a scan.

Levels are made while the planes stream: a :class:`Pyramid` keeps at most one pending
plane per level and emits a level-``L`` plane as soon as its pair of level-``L - 1``
planes is complete. An ingest task whose planes start at a multiple of
:func:`task_multiple` (``2**levels``) and end at one (or at the last plane) holds every
pair its level planes need, so tasks write their own level planes, chunk-disjoint and
identical however the volume is split or resumed. Planes written out of order (or by
tasks not so aligned) are covered by one streaming pass over the finished ``data``
(:func:`build_levels`), which gives the same values.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from holostream.store.location import Location, locate, open_array, open_group
from holostream.store.source import Geometry

NGFF_VERSION = "0.5"
#: the group holding the downsampled levels (``ngff/1`` ...): no name of holostream's own
LEVEL_GROUP = "ngff"
#: halving stops once the smallest side of a level is at most this
MIN_SIDE = 64
#: at most this many downsampled levels (besides level 0)
MAX_LEVELS = 3
METHODS = ("mean", "nearest")
#: level planes are written in blocks of about this many bytes (one zarr call per block:
#: about 3x faster than a call per plane, measured with scripts/bench_ngff_levels.py)
FLUSH_BYTES = 4 << 20
AXES = ("z", "y", "x")

Shape = tuple[int, int, int]


def level_shapes(shape: Sequence[int]) -> list[Shape]:
    """Shapes of levels 0, 1, ...: halved (rounded up) while the smallest side of the
    last level is above :data:`MIN_SIDE`, at most :data:`MAX_LEVELS` times."""
    shapes: list[Shape] = [tuple(int(n) for n in shape)]  # type: ignore[list-item]
    while len(shapes) <= MAX_LEVELS and min(shapes[-1]) > MIN_SIDE:
        shapes.append(tuple((n + 1) // 2 for n in shapes[-1]))  # type: ignore[arg-type]
    return shapes


def level_paths(shape: Sequence[int]) -> list[str]:
    """NGFF dataset paths of the levels: ``data``, ``ngff/1``, ``ngff/2`` ..."""
    return ["data", *(f"{LEVEL_GROUP}/{level}" for level in range(1, len(level_shapes(shape))))]


def task_multiple(shape: Sequence[int]) -> int:
    """Planes a task's range must be a multiple of to write its own level planes."""
    return 2 ** (len(level_shapes(shape)) - 1)


# ---------------------------------------------------------------- the kernel

def _work_dtype(dtype: np.dtype) -> np.dtype:
    """float32 for integers of up to 16 bits (sums of 8 are exact in it), else float64."""
    return np.dtype(np.float32) if dtype.kind in "iub" and dtype.itemsize <= 2 \
        else np.dtype(np.float64)


def downsample_pair(a: np.ndarray, b: np.ndarray | None, method: str = "mean"
                    ) -> np.ndarray:
    """Plane ``k`` of the next level from planes ``2k`` (``a``) and ``2k + 1`` (``b``;
    ``None`` for the last plane of an odd count, which is paired with itself).

    ``mean``: ``out[j, i] = (1/8) sum a|b[2j + dy, 2i + dx]`` over ``dy, dx`` in {0, 1},
    the last row / column repeated at an odd size; integers rounded half to even.
    ``nearest``: ``a[::2, ::2]``. The result has the dtype of ``a``.
    """
    if method == "nearest":
        return np.ascontiguousarray(a[::2, ::2])
    if method != "mean":
        raise ValueError(f"unknown downsampling method {method!r} (known: {METHODS})")
    dtype = a.dtype
    s = a.astype(_work_dtype(dtype))
    s += a if b is None else b
    ny, nx = s.shape
    if ny % 2:
        s = np.concatenate([s, s[-1:]], axis=0)
    if nx % 2:
        s = np.concatenate([s, s[:, -1:]], axis=1)
    out = s[0::2, 0::2] + s[1::2, 0::2]
    out += s[0::2, 1::2]
    out += s[1::2, 1::2]
    out *= 0.125
    if dtype.kind in "iub":
        np.rint(out, out=out)
    return out.astype(dtype)


class Pyramid:
    """Downsample a stream of level-0 planes into levels ``1 .. len(shapes) - 1``.

    ``emit(level, k, plane)`` receives each level plane once it is complete. ``start``
    is the index of the first plane pushed (a multiple of ``2**(levels)`` unless there
    are no levels); :meth:`flush` ends the stream at the volume's last plane.
    """

    def __init__(self, shapes: Sequence[Shape], method: str,
                 emit: Callable[[int, int, np.ndarray], None], start: int = 0) -> None:
        self.levels = len(shapes) - 1
        self.method = method
        self._emit = emit
        self._pending: list[np.ndarray | None] = [None] * self.levels
        self._next = [start >> level for level in range(self.levels + 1)]
        self.pushed = 0

    def push(self, plane: np.ndarray) -> None:
        """The next level-0 plane (kept until its pair comes: pass one not reused)."""
        self.pushed += 1
        self._push(0, plane)

    def _push(self, level: int, plane: np.ndarray) -> None:
        if level == self.levels:
            return
        first = self._pending[level]
        if first is None:
            self._pending[level] = plane
            return
        self._pending[level] = None
        self._out(level + 1, downsample_pair(first, plane, self.method))

    def _out(self, level: int, plane: np.ndarray) -> None:
        k = self._next[level]
        self._next[level] += 1
        self._emit(level, k, plane)
        self._push(level, plane)

    def flush(self) -> None:
        """The volume's last plane was pushed: pair every odd last plane with itself."""
        for level in range(self.levels):
            first = self._pending[level]
            if first is not None:
                self._pending[level] = None
                self._out(level + 1, downsample_pair(first, None, self.method))


def stream_bytes(shape: Sequence[int], dtype: np.dtype | str) -> int:
    """Bytes a :class:`Pyramid` and its :class:`LevelSink` hold at most: one pending
    plane per level, the temporaries of one :func:`downsample_pair` (the work-dtype sum
    and its padded copy, the block sums) and the sink's block with its stacked copy;
    0 without levels."""
    shapes = level_shapes(shape)
    if len(shapes) == 1:
        return 0
    dt = np.dtype(dtype)
    pending = sum(s[1] * s[2] for s in shapes[:-1]) * dt.itemsize
    v = (shape[1] + 1) * (shape[2] + 1)
    block = FLUSH_BYTES + shapes[1][1] * shapes[1][2] * dt.itemsize
    return pending + 2 * v * _work_dtype(dt).itemsize + v * dt.itemsize + 2 * block


# ---------------------------------------------------------------- storage

def create_levels(group: Any, shape: Sequence[int], dtype: np.dtype, compressors: list[Any],
                  method: str = "mean") -> bool:
    """Create the downsampled level arrays of a new store's ``group`` (those missing);
    whether any was created."""
    if method not in METHODS:
        raise ValueError(f"unknown downsampling method {method!r} (known: {METHODS})")
    shapes = level_shapes(shape)
    if len(shapes) == 1:
        return False
    sub = group.require_group(LEVEL_GROUP)
    sub.attrs["method"] = method
    created = False
    for level, lshape in enumerate(shapes[1:], start=1):
        if str(level) in sub:
            continue
        created = True
        sub.create_array(str(level), shape=lshape, chunks=(1, *lshape[1:]), dtype=dtype,
                         compressors=compressors, fill_value=0, dimension_names=AXES)
    return created


def _open_levels(store: str | Path | Location, shape: Sequence[int]
                 ) -> tuple[str, list[Any]] | None:
    """``(method, [array of level 1, ...])`` of a store, or None if it has none."""
    if len(level_shapes(shape)) == 1:
        return None
    root = locate(store)
    try:  # Zarr v3 only: no probes for v2 keys (whose failed reads an interrupt leaves)
        sub = open_group(root / LEVEL_GROUP, mode="r", zarr_format=3)
    except FileNotFoundError:
        return None
    method = str(sub.attrs.get("method", "mean"))
    arrays = [open_array(root / LEVEL_GROUP / str(level), mode="r+", zarr_format=3)
              for level in range(1, len(level_shapes(shape)))]
    return method, arrays


class LevelSink:
    """The ``emit`` of a :class:`Pyramid` into level arrays (``arrays[L - 1]`` for level
    ``L``): consecutive planes of a level are written as one block of about
    :data:`FLUSH_BYTES`; :meth:`flush` writes what is held."""

    def __init__(self, arrays: Sequence[Any]) -> None:
        self._arrays = list(arrays)
        self._runs: list[list[np.ndarray]] = [[] for _ in self._arrays]
        self._start = [0] * len(self._arrays)
        self._bytes = 0

    def __call__(self, level: int, k: int, plane: np.ndarray) -> None:
        i = level - 1
        run = self._runs[i]
        if run and self._start[i] + len(run) != k:
            self._write(i)
        if not run:
            self._start[i] = k
        run.append(plane)
        self._bytes += plane.nbytes
        if self._bytes >= FLUSH_BYTES:
            self.flush()

    def _write(self, i: int) -> None:
        run = self._runs[i]
        if run:
            k0 = self._start[i]
            self._arrays[i][k0:k0 + len(run)] = np.stack(run)
            self._bytes -= sum(p.nbytes for p in run)
            run.clear()

    def flush(self) -> None:
        for i in range(len(self._arrays)):
            self._write(i)


class TaskLevels:
    """The level planes of one ingest task's planes ``k0:k1`` of a ``shape`` volume:
    :meth:`push` each plane as it is written, :meth:`finish` says whether the task wrote
    all level planes its range gives (True also when the store has no levels)."""

    def __init__(self, store: str | Path | Location, shape: Sequence[int], k0: int,
                 k1: int) -> None:
        self.shape = tuple(int(n) for n in shape)
        self.k1 = k1
        multiple = task_multiple(self.shape)
        nz = self.shape[0]
        self._pyramid: Pyramid | None = None
        self._sink: LevelSink | None = None
        self._trivial = multiple == 1
        aligned = k0 % multiple == 0 and (k1 % multiple == 0 or k1 == nz)
        if self._trivial or not aligned:
            return
        opened = _open_levels(store, self.shape)
        if opened is None:
            return
        method, arrays = opened
        self._sink = LevelSink(arrays)
        self._pyramid = Pyramid(level_shapes(self.shape), method, self._sink, k0)

    def push(self, plane: np.ndarray) -> None:
        if self._pyramid is not None:
            self._pyramid.push(plane)

    def finish(self) -> bool:
        if self._trivial:
            return True
        if self._pyramid is None or self._sink is None:
            return False
        if self.k1 == self.shape[0]:
            self._pyramid.flush()
        self._sink.flush()
        return True


def build_levels(store: str | Path | Location, data: Any) -> None:
    """Write every level of ``store`` in one streaming pass over its ``data`` array."""
    shape = tuple(int(n) for n in data.shape)
    opened = _open_levels(store, shape)
    if opened is None:
        return
    method, arrays = opened
    sink = LevelSink(arrays)
    pyramid = Pyramid(level_shapes(shape), method, sink)
    for k in range(shape[0]):
        pyramid.push(np.asarray(data[k]))
    pyramid.flush()
    sink.flush()


# ---------------------------------------------------------------- metadata

def frame_translation(geometry: Geometry) -> tuple[float, float, float]:
    """The origin in the frame of the index axes z, y, x (mm): ``origin . axis``."""
    from holostream.store.preprocess.base import frame_axes

    t = frame_axes(geometry) @ np.asarray(geometry.origin, float)
    return tuple(float(v) for v in t)  # type: ignore[return-value]


def level_transforms(geometry: Geometry, level: int, method: str = "mean"
                     ) -> tuple[list[float], list[float]]:
    """NGFF ``scale`` and ``translation`` (z, y, x mm) of ``level``."""
    f = 2 ** level
    spacing = np.asarray(geometry.spacing, float)
    t0 = np.asarray(frame_translation(geometry))
    shift = (f - 1) / 2 * spacing if method == "mean" else np.zeros(3)
    return [float(v) for v in f * spacing], [float(v) for v in t0 + shift]


def image_metadata(name: str, shape: Sequence[int], geometry: Geometry,
                   method: str = "mean") -> dict[str, Any]:
    """The ``ome`` attribute (NGFF 0.5 image) of a volume store of ``shape``."""
    datasets = []
    for level, path in enumerate(level_paths(shape)):
        scale, translation = level_transforms(geometry, level, method)
        datasets.append({"path": path, "coordinateTransformations": [
            {"type": "scale", "scale": scale},
            {"type": "translation", "translation": translation}]})
    how = ("mean of 2x2x2 blocks of the level above (edges replicated at odd sizes)"
           if method == "mean" else "every second voxel of the level above")
    return {"version": NGFF_VERSION, "multiscales": [{
        "name": name,
        "axes": [{"name": a, "type": "space", "unit": "millimeter"} for a in AXES],
        "datasets": datasets,
        "type": method,
        "metadata": {"description": how, "method": "holostream.store.ngff.downsample_pair"},
    }]}


def levels_info(group: Any) -> dict[str, Any] | None:
    """``{"version", "levels": [{"path", "shape"}, ...]}`` of a store's OME-Zarr image
    (for ``holostream info``), or None for a store written without one."""
    ome = group.attrs.get("ome")
    try:
        datasets = ome["multiscales"][0]["datasets"]
        return {"version": ome["version"],
                "levels": [{"path": d["path"], "shape": list(group[d["path"]].shape)}
                           for d in datasets]}
    except (KeyError, IndexError, TypeError):
        return None
