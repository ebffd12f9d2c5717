"""What every preprocessing stage shares: the wrapper base class, provenance, geometry maths.

Physical position of voxel ``(k, j, i)`` of a volume with geometry ``g``::

    origin + positions[k] * axes[0] + j * sy * axes[1] + i * sx * axes[2]

(LPS mm; ``positions[k] = k * sz`` when uniform). A source without a patient
orientation (``axes is None``) is treated, for origin arithmetic only, as if its index
axes were the LPS axes (x along columns, y along rows, z along planes); its output keeps
``axes = None``.
"""

from __future__ import annotations

import abc
import copy
from pathlib import Path
from typing import Any

import numpy as np

from holostream.store.source import Geometry, PlaneSource, Provenance, Vec3

#: index axes z, y, x in LPS for a source that carries no orientation (see module doc)
IMPLICIT_AXES: tuple[Vec3, Vec3, Vec3] = ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0))


def work_dtype(dtype: np.dtype | str) -> np.dtype:
    """Floating dtype in which a stage computes values from ``dtype`` input.

    float32 for data of up to 16 bits (exact for every such integer), float64 for wider
    integers and float64 input.
    """
    dt = np.dtype(dtype)
    if dt == np.float64 or (dt.kind in "iu" and dt.itemsize >= 4):
        return np.dtype(np.float64)
    return np.dtype(np.float32)


def frame_axes(geometry: Geometry) -> np.ndarray:
    """``(3, 3)`` rows: LPS vectors of index axes z, y, x (implicit frame if none)."""
    return np.asarray(geometry.axes if geometry.axes is not None else IMPLICIT_AXES, float)


def voxel_lps(geometry: Geometry, index: tuple[float, float, float],
              nz: int | None = None) -> np.ndarray:
    """LPS position in mm of the (possibly fractional) voxel ``(k, j, i)``."""
    k, j, i = index
    if geometry.positions is not None:
        pos = np.asarray(geometry.positions, float)
        zmm = float(np.interp(k, np.arange(len(pos)), pos))
    else:
        zmm = k * geometry.spacing[0]
    ax = frame_axes(geometry)
    offset = zmm * ax[0] + j * geometry.spacing[1] * ax[1] + i * geometry.spacing[2] * ax[2]
    return np.asarray(geometry.origin, float) + offset


def input_name(source: PlaneSource) -> str | None:
    """What a message names for the input under a chain of stages: the reader's path
    (its one file, or the folder of its files) when it has one, else its description.

    Never computes file digests."""
    base = source
    while isinstance(base, Stage):
        base = base.source
    path = getattr(base, "path", None)
    if path:
        return str(path)
    args = getattr(base, "_prov_args", None)  # ReaderSource: (fmt, files, dirs, ...)
    if args:
        files, dirs = list(args[1]), list(args[2])
        if dirs:
            return str(dirs[0])
        if len(files) == 1:
            return str(files[0])
        if files:
            return str(Path(files[0]).parent)
    prov = getattr(base, "_provenance", None) or (
        None if args else getattr(base, "provenance", None))
    files = getattr(prov, "files", None) or []
    if len(files) == 1 and isinstance(files[0], dict) and files[0].get("path"):
        return str(files[0]["path"])
    return " ".join(str(base.description or "").split()) or None


def as_vec3(v: np.ndarray | tuple[float, ...]) -> Vec3:
    """Plain-float 3-tuple (geometry fields hold plain floats, never numpy scalars)."""
    a = [float(c) for c in v]
    return (a[0], a[1], a[2])


def derive_provenance(source: PlaneSource, stage: str, params: dict[str, Any],
                      note: str) -> Provenance:
    """A copy of the source's provenance with this stage's parameters and note appended.

    Stages are recorded in order under ``params["preprocess_stages"]`` as
    ``{"stage": name, **params}``.
    """
    prov = copy.deepcopy(source.provenance)
    stages = list(prov.params.get("preprocess_stages", []))
    stages.append({"stage": stage, **params})
    prov.params["preprocess_stages"] = stages
    prov.notes.append(note)
    return prov


class Stage(PlaneSource):
    """A :class:`PlaneSource` computed from another one (``self.source``).

    Subclasses set ``shape``, ``dtype``, ``geometry`` and ``provenance`` in ``__init__``
    (after calling ``super().__init__(source)``) and implement ``_read(k)``.
    """

    def __init__(self, source: PlaneSource) -> None:
        self.source = source
        self.shape = source.shape
        self.dtype = np.dtype(source.dtype)
        self.geometry = source.geometry
        self.modality = source.modality
        self.provenance = copy.deepcopy(source.provenance)
        self.description = source.description
        #: the values' units and whether they are labels (see holostream.store.units)
        self.units: str | None = getattr(source, "units", None)
        self.labels: bool = bool(getattr(source, "labels", False))

    def read_plane(self, k: int) -> np.ndarray:
        k = int(k)
        if not 0 <= k < self.shape[0]:
            raise IndexError(f"plane {k} out of range 0..{self.shape[0] - 1}")
        return self._read(k)

    @abc.abstractmethod
    def _read(self, k: int) -> np.ndarray:
        """Plane ``k`` (in range) of this stage's output."""

    def close(self) -> None:
        self.source.close()


class Passthrough(Stage):
    """The input unchanged (carries the pipeline's provenance when no stage applies)."""

    def _read(self, k: int) -> np.ndarray:
        return self.source.read_plane(k)
