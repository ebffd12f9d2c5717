"""Cropping: an explicit box, or the bounding box of the voxels above a threshold."""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

from holostream.errors import InputError, ParameterError
from holostream.store.preprocess.base import Stage, as_vec3, derive_provenance, voxel_lps
from holostream.store.source import PlaneSource

Box = tuple[tuple[int, int], tuple[int, int], tuple[int, int]]
#: one axis of a crop request: (start, stop), either may be None (= the volume's end)
AxisRange = tuple[int | None, int | None]

_PART = re.compile(r"^\s*(-?\d+)?\s*(?::\s*(-?\d+)?\s*(?::\s*)?)?$")


def parse_crop(spec: str | Sequence[object]) -> tuple[AxisRange, AxisRange, AxisRange]:
    """Read a crop request in voxels, ``z0:z1,y0:y1,x0:x1``.

    Any bound or whole axis may be omitted (``"10:50,,20:"``, ``":,::,20:200"``; missing
    trailing axes mean the whole axis); negative bounds count from the end, as in Python;
    a Python-style empty step (``"::"``, ``"2:9:"``) is accepted, other steps are not.
    A sequence of three ``(start, stop)`` pairs (or ``None`` / ``"a:b"`` strings) works too.
    """
    text = isinstance(spec, str)
    parts: list[object] = (list(spec.split(",")) if spec.strip() else []) if text else list(spec)
    if len(parts) > 3:
        raise ParameterError(f"crop {spec!r} has more than three axes (z0:z1,y0:y1,x0:x1)")
    parts += [None] * (3 - len(parts))
    out: list[AxisRange] = []
    for part in parts:
        if part is None:
            out.append((None, None))
        elif isinstance(part, str):
            m = _PART.match(part)
            if m is None or (part.strip() and ":" not in part):
                raise ParameterError(f"crop {spec!r}: cannot read {part.strip()!r} as start:stop")
            out.append((None if m.group(1) is None else int(m.group(1)),
                        None if m.group(2) is None else int(m.group(2))))
        elif isinstance(part, Sequence) and len(part) == 2:
            lo, hi = part
            out.append((None if lo is None else int(lo), None if hi is None else int(hi)))  # type: ignore[arg-type]
        else:
            raise ParameterError(f"crop {spec!r}: each axis must be start:stop or [start, stop]")
    return out[0], out[1], out[2]


def resolve_box(request: Sequence[AxisRange], shape: tuple[int, int, int]) -> Box:
    """Concrete ``((z0, z1), (y0, y1), (x0, x1))`` inside ``shape``; refuse an empty box."""
    box = []
    for (lo, hi), n, name in zip(request, shape, "zyx", strict=True):
        start, stop, _ = slice(lo, hi).indices(n)
        if stop <= start:
            raise ParameterError(f"crop {name} range {lo}:{hi} is empty for {n} voxels")
        box.append((start, stop))
    return box[0], box[1], box[2]


def find_bounding_box(source: PlaneSource, threshold: float, margin: int = 0) -> Box:
    """Bounding box (half-open) of the voxels ``> threshold``, grown by ``margin`` voxels
    and clipped to the volume. One pass over the source, one plane at a time."""
    nz, ny, nx = source.shape
    zlo = ylo = xlo = None
    zhi = yhi = xhi = -1
    for k in range(nz):
        mask = source.read_plane(k) > threshold
        rows = np.flatnonzero(mask.any(axis=1))
        if rows.size == 0:
            continue
        cols = np.flatnonzero(mask.any(axis=0))
        zlo = k if zlo is None else zlo
        zhi = k
        ylo = int(rows[0]) if ylo is None else min(ylo, int(rows[0]))
        yhi = max(yhi, int(rows[-1]))
        xlo = int(cols[0]) if xlo is None else min(xlo, int(cols[0]))
        xhi = max(xhi, int(cols[-1]))
    if zlo is None:
        raise InputError(f"auto-crop: no voxel is above the threshold {threshold:g}; lower it "
                         "or crop explicitly")
    assert ylo is not None and xlo is not None
    m = int(margin)
    return ((max(0, zlo - m), min(nz, zhi + 1 + m)), (max(0, ylo - m), min(ny, yhi + 1 + m)),
            (max(0, xlo - m), min(nx, xhi + 1 + m)))


class Crop(Stage):
    """Keep the box ``((z0, z1), (y0, y1), (x0, x1))`` (half-open, input voxels)."""

    def __init__(self, source: PlaneSource, box: Box, reason: dict[str, object] | None = None
                 ) -> None:
        super().__init__(source)
        (z0, z1), (y0, y1), (x0, x1) = box
        self.box = box
        self.shape = (z1 - z0, y1 - y0, x1 - x0)
        g = source.geometry
        origin = voxel_lps(g, (z0, y0, x0))
        positions = None
        if g.positions is not None:
            pos = np.asarray(g.positions, float)[z0:z1]
            positions = tuple(float(p) for p in pos - pos[0])
        self.geometry = g.with_(origin=as_vec3(origin), positions=positions)
        extra = reason or {"mode": "box"}
        self.provenance = derive_provenance(
            source, "crop", {"box": [[z0, z1], [y0, y1], [x0, x1]],
                             "input_shape": list(source.shape), **extra},
            f"cropped to z {z0}:{z1}, y {y0}:{y1}, x {x0}:{x1} of {source.shape}"
            + (f" (auto: voxels > {extra['threshold']:g}, margin {extra['margin']})"
               if extra.get("mode") == "auto" else ""))

    @classmethod
    def auto(cls, source: PlaneSource, threshold: float, margin: int = 0) -> Crop:
        """Crop to the bounding box of the voxels above ``threshold`` (one extra pass)."""
        if int(margin) < 0:
            raise ParameterError(f"crop margin must be >= 0 voxels, not {margin}")
        box = find_bounding_box(source, threshold, margin)
        return cls(source, box, {"mode": "auto", "threshold": float(threshold),
                                 "margin": int(margin)})

    def _read(self, k: int) -> np.ndarray:
        (z0, _), (y0, y1), (x0, x1) = self.box
        plane = self.source.read_plane(z0 + k)
        if (y1 - y0, x1 - x0) == plane.shape:
            return plane
        return plane[y0:y1, x0:x1].copy()  # a copy: the full plane is freed
