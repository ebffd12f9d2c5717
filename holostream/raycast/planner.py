"""The memory planner: view-group size, row-band height and slab depth for a render.

The working set of one chain (a view group × a row band) is its compositing state
(colour and coverage of every view of the group for the band) plus the slabs of planes
it holds (the one being swept and the prefetched ones: opacity, gradient, occupancy and,
for tissue colours, data). ``threads`` chains run at once. The planner prefers fewer
passes over the volume (all views in one group), then taller bands, and logs its plan.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass

import psutil

from holostream.errors import ParameterError
from holostream.store.limits import human_size

log = logging.getLogger("holostream")

#: fraction of available memory used when no limit is given
DEFAULT_FRACTION = 0.5
#: bytes the process needs beyond the planned arrays (interpreter, libraries, compiled
#: kernel, Dask bookkeeping): a small render peaks at ~198 MiB RSS on this machine
#: (docs/perf-notes.md); the planner takes the larger of this and the current RSS + 64 MiB
BASE_OVERHEAD = 200 << 20
#: whole-plane decode buffers per load (zarr decodes a full plane chunk to slice a band)
DECODE_PLANES = 2


@dataclass(frozen=True)
class Plan:
    """How a render is split: ``groups`` view groups of ``group`` views, ``bands`` row
    bands of ``band`` rows, slabs of ``slab`` planes (overlapping by one), ``prefetch``
    slabs loaded ahead of each chain, ``threads`` chains at once."""

    views: int
    height: int
    group: int
    band: int
    slab: int
    prefetch: int
    threads: int
    bytes_per_chain: int
    budget: int

    @property
    def groups(self) -> int:
        return math.ceil(self.views / self.group)

    @property
    def bands(self) -> int:
        return math.ceil(self.height / self.band)

    def describe(self) -> str:
        return (f"plan: {self.groups} view group(s) of {self.group}, {self.bands} row band(s) "
                f"of {self.band}, slabs of {self.slab} planes, prefetch {self.prefetch}, "
                f"{self.threads} chain(s) at once, ~{human_size(self.bytes_per_chain)} per "
                f"chain of a {human_size(self.budget)} budget")

    def to_attrs(self) -> dict:
        return asdict(self)


def chain_bytes(group: int, band: int, width: int, nx: int, ny: int, slab: int,
                prefetch: int, with_data: bool) -> int:
    """Bytes one chain holds: state, its slabs (swept + prefetched) and the decode
    buffers of its loads (full planes)."""
    state = group * band * width * 16 * 2  # colour+coverage float32, and the copy written
    per_voxel = 4 + 12 + (4 if with_data else 0)
    slabs = (prefetch + 1) * slab * (band * nx * per_voxel + band * 8)
    decode = DECODE_PLANES * ny * nx * per_voxel
    return state + slabs + decode


def default_limit() -> int:
    return int(psutil.virtual_memory().available * DEFAULT_FRACTION)


def plan_render(views: int, height: int, width: int, nx: int, *, slab: int = 16,
                prefetch: int = 1, threads: int = 2, memory_limit: int | None = None,
                with_data: bool = False, group: int | None = None,
                band: int | None = None) -> Plan:
    """Choose view-group size and band height to fit ``memory_limit`` (bytes, the whole
    process). ``group``/``band`` force a split (tests, tuning). Raises
    :class:`ParameterError` saying the minimum when even one row of one view fits not."""
    limit = memory_limit or default_limit()
    base = max(BASE_OVERHEAD, psutil.Process().memory_info().rss + (64 << 20))
    budget = limit - base
    ny = height

    def cost(g: int, b: int, s: int) -> int:
        return chain_bytes(g, b, width, nx, ny, s, prefetch, with_data) * threads

    minimum = cost(1, 1, 2) + base
    if budget <= 0 or cost(1, 1, 2) > budget:
        raise ParameterError(f"memory limit {human_size(limit)} is too small for even one row "
                             f"band; the minimum for this render is {human_size(minimum)}")
    s = slab
    while s > 2 and cost(1, 1, s) > budget:
        s //= 2
    if group is not None or band is not None:
        g, b = group or views, band or height
    else:
        g, b = views, height
        while b > 1 and cost(g, b, s) > budget:  # first shorten bands ...
            b = max(1, b // 2)
        while g > 1 and cost(g, b, s) > budget:  # ... then split the views
            g = max(1, math.ceil(g / 2))
    g, b = max(1, min(g, views)), max(1, min(b, height))
    plan = Plan(views, height, g, b, s, prefetch, threads,
                chain_bytes(g, b, width, nx, ny, s, prefetch, with_data), budget)
    if group is None and band is None and cost(g, b, s) > budget:
        raise ParameterError(f"memory limit {human_size(limit)} is too small for even one row "
                             f"band; the minimum for this render is {human_size(minimum)}")
    log.info(plan.describe())
    return plan
