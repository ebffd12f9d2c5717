"""Where the gradient and opacity kernels meet the volume store: Dask graphs over the
plane chunks, written straight to the store, cached by key.

``compute_gradient`` writes ``gradient`` (Z, Y, X, 3). ``classify`` writes ``opacity``
(Z, Y, X), ``occupancy`` (Z, Y, 2) and ``plane_max`` (Z,). Opacity needs ``|∇d|``: it is
recomputed from ``data`` through the same kernels (reading 2 bytes a voxel instead of
the stored gradient's 12; see docs/perf-notes.md), so it is identical to the magnitude
of the stored float32 gradient.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import dask
import dask.array as da
import numpy as np
from dask.callbacks import Callback

from holostream.errors import ParameterError, StoreError
from holostream.progress import Progress
from holostream.raycast.gradient import METHODS, box_plane, gradient_plane, magnitude
from holostream.raycast.transfer import (
    TransferFunction,
    gmag_histogram,
    occupancy_rows,
    opacity_plane,
    percentile_from_histogram,
)
from holostream.store.derived import DerivedWriter, derive_key
from holostream.store.volume import VolumeStore, open_volume

log = logging.getLogger("holostream")
OCC_CHUNK = 64


@dataclass(frozen=True)
class GradientParams:
    """How the gradient volume is made (SPEC §2)."""

    method: str = "central"
    smooth: int | None = None
    dtype: str = "float32"

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ParameterError(f"gradient method {self.method!r} is not one of {METHODS}")
        if self.smooth not in (None, 3, 5):
            raise ParameterError(f"gradient smoothing must be 3 or 5 voxels, not {self.smooth}")
        if self.dtype not in ("float32", "float16"):
            raise ParameterError(f"gradient dtype must be float32 or float16, not {self.dtype}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GradientParams:
        return cls(**_known(cls, d, "gradient"))


@dataclass(frozen=True)
class ClassifyParams:
    """How opacities are made from values and gradient magnitudes (SPEC §3)."""

    tf: TransferFunction = field(default_factory=lambda: TransferFunction.parse("ct-bone"))
    #: "auto" (a percentile of |∇d| where α_tf > 0), "off", or g_ref itself
    gradient_scale: str | float = "auto"
    percentile: float = 99.5
    smooth_opacity: int | None = None

    def __post_init__(self) -> None:
        gs = self.gradient_scale
        if isinstance(gs, str) and gs not in ("auto", "off"):
            try:
                object.__setattr__(self, "gradient_scale", float(gs))
            except ValueError:
                raise ParameterError(f"gradient scale must be auto, off or a number, not "
                                     f"{gs!r}") from None
        if isinstance(self.gradient_scale, float) and not self.gradient_scale > 0:
            raise ParameterError("gradient scale must be positive")
        if not 0 < self.percentile <= 100:
            raise ParameterError("gradient percentile must be in (0, 100]")
        if self.smooth_opacity not in (None, 3, 5):
            raise ParameterError("opacity smoothing must be 3 or 5 voxels")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ClassifyParams:
        d = dict(d)
        tf = d.pop("tf", d.pop("transfer_function", "ct-bone"))
        colors = d.pop("colors", None)
        return cls(tf=TransferFunction.from_value(tf, colors), **_known(cls, d, "classify"))

    def key_params(self) -> dict[str, Any]:
        return {"tf": self.tf.to_attrs(), "gradient_scale": self.gradient_scale,
                "percentile": self.percentile, "smooth_opacity": self.smooth_opacity}


def _known(cls: type, d: dict[str, Any], section: str) -> dict[str, Any]:
    names = set(cls.__dataclass_fields__)
    unknown = sorted(set(d) - names)
    if unknown:
        raise ParameterError(f"[{section}] has unknown key(s): {', '.join(unknown)} "
                             f"(known: {', '.join(sorted(names))})")
    return d


# ---------------------------------------------------------------- graph pieces

def _shift(arr: da.Array, j: int) -> da.Array:
    """``arr[clip(k + j)]`` along axis 0, with the same plane chunks."""
    if j == 0:
        return arr
    nz = arr.shape[0]
    idx = np.clip(np.arange(nz) + j, 0, nz - 1)
    return arr[idx].rechunk(arr.chunks)


def _window(arr: da.Array, radius: int) -> list[da.Array]:
    return [_shift(arr, j) for j in range(-radius, radius + 1)]


def _gradient_block(prev: np.ndarray, cur: np.ndarray, nxt: np.ndarray, *, nz: int,
                    spacing: tuple[float, float, float], method: str,
                    block_info: dict | None = None) -> np.ndarray:
    k0 = block_info[None]["array-location"][0][0] if block_info else 0
    return np.stack([gradient_plane(prev[i], cur[i], nxt[i], k0 + i, nz, spacing, method)
                     for i in range(cur.shape[0])])


def _box_block(*window: np.ndarray, size: int) -> np.ndarray:
    return np.stack([box_plane([w[i] for w in window], size) for i in range(window[0].shape[0])])


def gradient_graph(data: da.Array, spacing: tuple[float, float, float],
                   params: GradientParams) -> da.Array:
    """The lazy gradient volume (Z, Y, X, 3) float32 over plane chunks of ``data``."""
    nz, ny, nx = data.shape
    prev, cur, nxt = _window(data, 1)
    grad = da.map_blocks(_gradient_block, prev, cur, nxt, nz=nz, spacing=tuple(spacing),
                         method=params.method, dtype=np.float32, new_axis=3,
                         chunks=(cur.chunks[0], (ny,), (nx,), (3,)))
    if params.smooth:
        grad = da.map_blocks(_box_block, *_window(grad, params.smooth // 2),
                             size=params.smooth, dtype=np.float32)
    return grad


def _hist_block(values: np.ndarray, grad: np.ndarray, *, tf: TransferFunction) -> np.ndarray:
    return gmag_histogram(values, magnitude(grad), tf)


def _opacity_block(values: np.ndarray, grad: np.ndarray, *, tf: TransferFunction,
                   g_ref: float | None) -> np.ndarray:
    return opacity_plane(values, magnitude(grad), tf, g_ref)


def _occupancy_block(opacity: np.ndarray) -> np.ndarray:
    return np.stack([occupancy_rows(p) for p in opacity])


def _plane_max_block(opacity: np.ndarray) -> np.ndarray:
    return opacity.reshape(opacity.shape[0], -1).max(axis=1)


# ---------------------------------------------------------------- progress

class _DaskProgress(Callback):
    """Feeds a :class:`Progress` from Dask's task-finished events."""

    def __init__(self, progress: Progress, count: Callable[[str], bool]) -> None:
        super().__init__()
        self.progress, self.count = progress, count

    def _posttask(self, key: Any, result: Any, dsk: Any, state: Any, id: Any) -> None:
        name = key[0] if isinstance(key, tuple) else key
        if self.count(str(name)):
            self.progress.update(1)


