"""The demo's head phantom: an analytic CT head in Hounsfield units, generated plane by
plane, smooth and band-limited so that its rendered surfaces show neither rings nor stairs.

Every structure is a smooth occupancy ``m ∈ [0, 1]`` of a signed distance ``d`` (mm,
positive inside), painted over what lies below it::

    m = S((d + w) / 2w),   S(t) = 6t⁵ − 15t⁴ + 10t³ on [0, 1] (C², "smootherstep")
    value ← value·(1 − m) + m·v

with ``w = max(2 mm, 2 voxels)``: each boundary spreads over at least four voxels, as a
scanner's point-spread function would blur it, so gradients (the normals of shading) vary
smoothly from voxel to voxel. A sharp or quantised profile sampled on a coarse grid is
what makes the concentric rings around a highlight and the stair-stepped edges of the
older phantom (:mod:`holostream.phantom`, kept for large test volumes). An ellipsoid's
distance is the first-order estimate ``d = (1 − q)·q / |Σ Δᵢ/rᵢ²|`` with
``q = |Δ/r|`` (exact on a sphere, within the profile's width elsewhere).

Anatomy (mm; the head centred in a 200 mm cube; planes are coronal, ``z`` runs front to
back, ``y`` top to bottom, ``x`` toward the patient's left, as for
:data:`holostream.phantom.ANTERIOR_AXES`): skin and soft tissue (40 HU) over cranium, face
and neck, a nose; a 7 mm skull (1200 HU) around the brain (30 HU); orbits (fat, −80 HU)
with eyes (10 HU); a facial skeleton with a nasal cavity and maxillary sinuses (air); a
mandible with its rami (1300 HU); two arches of teeth (2000 HU); a cervical spine whose
density varies smoothly from vertebral body to disc. Air is −1000 HU.
"""

from __future__ import annotations

import math

import numpy as np

from holostream.phantom import ANTERIOR_AXES
from holostream.store.source import Geometry, PlaneSource, Provenance

AIR, SOFT, FAT, BRAIN, EYE = -1000.0, 40.0, -80.0, 30.0, 10.0
SKULL, MANDIBLE, TOOTH, VERTEBRA = 1200.0, 1300.0, 2000.0, 900.0
#: the head's extent, mm (the cube the phantom fills whatever its voxel count)
EXTENT = 200.0

Box = tuple[slice, slice]


