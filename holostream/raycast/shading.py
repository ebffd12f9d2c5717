"""Shading parameters: Phong illumination of voxels (SPEC §4) and the thesis's presets.

The colour of a voxel seen from a view whose unit vector toward the eye is ``V``:

    I = I_A·K_A + f_dc · Σ_l c_l · (K_D·max(0, N·L_l) + K_S·max(0, R_l·V)^n)

``N`` is the normalised gradient, flipped to face the eye when ``N·V < 0`` (two-sided);
where ``|∇d| < GRADIENT_EPSILON`` only the ambient term remains. ``R_l = 2(N·L_l)N − L_l``.
``L_l`` points from the voxel toward light ``l``:

- ``directional``: ``vector`` is the direction toward the light, in ``(x, y, z)``;
- ``point``: ``vector`` is the light's position in mm relative to the volume centre
  ``((X − 1)·sx/2, (Y − 1)·sy/2, (Z − 1)·sz/2)``, negative ``z`` toward the viewer;
- ``headlight``: a light at the eye, ``L = V`` for each view (the thesis's CT light).

Depth cueing (SPEC's ``1/(d_eye + K)``, off unless ``depth_cue_k`` is set) is normalised
to be 1 at the image plane's centre seen from the centre view:
``f_dc = (D + K) / (d_eye + K)``, with ``d_eye`` the distance from the eye along the ray
(see :mod:`holostream.raycast.camera`) and ``D`` the viewing distance; without it
``f_dc = 1``. The normalisation only rescales the lights, which keeps the thesis's light
colours meaningful (unnormalised, a 500 mm viewing distance would dim them 500-fold).

Tissue colours, when given, are a piecewise-constant colour per data-value range: a
sorted list of ``(value, rgb)``; a voxel with data value ``d`` takes the colour of the
last entry whose value is ``≤ d`` (values below the first entry take the first colour).
The whole of ``I`` is multiplied by it. Without tissue colours the lights alone colour.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from holostream.config import check_keys, preset_table
from holostream.errors import ParameterError

GRADIENT_EPSILON = 1e-6
"""Gradient magnitude (value per mm) below which a voxel gets ambient light only."""

LIGHT_KINDS = ("directional", "point", "headlight")

RGB = tuple[float, float, float]


# --------------------------------------------------------------------------- voxel shading
# Plain numba functions, inlined into the sweep kernel (holostream.raycast.kernel), which
# keeps, per voxel, the view-independent terms in three arrays indexed ``[..., s, col]``
# (``s`` a plane slot, ``col`` a column) and evaluates the view-dependent rest per view.
# numba's cache does not notice edits here (its documented limit: changes to symbols
# defined in another file do not invalidate a cached function): after changing these
# functions, clear holostream/raycast/__pycache__ (or touch kernel.py).


class PhongCoefficients(NamedTuple):
    """The scalar coefficients of :class:`PackedShading`, for :func:`phong_colour` (a
    record without arrays: one of arrays passed to an inlined numba function in a loop
    costs reference-count updates of each array)."""

    k_d: float
    """Diffuse coefficient ``K_D``."""
    k_s: float
    """Specular coefficient ``K_S``."""
    n: float
    """Specular exponent ``n``."""
    n_int: int
    """``n`` when it is a whole number ≤ 1024 (power by squaring), else −1."""
    has_head: bool
    """Whether there is a headlight."""
    head: tuple[float, float, float]
    """Summed RGB colour of the headlights."""


class PackedShading(NamedTuple):
    """A :class:`Shading` flattened for the sweep kernel (built by the kernel's wrapper).

    Lights other than headlights are listed in ``kind``, ``rgb``, ``vector``: kind 0 is a
    directional light whose ``vector`` is the unit vector toward it; kind 1 a point light
    whose ``vector`` is its position in volume millimetres (origin at voxel (0, 0, 0)).
    Headlights (``L = V``) are summed into ``head``.
    """

    ambient: np.ndarray
    """``I_A·K_A`` per channel, (3,) float64."""
    head: np.ndarray
    """Summed RGB colour of the headlights, (3,) float64."""
    kind: np.ndarray
    """(L,) int64: 0 directional, 1 point."""
    rgb: np.ndarray
    """(L, 3) float64 light colours ``c_l``."""
    vector: np.ndarray
    """(L, 3) float64: unit direction toward the light, or the light's position in mm."""
    k_d: float
    """Diffuse coefficient ``K_D``."""
    k_s: float
    """Specular coefficient ``K_S``."""
    n: float
    """Specular exponent ``n``."""
    n_int: int
    """``n`` when it is a whole number ≤ 1024 (power by squaring), else −1."""
    has_head: bool
    """Whether there is a headlight."""
    depth_cue: bool
    """Whether depth cueing is on."""
    cue_scale: float
    """``D + K`` (viewing distance plus the depth-cue constant), mm."""
    cue_k: float
    """The depth-cue constant ``K``, mm (0 when depth cueing is off)."""


@njit(cache=True, inline="always")
def specular_power(x: float, n: float, n_int: int) -> float:
    """``x**n`` for ``x ≥ 0``, by repeated squaring when ``n`` is a whole number.

    Parameters
    ----------
    x : float
        The base, ``max(0, R·V)`` (dimensionless, in [0, 1]).
    n : float
        The specular exponent (Phong 1975's shininess).
    n_int : int
        ``n`` as an integer when it is a whole number, else −1 (then ``x**n``).

    Returns
    -------
    float
        ``x**n``; ``0**0`` is 1. For whole ``n`` the product of squarings can differ from
        ``pow`` in the last bit, so the kernel and its tests use this one function.

    Examples
    --------
    >>> specular_power(0.5, 3.0, 3)
    0.125
    """
    if n_int < 0:
        return x**n
    result = 1.0
    base = x
    e = n_int
    while e > 0:
        if e & 1:
            result *= base
        base *= base
        e >>= 1
    return result


@njit(cache=True, inline="always")
def light_direction(kind: int, lx: float, ly: float, lz: float, px: float, py: float,
                    pz: float) -> tuple[float, float, float]:
    """The unit vector ``L`` from the voxel at ``(px, py, pz)`` mm toward a light.

    ``kind`` and ``(lx, ly, lz)`` are one row of :class:`PackedShading`'s ``kind`` and
    ``vector``: a directional light's vector is returned as it is (already unit length);
    for a point light at ``p_l``, ``L = (p_l − p) / |p_l − p|`` (``p_l − p`` where that is
    0). Scalars only: see :class:`PhongCoefficients` on arrays in inlined functions.
    """
    if kind != 0:  # a point light
        lx -= px
        ly -= py
        lz -= pz
        ll = math.sqrt(lx * lx + ly * ly + lz * lz)
        if ll > 0.0:
            lx, ly, lz = lx / ll, ly / ll, lz / ll
    return lx, ly, lz


@njit(cache=True, inline="always")
def unit_normal(gx: float, gy: float, gz: float) -> tuple[bool, float, float, float]:
    """The surface normal ``N = ∇d / |∇d|`` of a voxel (thesis §3.2, after Levoy 1988).

    ``(gx, gy, gz)`` is the gradient in value per mm. Returns ``(True, nx, ny, nz)``, or
    ``(False, 0, 0, 0)`` where ``|∇d| < GRADIENT_EPSILON`` (or is NaN): such a voxel is
    not a surface and gets the ambient term alone.

    Examples
    --------
    >>> unit_normal(0.0, 3.0, 4.0)
    (True, 0.0, 0.6, 0.8)
    """
    mag = math.sqrt(gx * gx + gy * gy + gz * gz)
    if mag >= GRADIENT_EPSILON:
        return True, gx / mag, gy / mag, gz / mag
    return False, 0.0, 0.0, 0.0


@njit(cache=True, inline="always")
def phong_terms(nx: float, ny: float, nz: float, px: float, py: float, pz: float,
                kind: np.ndarray, rgb: np.ndarray, vector: np.ndarray, k_d: float,
                normal: np.ndarray, diffuse: np.ndarray, reflect: np.ndarray, s: int,
                col: int) -> None:
    """The view-independent Phong terms of one voxel, shared by every view.

    With the unit normal ``N`` (:func:`unit_normal`) and, per light ``l``, ``L_l`` from
    :func:`light_direction`, this stores

    - ``normal[s, col] = N``;
    - ``diffuse[0, s, col] = Σ_l c_l·K_D·max(0, N·L_l)`` (the normal as is) and
      ``diffuse[1, s, col] = Σ_l c_l·K_D·max(0, −N·L_l)`` (the normal flipped, for the
      two-sided lighting of :func:`phong_colour`);
    - ``reflect[s, col, l] = R_l = 2(N·L_l)N − L_l``, the mirror direction of ``L_l``.

    Parameters
    ----------
    nx, ny, nz : float
        The unit normal ``N``.
    px, py, pz : float
        The voxel's position in mm (``(col·sx, row·sy, plane·sz)``), for point lights.
    kind, rgb, vector : ndarray
        The lights, as in :class:`PackedShading`.
    k_d : float
        The diffuse coefficient ``K_D``.
    normal, diffuse, reflect : ndarray
        float64 outputs, shapes ``(S, X, 3)``, ``(2, S, X, 3)``, ``(S, X, L, 3)``.
    s, col : int
        The slot and column written.
    """
    normal[s, col, 0] = nx
    normal[s, col, 1] = ny
    normal[s, col, 2] = nz
    for ch in range(3):
        diffuse[0, s, col, ch] = 0.0
        diffuse[1, s, col, ch] = 0.0
    for li in range(kind.shape[0]):
        lx, ly, lz = light_direction(kind[li], vector[li, 0], vector[li, 1], vector[li, 2],
                                     px, py, pz)
        nl = nx * lx + ny * ly + nz * lz
        reflect[s, col, li, 0] = 2.0 * nl * nx - lx
        reflect[s, col, li, 1] = 2.0 * nl * ny - ly
        reflect[s, col, li, 2] = 2.0 * nl * nz - lz
        for ch in range(3):
            if nl > 0.0:
                diffuse[0, s, col, ch] += rgb[li, ch] * k_d * nl
            elif nl < 0.0:
                diffuse[1, s, col, ch] -= rgb[li, ch] * k_d * nl


@njit(cache=True, inline="always")
def phong_colour(normal: np.ndarray, diffuse: np.ndarray, reflect: np.ndarray, s: int,
                 col: int, vx: float, vy: float, vz: float, rgb: np.ndarray,
                 phong: PhongCoefficients) -> tuple[float, float, float]:
    """The lit part of a voxel's Phong colour for one view, before depth cueing.

    From the terms of :func:`phong_terms`, the unit vector ``V = (vx, vy, vz)`` toward the
    eye, the light colours ``rgb`` (L, 3) and the coefficients ``phong`` (with the summed
    headlight colour ``c_head``),

    ``I_lit = Σ_l c_l·(K_D·max(0, N'·L_l) + K_S·max(0, R_l·V)^n)``
    ``      + c_head·(K_D·|N·V| + K_S·max(0, 2(N·V)² − 1)^n)``

    with ``N' = N`` where ``N·V ≥ 0`` and ``−N`` otherwise (two-sided lighting, SPEC §4),
    and a headlight's ``L = V``, whose reflection gives ``R·V = 2(N·V)² − 1``. Phong's
    model (B. T. Phong, "Illumination for computer generated pictures", CACM 18(6),
    1975) as the thesis applies it per voxel (§3.5), after Levoy 1988 (whose shading
    formula writes the specular term with a half-way vector ``H``; the thesis, and
    this code, use ``R·V``).

    ``R_l·V`` does not change with the flip, so the specular term is the same on both
    sides. Returns the RGB triple (float64, light-colour units); the caller adds the
    ambient term ``I_A·K_A`` after the depth cue (:func:`depth_cue`).
    """
    nv = normal[s, col, 0] * vx + normal[s, col, 1] * vy + normal[s, col, 2] * vz
    side = 1 if nv < 0.0 else 0  # two-sided: N faces the eye
    d0 = diffuse[side, s, col, 0]
    d1 = diffuse[side, s, col, 1]
    d2 = diffuse[side, s, col, 2]
    spec_at_zero = phong.n == 0.0  # max(0, R·V)^0 = 1 even where R·V ≤ 0
    for li in range(rgb.shape[0]):
        rv = (reflect[s, col, li, 0] * vx + reflect[s, col, li, 1] * vy
              + reflect[s, col, li, 2] * vz)
        if rv > 0.0 or spec_at_zero:
            sp = phong.k_s * specular_power(max(rv, 0.0), phong.n, phong.n_int)
            d0 += rgb[li, 0] * sp
            d1 += rgb[li, 1] * sp
            d2 += rgb[li, 2] * sp
    if phong.has_head:  # L = V
        rv = 2.0 * nv * nv - 1.0
        sp = phong.k_d * abs(nv)
        if rv > 0.0 or spec_at_zero:
            sp += phong.k_s * specular_power(max(rv, 0.0), phong.n, phong.n_int)
        d0 += phong.head[0] * sp
        d1 += phong.head[1] * sp
        d2 += phong.head[2] * sp
    return d0, d1, d2


@njit(cache=True, inline="always")
def depth_cue(d_eye: float, cue_scale: float, cue_k: float) -> float:
    """The depth-cue factor ``f_dc = (D + K) / (d_eye + K)`` (see the module docstring).

    ``d_eye`` is the voxel's distance from the eye along the view's rays, mm; ``D`` the
    viewing distance and ``K = cue_k`` the depth-cue constant, ``cue_scale = D + K``
    (SPEC §4's ``1/(d_eye + K)``,
    normalised to 1 at ``d_eye = D``). The kernel checks beforehand that
    ``d_eye + K > 0`` over the whole volume.

    Examples
    --------
    With ``D = 500`` and ``K = 0``, a voxel 550 mm from the eye gets 500/550 ≈ 0.909.
    """
    return cue_scale / (d_eye + cue_k)


def _number(name: str, value: Any, minimum: float | None = 0.0) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number, not {value!r}") from None
    if not math.isfinite(number) or (minimum is not None and number < minimum):
        bound = "" if minimum is None else f" ≥ {minimum:g}"
        raise ParameterError(f"{name} must be a finite number{bound}, not {value!r}")
    return number


def _triple(name: str, value: Any, minimum: float | None = 0.0) -> RGB:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise ParameterError(f"{name} must be three numbers, not {value!r}")
    if len(value) != 3:
        raise ParameterError(f"{name} must be three numbers, not {value!r}")
    return tuple(_number(f"{name}[{i}]", v, minimum) for i, v in enumerate(value))  # type: ignore[return-value]


@dataclass(frozen=True)
class Material:
    """Phong coefficients: ambient ``k_a``, diffuse ``k_d``, specular ``k_s``, exponent ``n``."""

    k_a: float = 0.0025
    k_d: float = 0.15
    k_s: float = 0.9
    n: float = 20.0

    def __post_init__(self) -> None:
        for name in ("k_a", "k_d", "k_s", "n"):
            object.__setattr__(self, name, _number(f"material {name}", getattr(self, name)))

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> Material:
        """From a TOML table with keys ``k_a, k_d, k_s, n`` (any case)."""
        return cls(**check_keys(values, {"k_a", "k_d", "k_s", "n"}, "material", fold_case=True))


@dataclass(frozen=True)
class Light:
    """A light: ``kind`` in :data:`LIGHT_KINDS`, RGB ``colour``, ``vector`` (see module doc)."""

    kind: str = "headlight"
    colour: RGB = (1.0, 1.0, 1.0)
    vector: RGB | None = None

    def __post_init__(self) -> None:
        if self.kind not in LIGHT_KINDS:
            raise ParameterError(f"light kind must be one of {LIGHT_KINDS}, not {self.kind!r}")
        object.__setattr__(self, "colour", _triple("light colour", self.colour))
        if self.kind == "headlight":
            if self.vector is not None:
                raise ParameterError("a headlight sits at the eye and takes no vector")
            return
        if self.vector is None:
            raise ParameterError(f"a {self.kind} light needs a vector (x, y, z)")
        vector = _triple(f"{self.kind} light vector", self.vector, minimum=None)
        if self.kind == "directional" and not any(vector):
            raise ParameterError("a directional light's direction must not be zero")
        object.__setattr__(self, "vector", vector)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> Light:
        """From a TOML table: ``kind``, ``colour`` (or ``color``), and ``vector`` (or
        ``position`` for a point light, ``direction`` for a directional one)."""
        d = check_keys(values, {"kind", "colour", "color", "vector", "position", "direction"},
                       "light", fold_case=True)
        colour = d.pop("colour", d.pop("color", (1.0, 1.0, 1.0)))
        vectors = [d.pop(k) for k in ("vector", "position", "direction") if k in d]
        if len(vectors) > 1:
            raise ParameterError("give a light one of vector, position or direction")
        return cls(kind=d.get("kind", "headlight"), colour=colour,
                   vector=vectors[0] if vectors else None)


@dataclass(frozen=True)
class Shading:
    """Everything that colours a voxel: material, lights, ambient ``I_A``, depth cue, tissues.

    ``background`` is not used by the sweep (frames hold premultiplied colour and
    coverage); it is recorded for compositing: pixel = ``C + (1 − A)·background``.
    """

    material: Material = field(default_factory=Material)
    lights: tuple[Light, ...] = (Light(),)
    ambient: RGB = (1.0, 1.0, 1.0)
    depth_cue_k: float | None = None
    background: RGB = (0.0, 0.0, 0.0)
    tissue_colours: tuple[tuple[float, RGB], ...] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.material, Material):
            raise ParameterError(f"material must be a Material, not {self.material!r}")
        lights = tuple(self.lights)
        if not all(isinstance(light, Light) for light in lights):
            raise ParameterError("lights must be Light objects")
        object.__setattr__(self, "lights", lights)
        object.__setattr__(self, "ambient", _triple("ambient", self.ambient))
        object.__setattr__(self, "background", _triple("background", self.background))
        if self.depth_cue_k is not None:
            object.__setattr__(self, "depth_cue_k", _number("depth_cue_k", self.depth_cue_k))
        if self.tissue_colours is not None:
            object.__setattr__(self, "tissue_colours", _tissues(self.tissue_colours))

    @classmethod
    def preset(cls, name: str) -> Shading:
        """The ``[render.shading]`` table of a shipped preset (``holostream/presets``)."""
        return cls.from_dict(preset_table(name, "render.shading"))

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> Shading:
        """From a TOML table. ``preset = "thesis-skull"`` starts from a preset; other keys
        (``material``, ``lights``, ``ambient``, ``depth_cue_k``, ``background``,
        ``tissue_colours`` as ``[{value, colour}]`` or ``[[value, [r, g, b]]]``) override."""
        allowed = {"preset", "material", "lights", "ambient", "depth_cue_k", "background",
                   "tissue_colours", "tissue_colors"}
        d = check_keys(values, allowed, "shading", fold_case=True)
        base = cls.preset(d.pop("preset")) if "preset" in d else cls()
        changes: dict[str, Any] = {}
        if "material" in d:
            changes["material"] = Material.from_dict(d.pop("material"))
        if "lights" in d:
            lights = d.pop("lights")
            if isinstance(lights, Mapping) or not isinstance(lights, Sequence):
                raise ParameterError("lights must be a list of tables")
            changes["lights"] = tuple(Light.from_dict(light) for light in lights)
        if "tissue_colors" in d:
            d.setdefault("tissue_colours", d.pop("tissue_colors"))
        if "tissue_colours" in d:
            changes["tissue_colours"] = _tissues(d.pop("tissue_colours"))
        changes.update(d)
        return dataclasses.replace(base, **changes)

    def tissue_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Tissue thresholds ``(m,)`` and colours ``(m, 3)`` as float64 (empty if none)."""
        if not self.tissue_colours:
            return np.zeros(0), np.zeros((0, 3))
        values = np.array([v for v, _ in self.tissue_colours], dtype=np.float64)
        colours = np.array([c for _, c in self.tissue_colours], dtype=np.float64)
        return values, colours

    def tissue_index(self, data: np.ndarray) -> np.ndarray:
        """Per-voxel index (int32) into :meth:`tissue_table`'s colours for data values."""
        values, _ = self.tissue_table()
        if values.size == 0:
            raise ParameterError("no tissue colours are set")
        index = np.searchsorted(values, np.asarray(data), side="right") - 1
        return np.clip(index, 0, values.size - 1).astype(np.int32)


def _tissues(entries: Any) -> tuple[tuple[float, RGB], ...]:
    if isinstance(entries, Mapping) or not isinstance(entries, Sequence) or not entries:
        raise ParameterError("tissue_colours must be a non-empty list of (value, colour)")
    out: list[tuple[float, RGB]] = []
    for entry in entries:
        if isinstance(entry, Mapping):
            d = check_keys(entry, {"value", "colour", "color"}, "tissue colour", fold_case=True)
            if "value" not in d or not ({"colour", "color"} & set(d)):
                raise ParameterError("a tissue colour needs a value and a colour")
            value, colour = d["value"], d.get("colour", d.get("color"))
        elif isinstance(entry, Sequence) and len(entry) == 2:
            value, colour = entry
        else:
            raise ParameterError(f"tissue colour must be (value, colour), not {entry!r}")
        out.append((_number("tissue value", value, minimum=None), _triple("tissue colour", colour)))
    values = [v for v, _ in out]
    if any(b <= a for a, b in zip(values, values[1:], strict=False)):
        raise ParameterError(f"tissue colour values must increase strictly, not {values}")
    return tuple(out)