def _run(label: str, nz: int, targets: list[tuple[da.Array, Any]], progress: bool,
         marker: str = "store") -> None:
    """Compute and store ``(dask array, zarr array)`` pairs with a progress bar counting
    the store tasks of the first target."""
    sources, dests = zip(*targets, strict=True)
    delayed = da.store(list(sources), list(dests), lock=False, compute=False,
                       return_stored=False)
    first = str(sources[0].name)
    with Progress(label, nz, enabled=progress) as bar, \
            _DaskProgress(bar, lambda n: n.startswith(marker) and first in n or n == first):
        dask.compute(delayed, scheduler="threads")


# ---------------------------------------------------------------- stages

def gradient_key(store: VolumeStore, params: GradientParams) -> str:
    return derive_key("gradient", {"data": store.content_key}, asdict(params))


def compute_gradient(path: str | Path, params: GradientParams | None = None, *,
                     force: bool = False, progress: bool = True) -> bool:
    """Write the gradient volume unless a current one with these parameters exists.
    Returns True if it was computed."""
    params = params or GradientParams()
    store = open_volume(path, mode="r+")
    key = gradient_key(store, params)
    if not force and store.key_of("gradient") == key and _current(store, "gradient"):
        log.info("gradient is current (key %s); not recomputed", key[:12])
        return False
    nz, ny, nx = store.shape
    data = da.from_zarr(store.data)
    grad = gradient_graph(data, store.spacing, params).astype(params.dtype)
    spec = {"gradient": {"shape": (nz, ny, nx, 3), "chunks": (1, ny, nx, 3),
                         "dtype": params.dtype, "key": key, "dims": ("z", "y", "x", "c"),
                         "inputs": {"data": store.content_key}, "params": asdict(params),
                         "attrs": {"components": ["x", "y", "z"], "units": "value per mm"}}}
    with DerivedWriter(store, spec) as arrays:
        _run("gradient", nz, [(grad, arrays["gradient"])], progress)
    return True


def _current(store: VolumeStore, name: str) -> bool:
    return any(s.name == name and s.current for s in store.status())


@dataclass
class ClassifyResult:
    """What :func:`classify` did: the g_ref used and whether anything was recomputed."""

    g_ref: float | None
    gradient_computed: bool
    opacity_computed: bool
    key: str


