"""Label tables: classification of a label volume (a segmentation) by label, not value.

A label volume's values are tissue labels, not intensities: breakpoints between them
mean nothing. A label table gives each label an opacity and a colour; labels it does
not list get its ``default``. In TOML (a file, or the ``labels`` key of ``[classify]``)::

    [labels]
    default = { opacity = 0.0 }                            # labels not listed (optional)
    17 = { name = "bone", opacity = 1.0, colour = [0.93, 0.89, 0.80] }
    21 = { name = "skin", opacity = 0.15, colour = [0.90, 0.65, 0.55] }

The per-voxel mapping is a lookup (:func:`label_lookup`): voxel value ``v`` takes the
entry whose label equals ``v`` exactly, else the default. :class:`LabelTable` can stand
where classification takes a transfer function (it maps values to ``alpha_tf``, and
records itself the same way), and gives the shader its colours as tissue thresholds
(:meth:`LabelTable.tissue_colours`) that select exactly one label's colour for each
integer label.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from holostream.errors import ParameterError

RGB = tuple[float, float, float]
WHITE: RGB = (1.0, 1.0, 1.0)


def label_lookup(values: np.ndarray, labels: np.ndarray, table: np.ndarray,
                 default: np.ndarray | float) -> np.ndarray:
    """``table[i]`` where ``values == labels[i]``, else ``default``, per voxel.

    ``labels`` is increasing; ``table`` has ``len(labels)`` rows (scalars or vectors);
    the result has ``values.shape + table.shape[1:]``."""
    v = np.asarray(values)
    if labels.size == 0:
        return np.broadcast_to(np.asarray(default, table.dtype),
                               v.shape + table.shape[1:]).copy()
    idx = np.clip(np.searchsorted(labels, v), 0, labels.size - 1)
    hit = labels[idx] == v
    out = table[idx]
    fill = np.asarray(default, table.dtype)
    if table.ndim > 1:
        hit = hit[..., None]
    return np.where(hit, out, fill).astype(table.dtype, copy=False)


@dataclass(frozen=True)
class LabelEntry:
    """One label's look: its opacity in [0, 1], colour (r, g, b in [0, 1]) and name."""

    label: int
    opacity: float
    colour: RGB = WHITE
    name: str = ""


