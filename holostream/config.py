"""One parameter format across stages: TOML files with a table per stage.

``[ingest]``, ``[gradient]``, ``[classify]``, ``[render]`` (with ``[render.printer]``
and ``[render.shading]``). Presets are such files shipped in ``holostream/presets``;
a user's ``--config`` file is laid over the preset, and command-line flags over both.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from holostream.errors import ParameterError

PRESET_NAMES = ("ct-bone", "mri-opaque-heart", "mri-transparent-heart")


def load_toml(path: str | Path, what: str = "config") -> dict[str, Any]:
    """Read a TOML parameter file; one-line errors naming the file."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise ParameterError(f"cannot read {what}: {exc.strerror}", path) from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"malformed TOML: {exc}", path) from None


def preset(name: str) -> dict[str, Any]:
    """The parameter document of a shipped preset."""
    if name not in PRESET_NAMES:
        raise ParameterError(f"unknown preset {name!r}; known: {', '.join(PRESET_NAMES)}")
    text = resources.files("holostream.presets").joinpath(f"{name}.toml").read_text()
    return tomllib.loads(text)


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
    table = doc.get(name, {})
    if not isinstance(table, dict):
        raise ParameterError(f"[{name}] must be a table", where)
    return dict(table)


def stage_params(stage: str, preset_name: str | None = None, config: str | None = None
                 ) -> dict[str, Any]:
    """The ``[stage]`` table of preset ⊕ config file."""
    doc: dict[str, Any] = preset(preset_name) if preset_name else {}
    if config:
        doc = merge(doc, load_toml(config))
    return section(doc, stage, config)


def matching_preset(shading: Any, opacity_attrs: Any) -> str | None:
    """The shipped preset whose look a render has: its ``[classify] tf`` (as the opacity
    array's attributes record it) and its ``[render.shading]``.

    Names what the frames show however the parameters were given (``--preset``, a copy of
    the file, or the defaults); ``None`` when either differs from every preset. The
    printer geometry and sampling are not part of a preset's look (``--views`` keeps it).
    """
    from holostream.raycast.derive import ClassifyParams
    from holostream.raycast.render import RenderParams

    used = dict(opacity_attrs.get("params") or {}).get("tf")
    for name in PRESET_NAMES:
        doc = preset(name)
        tf = ClassifyParams.from_dict(section(doc, "classify")).tf.to_attrs()
        if tf == used and RenderParams.from_dict(section(doc, "render")).shading == shading:
            return name
    return None
