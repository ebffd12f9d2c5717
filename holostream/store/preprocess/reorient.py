"""Reorientation: an axis permutation plus flips, to a named view or an explicit spec.

Index axes after reorientation: z = depth away from the viewer, y = down, x = the
viewer's right. A named view fixes the LPS directions these should have; for each
target axis the source axis closest to it (largest ``|dot|``, over whole permutations)
and its sign are chosen. The output's axes are the source's own (signed, permuted) axis
vectors, so an oblique scan is never silently treated as straight; the largest angle
between a target and its chosen axis is recorded.

When the source's z stays the output z (only in-plane transposes and flips; a z flip
reads planes in reverse order) the stage streams plane by plane. When the source's z
moves in-plane (axial -> coronal or sagittal), output plane ``j`` needs one row or column
of every input plane: the input is first copied, once, into a temporary Zarr array
chunked ``(m, b, X)`` (or ``(m, Y, b)``) in the scratch directory; then each band of
``b`` output planes is made by reading every chunk of that band once. Memory: ``m``
input planes while copying, ``b`` output planes afterwards (both at most
:data:`~holostream.store.limits.WINDOW_PLANES` and :data:`BAND_BUDGET` bytes). ``m > 1``
only cuts the number of chunks (Zarr's cost per chunk dominates small chunks).
"""

from __future__ import annotations

import itertools
import math
import re
import shutil
import tempfile
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from holostream.errors import ParameterError, StoreError
from holostream.store.limits import WINDOW_PLANES, disk_free, human_size
from holostream.store.location import Location, locate, open_array, zarr_store
from holostream.store.preprocess.base import (
    Stage,
    as_vec3,
    derive_provenance,
    frame_axes,
)
from holostream.store.source import Geometry, PlaneSource, Vec3

#: LPS directions of the output index axes (z, y, x) for each named view
VIEWS: dict[str, tuple[Vec3, Vec3, Vec3]] = {
    "anterior": ((0, 1, 0), (0, 0, -1), (1, 0, 0)),
    "posterior": ((0, -1, 0), (0, 0, -1), (-1, 0, 0)),
    "left": ((-1, 0, 0), (0, 0, -1), (0, 1, 0)),
    "right": ((1, 0, 0), (0, 0, -1), (0, -1, 0)),
    "superior": ((0, 0, -1), (0, 1, 0), (-1, 0, 0)),
    "inferior": ((0, 0, 1), (0, 1, 0), (1, 0, 0)),
}

#: bytes of output planes the out-of-core path may hold at once (band height cap)
BAND_BUDGET = 64 << 20

_TOKEN = re.compile(r"^([+-]?)([zyx])$")


@dataclass(frozen=True)
class Reorientation:
    """Output axis ``a`` (0 = z, 1 = y, 2 = x) is input axis ``perm[a]``, reversed when
    ``flips[a]``: ``out = np.flip(np.transpose(vol, perm), [a for a if flips[a]])``."""

    perm: tuple[int, int, int]
    flips: tuple[bool, bool, bool]

    @property
    def spec(self) -> str:
        """The explicit spec, e.g. ``"y,-z,x"`` (new z = old y, new y = reversed old z)."""
        return ",".join(("-" if f else "") + "zyx"[p]
                        for p, f in zip(self.perm, self.flips, strict=True))

    @property
    def is_identity(self) -> bool:
        return self.perm == (0, 1, 2) and not any(self.flips)

    @property
    def streams(self) -> bool:
        """True when the input z stays the output z (no out-of-core transpose)."""
        return self.perm[0] == 0

    def output_shape(self, shape: tuple[int, int, int]) -> tuple[int, int, int]:
        return (shape[self.perm[0]], shape[self.perm[1]], shape[self.perm[2]])

    def apply(self, volume: np.ndarray) -> np.ndarray:
        """The reorientation of a whole in-memory array (a view)."""
        out = np.transpose(volume, self.perm)
        flip = tuple(a for a in range(3) if self.flips[a])
        return np.flip(out, flip) if flip else out


def parse_axes_spec(spec: str) -> Reorientation:
    """``"y,-z,x"`` → new z = old y, new y = reversed old z, new x = old x."""
    tokens = [t.strip() for t in str(spec).split(",")]
    matches = [_TOKEN.match(t) for t in tokens]
    if len(tokens) != 3 or not all(matches):
        raise ParameterError(f"axes spec {spec!r} must be three of z, y, x, each optionally "
                             "signed, e.g. 'y,-z,x'")
    letters = [m.group(2) for m in matches]  # type: ignore[union-attr]
    if sorted(letters) != ["x", "y", "z"]:
        raise ParameterError(f"axes spec {spec!r} must name each of z, y, x once")
    perm = tuple("zyx".index(c) for c in letters)
    flips = tuple(m.group(1) == "-" for m in matches)  # type: ignore[union-attr]
    return Reorientation(perm, flips)  # type: ignore[arg-type]


