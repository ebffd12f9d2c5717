"""OME-Zarr images (OME-NGFF 0.5 on Zarr v3, 0.4 on Zarr v2) as ingest input: which
array is a resolution level, and the geometry its coordinate transformations give.

NGFF keeps an image's ``multiscales`` in the group attributes (0.5: under ``ome``;
0.4: at the top). Level ``L`` is ``datasets[L]`` (highest resolution first); its
physical coordinates are ``x = s * i + t`` per axis, where the dataset's ``scale`` and
``translation`` are applied first and the multiscale's own ones after
(``x = s2 * (s1 * i + t1) + t2``, so ``s = s1 s2``, ``t = s2 t1 + t2``). The last three
axes must be of type ``space`` (z, y, x: plane, row, column); leading time or channel
axes must have length 1. Lengths are converted to mm from the axes' ``unit``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from holostream.errors import InputError
from holostream.store.readers._common import unit_to_mm
from holostream.store.source import Geometry

#: mm per NGFF space unit (the UDUNITS-2 names the 0.5 specification lists)
SPACE_UNITS_MM = {
    "angstrom": 1e-7, "attometer": 1e-15, "centimeter": 10.0, "decimeter": 100.0,
    "exameter": 1e21, "femtometer": 1e-12, "foot": 304.8, "gigameter": 1e12,
    "hectometer": 1e5, "inch": 25.4, "kilometer": 1e6, "megameter": 1e9, "meter": 1e3,
    "micrometer": 1e-3, "mile": 1609344.0, "millimeter": 1.0, "nanometer": 1e-6,
    "parsec": 3.0856775814913673e19, "petameter": 1e18, "picometer": 1e-9,
    "terameter": 1e15, "yard": 914.4, "yoctometer": 1e-21, "yottameter": 1e27,
    "zeptometer": 1e-18, "zettameter": 1e24,
}


@dataclass(frozen=True)
class Level:
    """One resolution level: its array's path and its transform along the z, y, x axes
    (in mm when the axes have units, else in the file's numbers)."""

    path: str
    scale: tuple[float, float, float]
    translation: tuple[float, float, float]


@dataclass(frozen=True)
class OmeImage:
    """The first multiscale image of a group."""

    version: str
    name: str | None
    levels: tuple[Level, ...]
    #: the axes' names and types, in array order (the last three are space axes)
    axes: tuple[tuple[str, str | None], ...]
    #: whether scale and translation are in mm (every space axis had a known unit)
    in_mm: bool

    def level(self, index: int | None, where: str | Path) -> Level:
        """Level ``index`` (``None``: 0), or an error listing the levels there are."""
        i = 0 if index is None else int(index)
        if not 0 <= i < len(self.levels):
            last = len(self.levels) - 1
            raise InputError(f"--level {i}: the OME-Zarr image has levels 0..{last}", where)
        return self.levels[i]


def _unit_mm(unit: Any) -> float | None:
    if unit is None:
        return None
    return SPACE_UNITS_MM.get(str(unit).strip().lower()) or unit_to_mm(str(unit))


def _compose(transforms: list[Any], n: int, scale: list[float], shift: list[float],
             what: str) -> None:
    """Apply ``transforms`` after ``x = scale * i + shift`` (in place)."""
    if not isinstance(transforms, list):
        raise ValueError(f"{what} coordinateTransformations is not a list")
    for tr in transforms:
        kind = tr.get("type") if isinstance(tr, dict) else None
        if kind == "identity":
            continue
        if kind not in ("scale", "translation"):
            raise ValueError(f"{what} has a {kind!r} transformation (NGFF allows scale and "
                             "translation)")
        if "path" in tr and kind not in tr:
            raise ValueError(f"{what} keeps its {kind} in a separate array (not supported)")
        vec = [float(v) for v in tr[kind]]
        if len(vec) != n:
            raise ValueError(f"{what} {kind} has {len(vec)} values for {n} axes")
        for a in range(n):
            if kind == "scale":
                scale[a] *= vec[a]
                shift[a] *= vec[a]
            else:
                shift[a] += vec[a]


def parse_multiscales(attrs: dict[str, Any], where: str | Path) -> OmeImage | None:
    """The OME-Zarr image a group's ``attrs`` describe; None if they hold no
    ``multiscales``; :class:`InputError` if it is malformed or not a 3-D volume."""
    ome = attrs.get("ome")
    if isinstance(ome, dict) and "multiscales" in ome:
        version, ms = str(ome.get("version", "0.5")), ome["multiscales"]
    elif "multiscales" in attrs:
        ms = attrs["multiscales"]
        version = str(ms[0].get("version", "0.4")) if isinstance(ms, list) and ms and \
            isinstance(ms[0], dict) else "0.4"
    else:
        return None
    try:
        if not isinstance(ms, list) or not ms:
            raise ValueError("'multiscales' is not a list of images")
        m = ms[0]
        axes = m.get("axes")
        if not isinstance(axes, list) or not axes:
            raise ValueError("the multiscale has no 'axes'")
        axes = [a if isinstance(a, dict) else {"name": str(a)} for a in axes]
        n = len(axes)
        names = [str(a.get("name", "?")) for a in axes]
        space = [a.get("type", "space" if a.get("name") in ("z", "y", "x") else None)
                 == "space" for a in axes]
        if sum(space) != 3 or not all(space[-3:]):
            raise InputError(f"OME-Zarr image with axes {','.join(names)} is not a 3-D "
                             "volume (holostream needs three space axes z, y, x, last)",
                             where)
        units = [_unit_mm(a.get("unit")) for a in axes[-3:]]
        in_mm = all(u is not None for u in units)
        datasets = m.get("datasets")
        if not isinstance(datasets, list) or not datasets:
            raise ValueError("the multiscale has no 'datasets'")
        levels = []
        for i, ds in enumerate(datasets):
            scale, shift = [1.0] * n, [0.0] * n
            _compose(ds.get("coordinateTransformations", []), n, scale, shift,
                     f"datasets[{i}]")
            _compose(m.get("coordinateTransformations", []), n, scale, shift,
                     "the multiscale's")
            s3, t3 = scale[-3:], shift[-3:]
            if in_mm:
                s3 = [s * u for s, u in zip(s3, units, strict=True)]  # type: ignore[operator]
                t3 = [t * u for t, u in zip(t3, units, strict=True)]  # type: ignore[operator]
            levels.append(Level(str(ds["path"]).strip("/"), tuple(s3),  # type: ignore[arg-type]
                                tuple(t3)))  # type: ignore[arg-type]
    except InputError:
        raise
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        raise InputError(f"malformed OME-Zarr multiscales metadata ({exc})", where) from None
    name = m.get("name")
    kinds = tuple((nm, a.get("type")) for nm, a in zip(names, axes, strict=True))
    return OmeImage(version, name if isinstance(name, str) else None, tuple(levels), kinds,
                    in_mm)


def ome_geometry(ome: OmeImage, level: Level
                 ) -> tuple[tuple[float, float, float] | None, tuple[float, float, float]]:
    """``(spacing, origin)`` in mm of a level of an image without patient orientation:
    spacing ``(sz, sy, sx)`` from the scale, the origin (LPS, index axes as the LPS axes:
    x along columns) from the translation; ``(None, 0)`` without length units."""
    if not ome.in_mm:
        return None, (0.0, 0.0, 0.0)
    tz, ty, tx = level.translation
    return level.scale, (tx, ty, tz)


def at_level(geometry: Geometry, ome: OmeImage, level: Level) -> Geometry:
    """A holostream store's ``geometry`` at another of its levels: spacing from the
    level's scale, origin moved by the level's translation less level 0's, along the
    store's axes (the inverse of :func:`holostream.store.ngff.level_transforms`)."""
    from holostream.store.preprocess.base import frame_axes

    shift = np.subtract(level.translation, ome.levels[0].translation)
    origin = np.asarray(geometry.origin, float) + shift @ frame_axes(geometry)
    return geometry.with_(spacing=level.scale,
                          origin=tuple(float(v) for v in origin))


def open_level(group: Any, ome: OmeImage, index: int | None, where: str,
               ours: dict[str, Any] | None, notes: list[str]) -> tuple[Any, ...]:
    """``(array, kind, spacing, origin, geometry)`` of an OME-Zarr level: spacing and
    origin (LPS, implicit axes) from its transforms; for a holostream store (``ours``,
    its attributes) its geometry at that level (``spacing``/``origin`` then unused)."""
    import zarr

    level = ome.level(index, where)
    try:
        array = group[level.path]
    except KeyError:
        raise InputError(f"OME-Zarr level {level.path!r} is missing", where) from None
    if not isinstance(array, zarr.Array):
        raise InputError(f"OME-Zarr level {level.path!r} is not an array", where)
    if len(array.shape) != len(ome.axes):
        raise InputError(f"OME-Zarr level {level.path!r} has {len(array.shape)} dimensions "
                         f"for {len(ome.axes)} axes", where)
    for (name, kind), n in zip(ome.axes[:-3], array.shape, strict=False):
        if n != 1:
            raise InputError(f"the OME-Zarr image has {n} entries along its {kind or ''} "
                             f"axis {name!r}; holostream reads a single 3-D volume", where)
    notes.append(f"OME-Zarr {ome.version}: read resolution level {index or 0} "
                 f"({level.path!r})")
    spacing, origin = ome_geometry(ome, level)
    if ours is not None:
        try:
            geometry = Geometry.from_attrs(ours)
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"volume store attributes are malformed ({exc})", where) from None
        return array, "OME-Zarr image", None, origin, at_level(geometry, ome, level)
    if not ome.in_mm:
        notes.append("OME-Zarr axes have no length unit: spacing and translation unknown")
    return array, "OME-Zarr image", spacing, origin, None