def smootherstep(t: np.ndarray) -> np.ndarray:
    """``6t⁵ − 15t⁴ + 10t³`` of ``t`` clipped to [0, 1] (Perlin's C² step)."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * t * (t * (6.0 * t - 15.0) + 10.0)


class _Plane:
    """One coronal plane's coordinates (mm, volume centre at 0) and its painted values."""

    def __init__(self, z: float, y: np.ndarray, x: np.ndarray, w: float) -> None:
        self.z, self.y, self.x, self.w = z, y, x, w
        self.out = np.full((y.size, x.size), AIR)

    def box(self, c: tuple[float, float, float], r: tuple[float, float, float]) -> Box | None:
        """Rows and columns that an ellipsoid (grown by the profile's width) touches."""
        pad = self.w
        if abs(self.z - c[0]) > r[0] + pad:
            return None
        rows = np.flatnonzero(np.abs(self.y - c[1]) <= r[1] + pad)
        cols = np.flatnonzero(np.abs(self.x - c[2]) <= r[2] + pad)
        if rows.size == 0 or cols.size == 0:
            return None
        return slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)

    def grid(self, box: Box) -> tuple[np.ndarray, np.ndarray]:
        return self.y[box[0], None], self.x[None, box[1]]

    def ellipsoid(self, c: tuple[float, float, float], r: tuple[float, float, float]
                  ) -> tuple[Box, np.ndarray] | None:
        """Occupancy of an ellipsoid (centre ``c``, radii ``r``, (z, y, x) mm) on its box."""
        box = self.box(c, r)
        if box is None:
            return None
        y, x = self.grid(box)
        dz, dy, dx = (self.z - c[0]) / r[0], (y - c[1]) / r[1], (x - c[2]) / r[2]
        q = np.sqrt(dz * dz + dy * dy + dx * dx)
        g = np.sqrt((dz / r[0]) ** 2 + (dy / r[1]) ** 2 + (dx / r[2]) ** 2)
        d = (1.0 - q) * q / np.maximum(g, 1e-9)
        d = np.where(q < 1e-6, min(r), d)
        return box, self.occupancy(d)

    def field(self, c: tuple[float, float, float], r: tuple[float, float, float]
              ) -> np.ndarray:
        """An ellipsoid's occupancy on the whole plane (0 outside its box)."""
        m = np.zeros_like(self.out)
        shape = self.ellipsoid(c, r)
        if shape is not None:
            m[shape[0]] = shape[1]
        return m

    def occupancy(self, d: np.ndarray) -> np.ndarray:
        return smootherstep((d + self.w) / (2.0 * self.w))

    def put(self, shape: tuple[Box, np.ndarray] | None, value: float,
            mask: np.ndarray | float = 1.0) -> None:
        """Paint ``value`` with occupancy ``m·mask`` over what lies below."""
        if shape is None:
            return
        box, m = shape
        m = m * (mask[box] if isinstance(mask, np.ndarray) else mask)
        view = self.out[box]
        view *= 1.0 - m
        view += m * value

    def below(self, y0: float) -> np.ndarray:
        """Smooth half-space ``y > y0`` (below a level), the whole plane."""
        return np.broadcast_to(self.occupancy(self.y - y0)[:, None], self.out.shape)

    def above(self, y0: float) -> np.ndarray:
        return np.broadcast_to(self.occupancy(y0 - self.y)[:, None], self.out.shape)


def _arch(p: _Plane, zc: float, a: float, b: float, yc: float, half: tuple[float, float],
          value: float) -> None:
    """A U-shaped bar (the mandible's body): a tube of half-sizes ``half`` (across the
    curve, along y) around the front half of the ellipse ``(x/a)² + ((z−zc)/b)² = 1`` at
    height ``yc``."""
    front = p.occupancy(np.asarray(zc - p.z))
    if front <= 0.0:
        return
    box = p.box((zc - b / 2, yc, 0.0), (b / 2 + half[0], half[1], a + half[0]))
    if box is None:
        return
    y, x = p.grid(box)
    rho = np.sqrt((x / a) ** 2 + ((p.z - zc) / b) ** 2)
    grad = np.sqrt((x / a**2) ** 2 + ((p.z - zc) / b**2) ** 2) / np.maximum(rho, 1e-9)
    across = (rho - 1.0) / np.maximum(grad, 1e-9)  # mm from the curve
    q = np.sqrt((across / half[0]) ** 2 + ((y - yc) / half[1]) ** 2)
    d = (1.0 - q) * min(half)
    p.put((box, p.occupancy(d) * front), value)


def _teeth(p: _Plane, zc: float, a: float, b: float, yc: float, count: int) -> None:
    """A row of ``count`` teeth along the front of the arch ``(x/a)² + ((z−zc)/b)² = 1``."""
    for i in range(count):
        theta = math.radians(-72.0 + 144.0 * i / (count - 1))
        c = (zc - b * math.cos(theta), yc, a * math.sin(theta))
        p.put(p.ellipsoid(c, (4.0, 5.5, 3.6)), TOOTH)