def classify(path: str | Path, params: ClassifyParams | None = None,
             gradient: GradientParams | None = None, *, force: bool = False,
             progress: bool = True) -> ClassifyResult:
    """Write ``opacity``, ``occupancy`` and ``plane_max`` for a transfer function,
    computing the gradient first if it is missing or stale."""
    params = params or ClassifyParams()
    gparams = gradient or _stored_gradient_params(path)
    grad_done = compute_gradient(path, gparams, progress=progress)
    store = open_volume(path, mode="r+")
    gkey = gradient_key(store, gparams)
    key = derive_key("opacity", {"data": store.content_key, "gradient": gkey},
                     params.key_params())
    if not force and store.key_of("opacity") == key and _current(store, "opacity"):
        log.info("opacity is current (key %s); not recomputed", key[:12])
        g_ref = store.array("opacity").attrs.get("g_ref")
        return ClassifyResult(g_ref, grad_done, False, key)
    nz, ny, nx = store.shape
    data = da.from_zarr(store.data)
    grad = gradient_graph(data, store.spacing, gparams)
    g_ref = _g_ref(data, grad, params, progress)
    if params.gradient_scale == "auto" and g_ref is None:
        log.warning("no voxel has a non-zero mapped opacity; the opacity volume is empty")
    opacity = da.blockwise(_opacity_block, "zyx", data, "zyx", grad, "zyxc", tf=params.tf,
                           g_ref=g_ref, dtype=np.float32, concatenate=True)
    if params.smooth_opacity:
        opacity = da.map_blocks(_box_block, *_window(opacity, params.smooth_opacity // 2),
                                size=params.smooth_opacity, dtype=np.float32)
    occ = da.blockwise(_occupancy_block, "zyb", opacity, "zyx", new_axes={"b": 2},
                       dtype=np.int32, concatenate=True)
    pmax = da.blockwise(_plane_max_block, "z", opacity, "zyx", dtype=np.float32,
                        concatenate=True)
    inputs = {"data": store.content_key, "gradient": gkey}
    kp = params.key_params()
    attrs = {"g_ref": g_ref, "tf": params.tf.text(), "colors": params.tf.to_attrs()["colors"]}
    spec = {
        "opacity": {"shape": (nz, ny, nx), "chunks": (1, ny, nx), "dtype": "float32",
                    "key": key, "inputs": inputs, "params": kp, "attrs": attrs,
                    "dims": ("z", "y", "x")},
        "occupancy": {"shape": (nz, ny, 2), "chunks": (OCC_CHUNK, ny, 2), "dtype": "int32",
                      "key": key, "inputs": {"opacity": key}, "fill_value": -1,
                      "dims": ("z", "y", "bound")},
        "plane_max": {"shape": (nz,), "chunks": (OCC_CHUNK,), "dtype": "float32",
                      "key": key, "inputs": {"opacity": key}, "dims": ("z",)},
    }
    with DerivedWriter(store, spec) as arrays:
        _run("classify", nz, [(opacity, arrays["opacity"]),
                              (occ.rechunk((OCC_CHUNK, ny, 2)), arrays["occupancy"]),
                              (pmax.rechunk((OCC_CHUNK,)), arrays["plane_max"])], progress)
    return ClassifyResult(g_ref, grad_done, True, key)


def _stored_gradient_params(path: str | Path) -> GradientParams:
    """The parameters of the stored gradient if there is one, else the defaults."""
    store = open_volume(path)
    if store.has("gradient"):
        try:
            return GradientParams.from_dict(dict(store.array("gradient").attrs["params"]))
        except (KeyError, ParameterError, TypeError):
            pass
    return GradientParams()


def _g_ref(data: da.Array, grad: da.Array, params: ClassifyParams,
           progress: bool) -> float | None:
    if params.gradient_scale == "off":
        return None
    if isinstance(params.gradient_scale, float):
        return params.gradient_scale
    parts = [dask.delayed(_hist_block)(d, g, tf=params.tf)
             for d, g in zip(data.to_delayed().ravel(), grad.to_delayed().ravel(), strict=True)]
    while len(parts) > 1:  # a tree of sums keeps few histograms alive at once
        parts = [dask.delayed(np.add)(*parts[i:i + 2]) if i + 1 < len(parts) else parts[i]
                 for i in range(0, len(parts), 2)]
    with Progress("gradient histogram", data.shape[0], enabled=progress) as bar, \
            _DaskProgress(bar, lambda n: n.startswith("_hist_block")):
        counts = parts[0].compute(scheduler="threads")
    return percentile_from_histogram(np.asarray(counts), params.percentile)


def require_classified(path: str | Path) -> VolumeStore:
    """The store, refusing it unless ``opacity`` and ``occupancy`` exist and are current."""
    store = open_volume(path)
    for name in ("opacity", "occupancy"):
        if not store.has(name):
            raise StoreError(f"the store has no {name!r} array; run holostream classify", path)
        if not _current(store, name):
            raise StoreError(f"the {name!r} array is stale; run holostream classify", path)
    return store