@dataclass(frozen=True)
class LabelTable:
    """Opacity and colour per label (see the module doc)."""

    entries: tuple[LabelEntry, ...]
    default_opacity: float = 0.0
    default_colour: RGB = WHITE
    _arrays: dict[str, np.ndarray] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        if not self.entries:
            raise ParameterError("the label table lists no labels")
        labels = [e.label for e in self.entries]
        if len(set(labels)) != len(labels):
            raise ParameterError(f"the label table lists a label twice: {sorted(labels)}")
        object.__setattr__(self, "entries", tuple(sorted(self.entries, key=lambda e: e.label)))
        self._arrays["labels"] = np.array([e.label for e in self.entries], np.float64)
        self._arrays["opacity"] = np.array([e.opacity for e in self.entries], np.float32)
        self._arrays["colour"] = np.array([e.colour for e in self.entries], np.float32)

    # ------------------------------------------------------------ parsing

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], where: str = "label table") -> LabelTable:
        """From ``{"17": {"opacity": 1, "colour": [r, g, b], "name": ...}, "default":
        {...}}`` (a ``[labels]`` TOML table, or the document holding one)."""
        if "labels" in table and isinstance(table["labels"], Mapping):
            table = table["labels"]
        entries = []
        default_opacity, default_colour = 0.0, WHITE
        for key, spec in table.items():
            if not isinstance(spec, Mapping):
                raise ParameterError(f"{where}: label {key!r} needs a table "
                                     "{{ opacity = ..., colour = [r, g, b] }}")
            unknown = set(spec) - {"opacity", "colour", "color", "name"}
            if unknown:
                raise ParameterError(f"{where}: label {key!r} has unknown keys "
                                     f"{sorted(unknown)} (known: opacity, colour, name)")
            opacity = _opacity(spec.get("opacity", 0.0), f"{where}: label {key!r}")
            colour = _colour(spec.get("colour", spec.get("color", WHITE)),
                             f"{where}: label {key!r}")
            if str(key) == "default":
                default_opacity, default_colour = opacity, colour
                continue
            entries.append(LabelEntry(_label(key, where), opacity, colour,
                                      str(spec.get("name", ""))))
        return cls(tuple(entries), default_opacity, default_colour)

    @classmethod
    def from_toml(cls, path: str | Path) -> LabelTable:
        """From a TOML file holding a ``[labels]`` table."""
        from holostream.config import load_toml

        return cls.from_mapping(load_toml(str(path)), str(path))

    @classmethod
    def from_value(cls, value: Any) -> LabelTable:
        """From a TOML file name or a mapping (the ``labels`` key of ``[classify]``)."""
        if isinstance(value, LabelTable):
            return value
        if isinstance(value, str | Path):
            return cls.from_toml(value)
        if isinstance(value, Mapping):
            if "entries" in value:  # as recorded by to_attrs
                return cls.from_attrs(value)
            return cls.from_mapping(value)
        raise ParameterError(f"a label table is a TOML file or a table, not {value!r}")

    @classmethod
    def from_attrs(cls, d: Mapping[str, Any]) -> LabelTable:
        return cls(tuple(LabelEntry(int(e["label"]), float(e["opacity"]),
                                    tuple(e["colour"]), str(e.get("name", "")))  # type: ignore
                         for e in d["entries"]),
                   float(d.get("default_opacity", 0.0)),
                   tuple(d.get("default_colour", WHITE)))  # type: ignore[arg-type]

    # ------------------------------------------------------------ mapping

    def __call__(self, values: np.ndarray) -> np.ndarray:
        """Opacity per voxel (float32): its label's, else the default."""
        return label_lookup(values, self._arrays["labels"], self._arrays["opacity"],
                            np.float32(self.default_opacity))

    def colours(self, values: np.ndarray) -> np.ndarray:
        """Colour per voxel, ``values.shape + (3,)`` float32."""
        return label_lookup(values, self._arrays["labels"], self._arrays["colour"],
                            np.asarray(self.default_colour, np.float32))

    def tissue_colours(self) -> tuple[tuple[float, RGB], ...]:
        """The colours as the shader's tissue thresholds (each colour from its value up
        to the next; see :meth:`~holostream.raycast.shading.Shading.tissue_index`): a
        label's colour on ``[label - 0.5, label + 0.5)``, the default's elsewhere."""
        out: list[tuple[float, RGB]] = [(self.entries[0].label - 1.5, self.default_colour)]
        for e in self.entries:
            lo, hi = e.label - 0.5, e.label + 0.5
            if out[-1][0] == lo:  # the label just below ends here: adjacent labels
                out[-1] = (lo, e.colour)
            else:
                out.append((lo, e.colour))
            out.append((hi, self.default_colour))
        return tuple(out)

    # ------------------------------------------------------------ as a transfer function

    @property
    def colors(self) -> tuple[tuple[float, float, RGB], ...]:
        """Colour per label range ``(label - 0.5, label + 0.5, rgb)``."""
        return tuple((e.label - 0.5, e.label + 0.5, e.colour) for e in self.entries)

    def to_attrs(self) -> dict[str, Any]:
        return {"kind": "labels",
                "entries": [{"label": e.label, "opacity": e.opacity, "colour": list(e.colour),
                             "name": e.name} for e in self.entries],
                "default_opacity": self.default_opacity,
                "default_colour": list(self.default_colour),
                "colors": [[lo, hi, list(rgb)] for lo, hi, rgb in self.colors]}

    def text(self) -> str:
        shown = ",".join(f"{e.label}:{e.opacity:g}" for e in self.entries)
        return f"labels {shown} (others {self.default_opacity:g})"


def _label(key: Any, where: str) -> int:
    try:
        f = float(str(key))
    except ValueError:
        f = math.nan
    if not (math.isfinite(f) and f.is_integer()):
        raise ParameterError(f"{where}: {key!r} is not a whole-number label (or 'default')")
    return int(f)


def _opacity(value: Any, where: str) -> float:
    try:
        a = float(value)
    except (TypeError, ValueError):
        a = math.nan
    if not 0.0 <= a <= 1.0:
        raise ParameterError(f"{where}: opacity {value!r} is not a number in [0, 1]")
    return a


def _colour(value: Any, where: str) -> RGB:
    try:
        c = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        c = ()
    if len(c) != 3 or not all(0.0 <= v <= 1.0 for v in c):
        raise ParameterError(f"{where}: colour {value!r} is not [r, g, b] in [0, 1]")
    return c  # type: ignore[return-value]


def label_shading(shading: Any, opacity_attrs: Mapping[str, Any]) -> Any:
    """``shading`` with the colours of the label table the opacity was classified with,
    when it sets no tissue colours of its own (a label volume then shows each label in
    its table's colour); otherwise ``shading`` unchanged.

    ``shading`` is a :class:`~holostream.raycast.shading.Shading`; ``opacity_attrs`` the
    attributes of a store's ``opacity`` array (its ``params.tf`` records the table)."""
    import dataclasses

    tf = (opacity_attrs.get("params") or {}).get("tf")
    if shading.tissue_colours is not None or not isinstance(tf, Mapping) \
            or tf.get("kind") != "labels":
        return shading
    table = LabelTable.from_attrs(tf)
    return dataclasses.replace(shading, tissue_colours=table.tissue_colours())
