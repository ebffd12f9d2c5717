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
from typing import Any

import numpy as np

from holostream.config import check_keys, preset_table
from holostream.errors import ParameterError

GRADIENT_EPSILON = 1e-6
"""Gradient magnitude (value per mm) below which a voxel gets ambient light only."""

LIGHT_KINDS = ("directional", "point", "headlight")

RGB = tuple[float, float, float]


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