def head_plane(k: int, shape: tuple[int, int, int]) -> np.ndarray:
    """Plane ``k`` of the head phantom of ``shape`` (Z, Y, X) filling a 200 mm cube, in
    HU (int16)."""
    nz, ny, nx = shape
    sz, sy, sx = EXTENT / nz, EXTENT / ny, EXTENT / nx
    z = (k + 0.5) * sz - EXTENT / 2
    y = (np.arange(ny) + 0.5) * sy - EXTENT / 2
    x = (np.arange(nx) + 0.5) * sx - EXTENT / 2
    p = _Plane(z, y, x, max(2.0, 2.0 * max(sz, sy, sx)))
    # skin and soft tissue: cranium, face, neck, nose
    for c, r in (((5.0, -22.0, 0.0), (92.0, 70.0, 74.0)),
                 ((-15.0, 30.0, 0.0), (72.0, 50.0, 54.0)),
                 ((15.0, 400.0, 0.0), (48.0, 360.0, 46.0)),  # the neck: nearly a cylinder
                 ((-84.0, 18.0, 0.0), (14.0, 22.0, 10.0))):
        p.put(p.ellipsoid(c, r), SOFT)
    # skull: one 7 mm shell over cranium and face (their smooth union, 1 − (1 − a)(1 − b)),
    # open below the upper jaw at the front; brain and soft tissue inside
    cranium = ((5.0, -22.0, 0.0), (86.0, 64.0, 68.0))
    face = ((-18.0, 22.0, 0.0), (62.0, 40.0, 46.0))
    outer = 1.0 - (1.0 - p.field(*cranium)) * (1.0 - p.field(*face))
    inner = 1.0 - ((1.0 - p.field(cranium[0], tuple(v - 7.0 for v in cranium[1])))
                   * (1.0 - p.field(face[0], tuple(v - 7.0 for v in face[1]))))
    everywhere = (slice(None), slice(None))
    p.put((everywhere, outer), SKULL)
    p.put((everywhere, inner), BRAIN)
    p.put((everywhere, outer), SOFT, p.below(38.0) * p.occupancy(np.asarray(-25.0 - z)))
    for side in (-1.0, 1.0):
        p.put(p.ellipsoid((-62.0, -5.0, 31.0 * side), (20.0, 16.0, 16.0)), FAT)  # orbit
        p.put(p.ellipsoid((-66.0, -5.0, 31.0 * side), (11.0, 11.0, 11.0)), EYE)
        p.put(p.ellipsoid((-48.0, 22.0, 22.0 * side), (14.0, 12.0, 12.0)), AIR)  # sinus
    p.put(p.ellipsoid((-66.0, 14.0, 0.0), (18.0, 15.0, 7.0)), AIR)  # nasal cavity
    # mandible (body and rami), teeth
    _arch(p, -20.0, 44.0, 58.0, 62.0, (5.0, 9.0), MANDIBLE)
    for side in (-1.0, 1.0):
        p.put(p.ellipsoid((-15.0, 42.0, 43.0 * side), (10.0, 24.0, 5.0)), MANDIBLE)
    _teeth(p, -20.0, 38.0, 52.0, 39.0, 14)
    _teeth(p, -20.0, 38.0, 52.0, 49.5, 14)
    # cervical spine: vertebral bodies and discs, a smooth density along y
    discs = 0.7 + 0.3 * np.cos(2.0 * np.pi * (p.y - 60.0) / 18.0)
    p.put(p.ellipsoid((20.0, 90.0, 0.0), (12.0, 40.0, 16.0)), VERTEBRA,
          p.below(60.0) * discs[:, None])
    return np.rint(p.out).astype(np.int16)


class HeadPhantom(PlaneSource):
    """The analytic CT head (:func:`head_plane`) as a plane source of any shape, in HU."""

    units = "HU"

    def __init__(self, shape: tuple[int, int, int] = (128, 128, 128)) -> None:
        self.shape = tuple(int(n) for n in shape)  # type: ignore[assignment]
        if len(self.shape) != 3 or min(self.shape) < 2:
            raise ValueError("a phantom needs three extents of at least 2")
        self.dtype = np.dtype(np.int16)
        self.geometry = Geometry(spacing=tuple(EXTENT / n for n in self.shape),  # type: ignore[arg-type]
                                 axes=ANTERIOR_AXES)
        self.modality = "CT"
        self.provenance = Provenance(format="phantom", params={
            "kind": "analytic CT head, HU", "shape": list(self.shape),
            "spacing": list(self.geometry.spacing)})
        self.description = f"analytic CT head phantom (HU) {self.shape}"

    def read_plane(self, k: int) -> np.ndarray:
        return head_plane(k, self.shape)
