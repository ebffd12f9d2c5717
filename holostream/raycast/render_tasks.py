"""The tasks of a render's graph (:mod:`holostream.raycast.render_graph`): they take
paths and small values, not open objects, so the same graph runs on a cluster.

``load_slab`` reads a slab's rows, ``sweep_step`` passes a chain's compositing state
through the sweep kernel, ``checkpoint_state`` saves it now and then, ``write_chain``
stores the finished state in the frame store and marks the chain done.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from holostream.raycast.camera import Camera
from holostream.raycast.framing import box_filter
from holostream.raycast.kernel import sweep_slab
from holostream.raycast.rays import RayCamera
from holostream.raycast.render_plan import (
    CHECKPOINT_RATIO,
    CHECKPOINT_SPEED,
    WRITE_BYTES,
    decoded_rows,
    planes_per_read,
    settle_allocator,
)
from holostream.raycast.shading import Shading
from holostream.raycast.sweep_rays import sweep_rays_slab
from holostream.store.cached import open_cached_array
from holostream.store.checkpoint import remove_checkpoints, save_checkpoint
from holostream.store.frames import frame_arrays, mark_task_done, open_frames
from holostream.tasklog import log_task

#: one sweep kernel call at a time per process: the kernel is itself parallel over the
#: cores (numba), and loads overlap it on the other Dask thread
KERNEL_LOCK = threading.Lock()


def load_slab(store: str, k0: int, k1: int, y0: int, y1: int, with_data: bool,
          _after: Any = None) -> dict[str, np.ndarray]:
    """Rows ``y0:y1`` of planes ``k0:k1``: opacity and gradient (as float32, the kernel's
    type, so a step never converts a copy), occupancy (and data)."""
    settle_process()

    def rd(name: str, dtype: Any = None) -> np.ndarray:
        # a few planes per call: zarr decodes whole chunks to slice a band, and a slab read
        # in one call would hold every plane of the slab decoded at once (16 gradient
        # planes of 1024²: 295 MiB, against 34 MiB plane by plane), while small planes
        # read one by one pay zarr's per-call overhead (256²: 1.9 against 0.7 ms a plane)
        arr = open_cached_array(f"{store}/{name}", mode="r")  # opened once while unchanged
        out = np.empty((k1 - k0, y1 - y0, *arr.shape[2:]), dtype or arr.dtype)
        n = planes_per_read(decoded_rows(arr.shape[1], arr.chunks[1], y0, y1)
                            * math.prod(arr.chunks[2:]) * arr.dtype.itemsize, k1 - k0)
        for k in range(k0, k1, n):
            e = min(k + n, k1)
            out[k - k0:e - k0] = arr[k:e, y0:y1]
        return out

    slab = {"opacity": rd("opacity", np.float32), "gradient": rd("gradient", np.float32),
            "occupancy": rd("occupancy")}
    if with_data:
        slab["data"] = rd("data")
    return slab


_SETTLED = False


def settle_process() -> None:
    """Once per process (the render's, or a cluster worker's): freed large buffers go back
    to the operating system (see :func:`planner.settle_allocator`)."""
    global _SETTLED
    if not _SETTLED:
        _SETTLED = True
        settle_allocator()


def step_token(state: Any) -> None:
    """A tiny dependency standing for a finished step (bounds prefetch)."""
    return None


def after_tasks(value: Any, *_done: Any) -> Any:
    """``value``, once the tasks given after it are done (orders chains)."""
    return value


def init_state(init: str | None, v0: int, v1: int, y0: int, y1: int, width: int
                ) -> tuple[np.ndarray, np.ndarray]:
    shape = (v1 - v0, y1 - y0, width)
    if init is None:
        return np.zeros((*shape, 3), np.float32), np.zeros(shape, np.float32)
    frames = open_frames(init)
    return (np.ascontiguousarray(frames.color[v0:v1, y0:y1], dtype=np.float32),
            np.ascontiguousarray(frames.coverage[v0:v1, y0:y1], dtype=np.float32))


@dataclass(frozen=True)
class SweepSettings:
    """What every step of a render passes to the sweep kernel besides its slab: the
    volume's shape and spacing, the shading, samples per voxel, opacity correction,
    the early-termination coverage and the global sample range ``[j0, j1)``."""

    shape: tuple[int, int, int]
    spacing: tuple[float, float, float]
    shading: Shading
    samples_per_voxel: int
    opacity_correction: bool
    a_max: float
    samples: tuple[int, int]


def sweep_step(state: tuple[np.ndarray, np.ndarray], slab: dict[str, np.ndarray] | None, *,
               k0: int, y0: int, camera: Camera | RayCamera, settings: SweepSettings,
               name: str = "", slab_row: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Sweep a chain's state through one slab (planes from ``k0``, rows from ``y0``), in
    place; a skipped (empty) slab is ``None``. For a general-ray camera the slab's rows
    start at ``slab_row`` (the band's halo) and the general sweep runs."""
    log_task(f"step {name} {k0}")
    _CHAIN_START.setdefault((name, id(state[1])), time.monotonic())
    if slab is None:
        return state
    color, coverage = state
    settle_process()
    s = settings
    if isinstance(camera, RayCamera):
        with KERNEL_LOCK:
            sweep_rays_slab(color, coverage, slab["opacity"], slab["gradient"],
                            slab["occupancy"], first_plane=k0, first_row=slab_row,
                            image_row=y0, volume_shape=s.shape, spacing=s.spacing,
                            camera=camera, shading=s.shading,
                            samples_per_voxel=s.samples_per_voxel,
                            opacity_correction=s.opacity_correction, a_max=s.a_max,
                            sample_range=s.samples, data=slab.get("data"))
        return color, coverage
    with KERNEL_LOCK:
        sweep_slab(color, coverage, slab["opacity"], slab["gradient"], slab["occupancy"],
                   first_plane=k0, first_row=y0, volume_shape=s.shape, spacing=s.spacing,
                   camera=camera, shading=s.shading, samples_per_voxel=s.samples_per_voxel,
                   opacity_correction=s.opacity_correction, a_max=s.a_max,
                   sample_range=s.samples, data=slab.get("data"))
    return color, coverage


