"""``holostream plan``: the split the memory planner would make for a render of a volume
of a given shape, without a store (planning on paper: docs/perf-notes.md, README).

The planner is the render's (:func:`holostream.raycast.render_plan.plan_render`); only the
base differs: a render measures its own process after a warm-up, the paper plan takes
:data:`PAPER_BASE`. Bytes read are whole chunks decoded (one-plane chunks: every band
decodes whole planes) and their compressed size at :data:`GRADIENT_RATIO` and
:data:`OPACITY_RATIO`.
"""

from __future__ import annotations

import math

from holostream.params import PREFETCH, SLAB_PLANES
from holostream.raycast.render_plan import (
    BASE_OVERHEAD,
    CHECKPOINT_EVERY,
    RUNTIME_OVERHEAD,
    WORKER_OVERHEAD,
    Footprint,
    Plan,
    decoded_rows,
    plan_render,
)
from holostream.store.limits import human_size

#: the process before any chain, on paper: a warmed-up render process measured 228 MiB
#: with its runtime allowance on this machine (perf notes); this is a little more
PAPER_BASE = BASE_OVERHEAD + RUNTIME_OVERHEAD
#: decoded bytes per stored byte, measured on the 1024³ head phantom (bench_scale:
#: gradient 12 GiB in 2936 MiB, opacity 4 GiB in 225 MiB, Blosc lz4); real scans differ
GRADIENT_RATIO = 4.2
OPACITY_RATIO = 18.0
#: bytes a voxel: opacity float32, gradient 3 x float32 (as stored and as loaded)
OPACITY_BYTES, GRADIENT_BYTES = 4, 12


def paper_plan(shape: tuple[int, int, int], views: int, width: int, *,
               height: int | None = None, memory_limit: int | None = None,
               workers: int | None = None, slab: int = SLAB_PLANES, prefetch: int = PREFETCH,
               threads: int = 2, cores: int = 2, chunk_rows: int | None = None) -> Plan:
    """The plan of a render of a ``shape`` (Z, Y, X) volume into ``views`` frames of
    ``height`` (default Y) x ``width``; with ``workers``, per worker process (one Dask
    thread and ``cores // workers`` kernel threads each, as ``--workers`` starts)."""
    nz, ny, nx = shape
    cluster = workers is not None
    processes = workers or 1
    return plan_render(views, height or ny, width, nx, slab=slab, prefetch=prefetch,
                       threads=1 if cluster else threads, memory_limit=memory_limit,
                       nz=nz, chunk_rows=chunk_rows, processes=processes,
                       numba_threads=max(1, cores // processes),
                       base=PAPER_BASE + (WORKER_OVERHEAD if cluster else 0))


def describe_plan(plan: Plan, shape: tuple[int, int, int], width: int, *,
             chunk_rows: int | None = None) -> list[str]:
    """Lines describing ``plan``: chains and tasks, bytes read per load, per chain and in
    all, the planned peak by part."""
    nz, ny, nx = shape
    chains = plan.groups * plan.bands
    slabs = max(1, math.ceil((nz - 1) / max(plan.slab - 1, 1)))
    checkpoints = sum(1 for i in range(slabs - 1) if (i + 1) % CHECKPOINT_EVERY == 0)
    per_chain = 1 + 3 * slabs + checkpoints + 1 + 1  # init, loads+steps+tokens, write, gate
    rows = max(decoded_rows(plan.height, chunk_rows or plan.height, y,
                            min(y + plan.band, plan.height))
               for y in range(0, plan.height, plan.band))
    rows = min(rows, ny)
    decoded = plan.slab * rows * nx * (OPACITY_BYTES + GRADIENT_BYTES)
    used = plan.slab * min(plan.band, ny) * nx * (OPACITY_BYTES + GRADIENT_BYTES)
    stored = plan.slab * rows * nx * (OPACITY_BYTES / OPACITY_RATIO
                                      + GRADIENT_BYTES / GRADIENT_RATIO)
    f = Footprint(**plan.parts) if plan.parts else None
    lanes = min(plan.lanes, chains)
    state = plan.group * plan.band * width * 16
    per = " per worker" if plan.processes > 1 else ""
    lines = [
        f"volume {nz} x {ny} x {nx} (Z, Y, X); {plan.views} views of {plan.height} x "
        f"{width}; limit {human_size(plan.limit)}{per}; "
        + (f"{plan.processes} worker processes of 1 Dask thread" if plan.processes > 1
           else f"1 process of {plan.threads} Dask threads"),
        plan.describe(),
    ]
    if f is not None:
        lines.append(f"planned peak{per}: {human_size(f.total)} = {f.describe()}")
    lines += [
        f"chains: {plan.groups} view group(s) x {plan.bands} band(s) = {chains}, {lanes} at "
        f"once ({math.ceil(chains / lanes)} round(s)); state {human_size(state)} a chain "
        f"(colour + coverage, float32)",
        f"tasks: {per_chain} a chain ({slabs} loads, {slabs} steps, {slabs} tokens, "
        f"{checkpoints} checkpoint offers, init, write, order), {per_chain * chains} in all",
        f"per load ({plan.slab} planes x {min(plan.band, ny)} rows): decodes {rows} rows a "
        f"plane, {human_size(decoded)} decoded ({human_size(used)} used), ~"
        f"{human_size(int(stored))} compressed (gradient {GRADIENT_RATIO:g}x, opacity "
        f"{OPACITY_RATIO:g}x)",
        f"read per chain: {human_size(decoded * slabs)} decoded, ~"
        f"{human_size(int(stored * slabs))} compressed; whole render: "
        f"{human_size(decoded * slabs * chains)} decoded, ~"
        f"{human_size(int(stored * slabs * chains))} compressed "
        f"({chains * rows / ny:.1f} passes over the volume)",
        f"frames written: {human_size(plan.views * plan.height * width * 16)} "
        f"(colour + coverage, float32, before compression)",
    ]
    return lines
