"""holostream: medical scans to holographic stereogram view sequences, out of core.

The public API is :mod:`holostream.api`, re-exported here: one function per stage
(:func:`ingest`, :func:`gradient`, :func:`classify`, :func:`render`, :func:`export`,
:func:`composite`, :func:`view`, :func:`plan`, :func:`expose`) and the parameter
objects they take (:mod:`holostream.params`). It is imported on first use
(``holostream.render``), so ``import holostream.memstat`` stays light.
"""

import importlib
from typing import Any

__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    if name.startswith("__"):
        raise AttributeError(name)
    api = importlib.import_module("holostream.api")
    if name in api.__all__:
        return getattr(api, name)
    raise AttributeError(f"module 'holostream' has no attribute {name!r}")


def __dir__() -> list[str]:
    api = importlib.import_module("holostream.api")
    return sorted([*globals(), *api.__all__])