def plan_for_axes(source_axes: tuple[Vec3, Vec3, Vec3] | np.ndarray,
                  target_axes: tuple[Vec3, Vec3, Vec3] | np.ndarray
                  ) -> tuple[Reorientation, float]:
    """The permutation and flips taking the source's index axes closest to the target's,
    and the largest angle (degrees) between a target axis and its chosen source axis."""
    src = np.asarray(source_axes, float)
    src = src / np.linalg.norm(src, axis=1, keepdims=True)
    tgt = np.asarray(target_axes, float)
    tgt = tgt / np.linalg.norm(tgt, axis=1, keepdims=True)
    dots = tgt @ src.T  # dots[a, b] = target a . source b
    best = max(itertools.permutations(range(3)),
               key=lambda p: sum(abs(dots[a, p[a]]) for a in range(3)))
    flips = tuple(bool(dots[a, best[a]] < 0) for a in range(3))
    cos = min(abs(dots[a, best[a]]) for a in range(3))
    angle = math.degrees(math.acos(min(1.0, cos)))
    return Reorientation(tuple(best), flips), angle  # type: ignore[arg-type]


def plan_for_view(geometry: Geometry, view: str) -> tuple[Reorientation, float]:
    """Plan for a named view from the source's patient orientation."""
    name = str(view).lower()
    if name not in VIEWS:
        raise ParameterError(f"unknown view {view!r} (choose one of {', '.join(VIEWS)})")
    if geometry.axes is None:
        raise ParameterError(f"cannot reorient to the {name} view: the source carries no "
                             "patient orientation; give an explicit axes spec like 'y,-z,x'")
    return plan_for_axes(geometry.axes, VIEWS[name])


def reoriented_geometry(geometry: Geometry, shape: tuple[int, int, int],
                        plan: Reorientation) -> Geometry:
    """Geometry of the reoriented volume: permuted spacing, signed permuted axes, and the
    origin moved to the input voxel that becomes voxel (0, 0, 0)."""
    ax = frame_axes(geometry)
    sp = np.asarray(geometry.spacing, float)
    start = np.zeros(3)
    for a in range(3):
        if plan.flips[a]:
            start[plan.perm[a]] = shape[plan.perm[a]] - 1
    origin = np.asarray(geometry.origin, float) + (start * sp) @ ax
    axes = None
    if geometry.axes is not None:
        axes = tuple(as_vec3(-ax[p] if f else ax[p])
                     for p, f in zip(plan.perm, plan.flips, strict=True))
    return Geometry(spacing=as_vec3(sp[list(plan.perm)]), origin=as_vec3(origin),
                    axes=axes, positions=None)  # type: ignore[arg-type]


#: the file that marks a fixed-path scratch transpose as complete
DONE_FILE = "transpose-complete"


def transpose_done(path: str | Path | Location) -> bool:
    """True when the scratch transpose at ``path`` (a folder or URL) was written completely."""
    return (locate(path) / DONE_FILE).is_file()


