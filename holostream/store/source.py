"""The interface between scan readers, preprocessing stages and the store writer.

A :class:`PlaneSource` is a volume that can be read one plane at a time, indexed
``(z, y, x)`` = (plane, row, column). Readers produce one; each preprocessing stage
wraps one and is one; the ingest writer drains the last. Nothing here holds more than
a few planes.

Geometry follows DICOM's patient coordinates (LPS: +x toward the patient's left,
+y toward posterior, +z toward superior), in millimetres.
"""

from __future__ import annotations

import hashlib
from abc import ABC, abstractmethod
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Geometry:
    """Where a volume's voxels are.

    ``spacing`` is ``(sz, sy, sx)`` in mm. ``positions`` holds each plane's position
    in mm along the z axis (relative to plane 0, increasing); ``None`` means uniform
    ``k * sz``. ``origin`` is the LPS position of voxel (0, 0, 0). ``axes`` gives the
    LPS unit vectors of the index axes z, y, x, or ``None`` when the source carries no
    patient orientation (raw files, TIFF, npy ...).
    """

    spacing: Vec3
    origin: Vec3 = (0.0, 0.0, 0.0)
    axes: tuple[Vec3, Vec3, Vec3] | None = None
    positions: tuple[float, ...] | None = None

    def is_uniform(self, rtol: float = 1e-3) -> bool:
        """True when the planes are evenly spaced at ``spacing[0]``."""
        if self.positions is None or len(self.positions) < 2:
            return True
        steps = np.diff(np.asarray(self.positions, dtype=float))
        return bool(np.allclose(steps, self.spacing[0], rtol=rtol, atol=1e-6))

    def plane_positions(self, nz: int) -> np.ndarray:
        """Positions in mm of the ``nz`` planes along z (relative to plane 0)."""
        if self.positions is not None:
            return np.asarray(self.positions, dtype=float)
        return np.arange(nz, dtype=float) * self.spacing[0]

    def with_(self, **changes: Any) -> Geometry:
        return replace(self, **changes)

    def to_attrs(self) -> dict[str, Any]:
        return {
            "spacing": [float(s) for s in self.spacing],
            "origin": [float(o) for o in self.origin],
            "axes": None if self.axes is None else {
                name: [float(c) for c in vec] for name, vec in zip("zyx", self.axes, strict=True)
            },
        }

    @classmethod
    def from_attrs(cls, attrs: dict[str, Any]) -> Geometry:
        axes = attrs.get("axes")
        return cls(
            spacing=tuple(float(s) for s in attrs["spacing"]),  # type: ignore[arg-type]
            origin=tuple(float(o) for o in attrs.get("origin", (0, 0, 0))),  # type: ignore[arg-type]
            axes=None if axes is None else tuple(  # type: ignore[arg-type]
                tuple(float(c) for c in axes[n]) for n in "zyx"
            ),
        )


@dataclass
class Provenance:
    """What a volume was made from: format, source files with digests, parameters."""

    format: str
    files: list[dict[str, Any]] = field(default_factory=list)
    params: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def to_attrs(self) -> dict[str, Any]:
        return {"format": self.format, "files": self.files, "params": self.params,
                "notes": self.notes}


def file_digest(path: str | Path) -> dict[str, Any]:
    """``{"path", "bytes", "sha256"}`` for one source file, read in 1 MiB blocks."""
    p = Path(path)
    h = hashlib.sha256()
    with p.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return {"path": str(p), "bytes": p.stat().st_size, "sha256": h.hexdigest()}


class PlaneSource(ABC):
    """A volume readable plane by plane. Subclasses set the attributes in ``__init__``.

    ``read_plane(k)`` returns a new ``(Y, X)`` array of ``dtype`` (the caller may
    modify it). Planes are usually requested in increasing order; random order must
    work too but may be slower.
    """

    shape: tuple[int, int, int]
    dtype: np.dtype
    geometry: Geometry
    modality: str | None = None
    provenance: Provenance
    #: a one-line human description of where the data came from (no patient data)
    description: str = ""

    @abstractmethod
    def read_plane(self, k: int) -> np.ndarray:
        """Plane ``k`` as a ``(Y, X)`` array of ``self.dtype``."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release files held open."""

    @property
    def plane_nbytes(self) -> int:
        return int(self.shape[1] * self.shape[2] * np.dtype(self.dtype).itemsize)

    def __enter__(self) -> PlaneSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class PlaneCache:
    """A tiny LRU of planes for stages that read a sliding window of their input."""

    def __init__(self, source: PlaneSource, size: int = 3) -> None:
        self.source = source
        self.size = size
        self._planes: OrderedDict[int, np.ndarray] = OrderedDict()

    def get(self, k: int) -> np.ndarray:
        """Plane ``k`` of the source (shared: do not modify it)."""
        if k in self._planes:
            self._planes.move_to_end(k)
            return self._planes[k]
        plane = self.source.read_plane(k)
        plane.setflags(write=False)
        self._planes[k] = plane
        while len(self._planes) > self.size:
            self._planes.popitem(last=False)
        return plane


class ArraySource(PlaneSource):
    """An in-memory array as a source (tests, small volumes, the phantom's planes)."""

    def __init__(self, array: np.ndarray, geometry: Geometry | None = None,
                 modality: str | None = None, fmt: str = "array") -> None:
        if array.ndim != 3:
            raise ValueError("ArraySource needs a 3-D array")
        self.array = array
        self.shape = tuple(int(n) for n in array.shape)  # type: ignore[assignment]
        self.dtype = array.dtype
        self.geometry = geometry or Geometry(spacing=(1.0, 1.0, 1.0))
        self.modality = modality
        self.provenance = Provenance(format=fmt)
        self.description = f"in-memory array {self.shape}"

    def read_plane(self, k: int) -> np.ndarray:
        return np.array(self.array[k], copy=True)
