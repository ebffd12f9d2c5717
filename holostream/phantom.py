"""A deterministic procedural CT-like head phantom, generated plane by plane.

Values follow a 16-bit CT convention (air 0, water about 1024, bone 1500–2400) so the
thesis's bone mapping ``1200–3000`` applies. The phantom is already oriented for an
anterior view: planes are coronal, z runs front to back, y top to bottom, x toward
the patient's left. Any size can be generated, one plane at a time, so it is also the
source of large test volumes.
"""

from __future__ import annotations

import numpy as np

from holostream.store.source import Geometry, PlaneSource, Provenance

AIR, SOFT, BRAIN, VENTRICLE, EYE, BONE = 0, 1040, 1080, 1030, 1050, 1900
#: LPS directions of the index axes z, y, x for an anterior view
ANTERIOR_AXES = ((0.0, 1.0, 0.0), (0.0, 0.0, -1.0), (1.0, 0.0, 0.0))


def _ellipsoid(z: np.ndarray, y: np.ndarray, x: np.ndarray,
               c: tuple[float, float, float], r: tuple[float, float, float]) -> np.ndarray:
    return ((z - c[0]) / r[0]) ** 2 + ((y - c[1]) / r[1]) ** 2 + ((x - c[2]) / r[2]) ** 2


def _soft(e: np.ndarray, width: float) -> np.ndarray:
    """A mask that is 1 inside ``e <= 1`` and falls to 0 across ``width`` (normalised
    units) at the surface: partial-volume edges, so gradients and normals are smooth."""
    d = (1.0 - np.sqrt(np.maximum(e, 0.0))) / width
    return np.clip(d + 0.5, 0.0, 1.0)


def _put(out: np.ndarray, mask: np.ndarray, value: float | np.ndarray) -> None:
    out *= 1.0 - mask
    out += mask * value


def phantom_plane(k: int, shape: tuple[int, int, int], noise: float = 8.0,
                  seed: int = 1988) -> np.ndarray:
    """Plane ``k`` of a head phantom of ``shape`` (Z, Y, X), as uint16."""
    nz, ny, nx = shape
    z = np.float64(2.0 * (k + 0.5) / nz - 1.0)
    y = (2.0 * (np.arange(ny) + 0.5) / ny - 1.0)[:, None]
    x = (2.0 * (np.arange(nx) + 0.5) / nx - 1.0)[None, :]
    w = 3.0 / min(shape)  # about 1.5 voxels
    out = np.zeros((ny, nx), np.float64)
    head = _ellipsoid(z, y, x, (0.0, -0.05, 0.0), (0.86, 0.80, 0.70))
    _put(out, _soft(head, w), SOFT)
    # thicker bone at the skull base, thinner at the vault
    bone = BONE + 300.0 * np.clip(y + 0.2, 0.0, 1.0) + 0.0 * x
    _put(out, _soft(_ellipsoid(z, y, x, (0.02, -0.12, 0.0), (0.78, 0.66, 0.63)), w), bone)
    _put(out, _soft(_ellipsoid(z, y, x, (0.03, -0.11, 0.0), (0.70, 0.58, 0.55)), w), BRAIN)
    for side in (-1.0, 1.0):
        _put(out, _soft(_ellipsoid(z, y, x, (0.05, -0.2, side * 0.12), (0.25, 0.12, 0.07)), w),
             VENTRICLE)
        _put(out, _soft(_ellipsoid(z, y, x, (-0.62, 0.0, side * 0.26), (0.16, 0.14, 0.14)), w),
             SOFT)
        _put(out, _soft(_ellipsoid(z, y, x, (-0.66, 0.0, side * 0.26), (0.10, 0.10, 0.10)), w),
             EYE)
    inside = _soft(head, w)
    # mandible: a U-shaped bar of bone low in the face
    ring = np.sqrt((x / 0.5) ** 2 + ((z - 0.2) / 0.75) ** 2) + 0.0 * y
    jaw = ((ring - 0.92) / 0.08) ** 2 + ((y - 0.58) / 0.07) ** 2
    front = np.clip((0.2 - z) / w + 0.5, 0.0, 1.0)
    _put(out, _soft(jaw, w / 0.08) * inside * front, BONE + 200)
    # cervical spine: a vertical column of bone behind the jaw
    spine = ((z - 0.35) / 0.13) ** 2 + (x / 0.13) ** 2 + 0.0 * y
    below = np.clip((y - 0.35) / w + 0.5, 0.0, 1.0)
    _put(out, _soft(spine, w / 0.13) * below * inside, BONE + 100)
    if noise > 0:
        rng = np.random.default_rng((seed, k))
        out += rng.normal(0.0, noise, size=out.shape) * (out > 1.0)
    return np.clip(np.rint(out), 0, 65535).astype(np.uint16)


class PhantomSource(PlaneSource):
    """The head phantom as a plane source of any shape."""

    def __init__(self, shape: tuple[int, int, int] = (128, 128, 128),
                 spacing: tuple[float, float, float] | None = None,
                 noise: float = 8.0, seed: int = 1988) -> None:
        self.shape = tuple(int(n) for n in shape)  # type: ignore[assignment]
        if len(self.shape) != 3 or min(self.shape) < 2:
            raise ValueError("a phantom needs three extents of at least 2")
        # default: a 200 mm head whatever the voxel count
        sp = spacing or tuple(200.0 / n for n in self.shape)
        self.dtype = np.dtype(np.uint16)
        self.geometry = Geometry(spacing=tuple(float(s) for s in sp),  # type: ignore[arg-type]
                                 axes=ANTERIOR_AXES)
        self.modality = "CT"
        self.noise, self.seed = noise, seed
        self.provenance = Provenance(format="phantom", params={
            "shape": list(self.shape), "spacing": list(self.geometry.spacing),
            "noise": noise, "seed": seed})
        self.description = f"procedural CT head phantom {self.shape}"

    def read_plane(self, k: int) -> np.ndarray:
        return phantom_plane(k, self.shape, self.noise, self.seed)
