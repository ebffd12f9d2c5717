"""Low-pass filters: a 2D Gaussian per plane and a 3D box (moving average) along a
sliding window of planes. Both compute in the working float dtype."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
from scipy import ndimage

from holostream.errors import ParameterError
from holostream.store.preprocess.base import Stage, derive_provenance, work_dtype
from holostream.store.source import PlaneSource

#: border handling of both filters (edge voxels repeated)
BORDER_MODE = "nearest"
BOX_SIZES = (3, 5)

# ---------------------------------------------------------------- kernels


def gaussian_plane(plane: np.ndarray, sigma: tuple[float, float], dtype: np.dtype
                   ) -> np.ndarray:
    """``scipy.ndimage.gaussian_filter`` of one plane (mode ``nearest``, truncate 4)."""
    return ndimage.gaussian_filter(plane.astype(dtype, copy=False), sigma, mode=BORDER_MODE)


def box_plane(plane: np.ndarray, size: int, dtype: np.dtype) -> np.ndarray:
    """In-plane part of the box filter: ``uniform_filter`` over rows and columns."""
    return ndimage.uniform_filter(plane.astype(dtype, copy=False), size, mode=BORDER_MODE)


def box_window(k: int, nz: int, size: int) -> list[int]:
    """Input planes averaged for output plane ``k`` (edges repeated, mode ``nearest``)."""
    r = size // 2
    return [min(max(j, 0), nz - 1) for j in range(k - r, k + r + 1)]


# ---------------------------------------------------------------- stages


class GaussianLowpass(Stage):
    """2D Gaussian low-pass of every plane; ``sigma`` in pixels, or in mm (``units="mm"``,
    converted with the plane's pixel spacing, per axis)."""

    def __init__(self, source: PlaneSource, sigma: float, units: str = "px") -> None:
        super().__init__(source)
        if not sigma > 0:
            raise ParameterError(f"low-pass sigma must be > 0, not {sigma}")
        if units not in ("px", "mm"):
            raise ParameterError(f"low-pass sigma units must be 'px' or 'mm', not {units!r}")
        _, sy, sx = source.geometry.spacing
        self.sigma_px = ((float(sigma), float(sigma)) if units == "px"
                         else (float(sigma) / sy, float(sigma) / sx))
        self.dtype = work_dtype(source.dtype)
        self.provenance = derive_provenance(
            source, "lowpass", {"sigma": float(sigma), "units": units,
                                "sigma_px": list(self.sigma_px), "mode": BORDER_MODE},
            f"2D Gaussian low-pass per plane, sigma {sigma:g} {units} "
            f"({self.sigma_px[0]:.3g} x {self.sigma_px[1]:.3g} px)")

    def _read(self, k: int) -> np.ndarray:
        return gaussian_plane(self.source.read_plane(k), self.sigma_px, self.dtype)


class BoxFilter(Stage):
    """3D box filter of ``size`` (3 or 5) voxels a side, equal to
    ``scipy.ndimage.uniform_filter(volume, size, mode="nearest")``.

    Holds the in-plane-filtered planes of a window of ``size`` input planes.
    """

    def __init__(self, source: PlaneSource, size: int) -> None:
        super().__init__(source)
        if size not in BOX_SIZES:
            raise ParameterError(f"box filter size must be 3 or 5 voxels, not {size}")
        self.size = int(size)
        self.dtype = work_dtype(source.dtype)
        self._filtered: OrderedDict[int, np.ndarray] = OrderedDict()
        self.provenance = derive_provenance(
            source, "box", {"size": self.size, "mode": BORDER_MODE},
            f"3D box filter {size} x {size} x {size} voxels (edges repeated)")

    def _filtered_plane(self, j: int) -> np.ndarray:
        if j in self._filtered:
            self._filtered.move_to_end(j)
            return self._filtered[j]
        plane = box_plane(self.source.read_plane(j), self.size, self.dtype)
        self._filtered[j] = plane
        while len(self._filtered) > self.size:
            self._filtered.popitem(last=False)
        return plane

    @property
    def resident_planes(self) -> int:
        return len(self._filtered)

    def _read(self, k: int) -> np.ndarray:
        acc = np.zeros(self.shape[1:], np.float64)
        for j in box_window(k, self.shape[0], self.size):
            acc += self._filtered_plane(j)
        acc /= self.size
        return acc.astype(self.dtype)