def write_chain(state: tuple[np.ndarray, np.ndarray], *, frames: str, name: str, v0: int, v1: int,
           y0: int, y1: int, supersample: int = 1) -> tuple[str, float]:
    """Store a finished chain's state and mark the chain done, a few views per zarr call
    (``WRITE_BYTES``): zarr encodes a call's chunks concurrently, and 100 views of
    128 × 1024 written at once held ~20 MiB of buffers, one view ~1 MiB; but one call per
    view of a short band costs ~3 ms a view. Returns the chain's name and the seconds the
    write took (the render's frame-write phase). With ``supersample`` N the state holds N
    rays a column, box-filtered a call's views at a time
    (:func:`~holostream.raycast.framing.box_filter`)."""
    start = time.perf_counter()
    color, coverage = state
    c_arr, a_arr = frame_arrays(frames)  # every chunk written, none left to the fill value
    n = max(1, WRITE_BYTES // max(coverage[0].nbytes * 4, 1))
    for i in range(0, v1 - v0, n):
        e = min(i + n, v1 - v0)
        c, a = box_filter(color[i:e], coverage[i:e], supersample)
        c_arr[v0 + i:v0 + e, y0:y1] = c
        a_arr[v0 + i:v0 + e, y0:y1] = a
    mark_task_done(frames, name)
    remove_checkpoints(frames, name)
    _CHAIN_START.pop((name, id(coverage)), None)
    log_task(f"write {name} 0")
    return name, time.perf_counter() - start


def checkpoint_state(state: tuple[np.ndarray, np.ndarray], *, frames: str, name: str,
                index: int, keep: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """Save a chain's state after slab ``index`` (:func:`~holostream.store.checkpoint.
    save_checkpoint`, keeping ``keep``, the one this run resumed from) and pass it on.
    Skipped while the chain's last checkpoint in this process is recent against its
    cost (``CHECKPOINT_RATIO``); a chain's first checkpoint is skipped likewise while the
    chain has run less than that ratio times its estimated cost (``CHECKPOINT_SPEED``)."""
    start = time.monotonic()
    last = _LAST_CHECKPOINT.get(name)
    began = _CHAIN_START.get((name, id(state[1])))
    if last is None and began is not None:
        last = (began, (state[0].nbytes + state[1].nbytes) / CHECKPOINT_SPEED)
    if last is not None and start - last[0] < CHECKPOINT_RATIO * last[1]:
        return state
    save_checkpoint(frames, name, index, state, keep)
    end = time.monotonic()
    _LAST_CHECKPOINT[name] = (end, end - start)
    return state


#: per chain: when its last checkpoint in this process ended, and how long it took
_LAST_CHECKPOINT: dict[str, tuple[float, float]] = {}
#: per chain being swept in this process (name, id of its coverage array, which the
#: steps update in place): when its first step ran
_CHAIN_START: dict[tuple[str, int], float] = {}
