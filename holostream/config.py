"""TOML parameter documents: reading, the shipped presets, merging, and the one check
for unknown keys.

A document has a table per stage: ``[ingest]``, ``[gradient]``, ``[classify]``,
``[render]`` (with ``[render.printer]`` and ``[render.shading]``). Presets are such files
shipped in ``holostream/presets`` (the only place a preset is written down); a user's
``--config`` file is laid over the preset, and command-line flags over both
(:func:`holostream.params.resolve`). Light to import: no numpy, no stage modules.
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterable, Mapping
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

from holostream.errors import ParameterError


def _preset_names() -> tuple[str, ...]:
    folder = resources.files("holostream.presets")
    return tuple(sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml")))


#: the shipped presets: the names of ``holostream/presets/*.toml``
PRESET_NAMES: tuple[str, ...] = _preset_names()


def load_toml(path: str | Path, what: str = "config") -> dict[str, Any]:
    """Read a TOML parameter file; one-line errors naming the file."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise ParameterError(f"cannot read {what}: {exc.strerror}", path) from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"malformed TOML: {exc}", path) from None


@cache
def _preset_text(name: str) -> str:
    return resources.files("holostream.presets").joinpath(f"{name}.toml").read_text()


def preset(name: str) -> dict[str, Any]:
    """The parameter document of a shipped preset (a fresh copy each call)."""
    if name not in PRESET_NAMES:
        raise ParameterError(f"unknown preset {name!r}; known: {', '.join(PRESET_NAMES)}")
    return tomllib.loads(_preset_text(name))


def preset_units(name: str) -> str | None:
    """A shipped preset's ``[classify] units`` (``None``: raw values or percentiles)."""
    return preset(name).get("classify", {}).get("units")


def preset_is_percentile(name: str) -> bool:
    """Whether a shipped preset's breakpoints are percentiles of the store's histogram
    (``"p60:0,p90:1"``)."""
    tf = preset(name).get("classify", {}).get("tf")
    return isinstance(tf, str) and tf.strip().lower().startswith("p")


def fitting_presets(units: str | None) -> list[str]:
    """The shipped presets that fit a store with values in ``units``: those written in
    the same units (the CT presets for HU), the percentile presets (any store), and for
    raw values (``None``) the presets in raw values (the thesis's)."""
    return [name for name in PRESET_NAMES
            if preset_is_percentile(name) or preset_units(name) == units]


def preset_table(name: str, path: str) -> Any:
    """One table or value of a preset by dotted ``path`` (``"render.shading"``), refusing
    a preset that does not define it."""
    value: Any = preset(name)
    for part in path.split("."):
        if not isinstance(value, dict) or part not in value:
            raise ParameterError(f"preset {name!r} has no {path}")
        value = value[part]
    return value


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` laid on ``base``, tables merged key by key."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def section(doc: dict[str, Any], name: str, where: str | Path | None = None) -> dict[str, Any]:
    """The ``[name]`` table of ``doc`` (empty if absent)."""
    table = doc.get(name, {})
    if not isinstance(table, dict):
        raise ParameterError(f"[{name}] must be a table", where)
    return dict(table)


def document(preset_name: str | None = None, config: str | Path | None = None
             ) -> dict[str, Any]:
    """Preset ⊕ config file (either may be absent)."""
    doc: dict[str, Any] = preset(preset_name) if preset_name else {}
    if config:
        doc = merge(doc, load_toml(config))
    return doc


def check_keys(values: Any, known: Iterable[str], table: str, *,
               fold_case: bool = False) -> dict[str, Any]:
    """``values`` as a dict, refusing anything but a table of ``known`` keys (the one
    unknown-key check of every parameter table); ``fold_case`` lower-cases keys first."""
    if not isinstance(values, Mapping):
        raise ParameterError(f"[{table}] must be a table, not {values!r}")
    d = {str(k).lower(): v for k, v in values.items()} if fold_case else dict(values)
    names = set(known)
    unknown = sorted(set(d) - names)
    if unknown:
        raise ParameterError(f"[{table}] has unknown key(s): {', '.join(unknown)} "
                             f"(known: {', '.join(sorted(names))})")
    return d