class Reorient(Stage):
    """Permute and flip the index axes (see the module doc for the two paths)."""

    def __init__(self, source: PlaneSource, plan: Reorientation,
                 scratch_dir: str | Path | None = None, band: int | None = None,
                 label: str | None = None, angle: float = 0.0, stack: int | None = None,
                 transpose_path: str | Path | Location | None = None) -> None:
        """``stack`` input planes per scratch chunk (default: up to 8 within
        :data:`BAND_BUDGET`); ``transpose_path``: a fixed place for the scratch array (a
        local folder or a URL), kept (not deleted on close) and reused when complete, so
        that several processes of one ingest, or a resumed one, share one copy."""
        super().__init__(source)
        if not source.geometry.is_uniform():
            raise ParameterError("reorientation needs evenly spaced planes: resample along z "
                                 "first")
        self.plan = plan
        self.shape = plan.output_shape(source.shape)
        self.geometry = reoriented_geometry(source.geometry, source.shape, plan)
        out_plane = self.shape[1] * self.shape[2] * self.dtype.itemsize
        if band is None:
            band = max(1, min(WINDOW_PLANES, BAND_BUDGET // max(1, out_plane)))
        if int(band) < 1:
            raise ParameterError(f"reorientation band must be at least 1 plane, not {band}")
        self.band = min(int(band), self.shape[0])
        in_plane = source.plane_nbytes
        if stack is None:
            stack = max(1, min(WINDOW_PLANES, BAND_BUDGET // max(1, in_plane)))
        if int(stack) < 1:
            raise ParameterError(f"reorientation stack must be at least 1 plane, not {stack}")
        self.stack = min(int(stack), source.shape[0])
        self.transpose_path = None if transpose_path is None else locate(transpose_path)
        scratch = None if scratch_dir is None else locate(scratch_dir)
        # a URL serves only as the place of a fixed transpose (temporaries are local)
        self.scratch_dir = scratch if isinstance(scratch, Path) else None
        if not plan.streams and self.scratch_dir is None and self.transpose_path is None:
            raise ParameterError("this reorientation moves the planes' axis in-plane and "
                                 "needs a local scratch directory or a transpose path")
        self._temp = None
        self._tmpdir: Path | None = None
        self._finalizer: weakref.finalize | None = None
        self._band_start = -1
        self._band_data: np.ndarray | None = None
        how = ("streamed" if plan.streams else
               f"out of core, bands of {self.band} planes, scratch chunks of {self.stack}")
        self.provenance = derive_provenance(
            source, "reorient",
            {"axes": plan.spec, "view": label, "perm": list(plan.perm),
             "flips": list(plan.flips), "out_of_core": not plan.streams,
             "band": None if plan.streams else self.band,
             "stack": None if plan.streams else self.stack, "max_angle_deg": float(angle)},
            f"reoriented{' to the ' + label + ' view' if label else ''}: axes {plan.spec} "
            f"({how})" + (f"; largest deviation {angle:.1f} deg" if angle > 0.05 else ""))

    # -- streaming path
    def _read(self, k: int) -> np.ndarray:
        if self.plan.streams:
            return self._read_streaming(k)
        return self._read_banded(k)

    def _read_streaming(self, k: int) -> np.ndarray:
        perm, flips = self.plan.perm, self.plan.flips
        src_k = self.source.shape[0] - 1 - k if flips[0] else k
        plane = self.source.read_plane(src_k)
        if perm[1] == 2:
            plane = plane.T
        if flips[1]:
            plane = plane[::-1, :]
        if flips[2]:
            plane = plane[:, ::-1]
        return np.ascontiguousarray(plane)  # a fresh plane: views of it may be returned

    # -- out-of-core path
    def _ensure_temp(self) -> None:
        if self._temp is not None:
            return
        import zarr
        from zarr.codecs import BloscCodec

        src = self.source
        q = self.plan.perm[0]
        if self.transpose_path is not None and transpose_done(self.transpose_path):
            self._temp = open_array(self.transpose_path, mode="r")
            return
        need = int(np.prod(src.shape)) * self.dtype.itemsize
        target: Path | Location
        if isinstance(self.transpose_path, Location):
            target = self.transpose_path  # an object store: no local disk to check
        else:
            if self.transpose_path is not None:
                self.scratch_dir = self.transpose_path.parent
            assert self.scratch_dir is not None
            self.scratch_dir.mkdir(parents=True, exist_ok=True)
            free = disk_free(self.scratch_dir)
            if need > free:
                raise StoreError(f"reorientation needs {human_size(need)} of scratch space, "
                                 f"only {human_size(free)} free", self.scratch_dir)
            if self.transpose_path is None:
                self._tmpdir = Path(tempfile.mkdtemp(prefix="reorient-", dir=self.scratch_dir))
                self._finalizer = weakref.finalize(self, shutil.rmtree, str(self._tmpdir),
                                                   True)
                target = self._tmpdir / "transpose.zarr"
            else:
                target = self.transpose_path
        chunks = [self.stack, src.shape[1], src.shape[2]]
        chunks[q] = self.band
        try:
            temp = zarr.create_array(
                store=zarr_store(target) if isinstance(target, Location) else str(target),
                shape=src.shape, overwrite=True,
                chunks=tuple(chunks), dtype=self.dtype, fill_value=0,
                compressors=BloscCodec(cname="lz4", clevel=1, shuffle="shuffle"))
            buf = np.empty((self.stack,) + src.shape[1:], self.dtype)
            for k0 in range(0, src.shape[0], self.stack):
                n = min(self.stack, src.shape[0] - k0)
                for i in range(n):
                    buf[i] = src.read_plane(k0 + i)
                temp[k0:k0 + n] = buf[:n]
            del buf
            if self.transpose_path is not None:
                (self.transpose_path / DONE_FILE).write_text("done\n")
        except BaseException:
            self._cleanup()
            raise
        self._temp = temp

    def _read_banded(self, k: int) -> np.ndarray:
        j0 = (k // self.band) * self.band
        if j0 != self._band_start:
            self._ensure_temp()
            self._band_data = None  # release the old band before reading the new one
            j1 = min(j0 + self.band, self.shape[0])
            q = self.plan.perm[0]
            n = self.source.shape[q]
            lo, hi = (n - j1, n - j0) if self.plan.flips[0] else (j0, j1)
            index = [slice(None)] * 3
            index[q] = slice(lo, hi)
            assert self._temp is not None
            slab = np.asarray(self._temp[tuple(index)])
            self._band_data = self.plan.apply(slab)
            self._band_start = j0
        assert self._band_data is not None
        return np.array(self._band_data[k - j0], order="C", copy=True)

    @property
    def resident_planes(self) -> int:
        """Output planes currently held by the out-of-core band (0 when streaming)."""
        return 0 if self._band_data is None else int(self._band_data.shape[0])

    def _cleanup(self) -> None:
        self._temp = None
        self._band_data = None
        self._band_start = -1
        if self._finalizer is not None:
            self._finalizer()
            self._finalizer = None
        self._tmpdir = None

    def close(self) -> None:
        self._cleanup()
        super().close()
