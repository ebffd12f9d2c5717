"""The memory planner: view-group size, row-band height and slab depth for a render.

``--memory-limit`` bounds the peak resident memory (VmHWM) of the whole render process.
The planner models it as (measured in docs/perf-notes.md, "Scale: memory-capped
renders"):

- the **base**: the process as it stands when the planner runs (interpreter, libraries,
  zarr, the compiled sweep kernel: the render warms them up first), plus
  :data:`RUNTIME_OVERHEAD` (Dask's scheduler and a graph of up to :data:`GRAPH_TASKS`
  tasks, zarr's event loop, thread stacks, heap slack);
- per **chain** (a view group × a row band) that holds its state: colour and coverage of
  the group's views for the band, the slabs it holds (the one swept and ``prefetch``
  loaded ahead: opacity and gradient as float32, occupancy, and data for tissue
  colours), and a frame write or a checkpoint's buffer; ``concurrent`` chains hold
  state at once: the graph starts a chain only when the one ``concurrent`` before it
  has written its frames (render.py, ``build_graph``), so the planner may choose one
  chain at a time, with the other thread loading ahead, for bands twice as tall;
- per **load** in flight (one per thread): the whole chunks zarr decodes to slice a
  band (whole planes for one-plane chunks, a band's inner chunks for sharded arrays), a
  few planes per call;
- **once**: the sweep kernel's scratch (one call at a time per process; per numba
  thread a colour cache bounded by ``COLOUR_CACHE_BYTES`` and O(X + W) per view), and
  the graph's tasks beyond :data:`GRAPH_TASKS`.

With ``--workers N`` the limit is per worker process (as Dask's ``LocalCluster``
``memory_limit``): the planner plans one worker (one Dask thread, one chain at a time, its
own base: :data:`WORKER_OVERHEAD` more than the render process's) and the graph runs
``N`` chains at once, one a worker.

A general-ray camera (:mod:`holostream.raycast.rays`: full-parallax, perspective, hogel
direction views) loads for a band of ``b`` image rows the volume rows its rays reach:
``ceil(b·row_scale) + halo`` rows (:func:`loaded_rows`), which replace the band's rows in
the slabs and decodes; the rest of the model is the same.

The render sets glibc's malloc first (:func:`settle_allocator`) so that freed buffers do
not stay resident in per-thread heaps. The planner prefers fewer passes over the volume:
all views in one group with bands shortened down to frame chunks of
:data:`MIN_FRAME_CHUNK` (or a sharded volume's inner chunks), then fewer views per group,
and logs its plan and planned peak by part.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field

import psutil

from holostream.errors import ParameterError
from holostream.memstat import process_base, set_malloc
from holostream.params import SLAB_PLANES
from holostream.raycast.kernel import COLOUR_CACHE_BYTES
from holostream.store.checkpoint import BUFFER as CHECKPOINT_BUFFER
from holostream.store.limits import human_size

log = logging.getLogger("holostream")

#: fraction of available memory used when no limit is given
DEFAULT_FRACTION = 0.5
#: floor of the process's own memory (interpreter, numpy, zarr, Dask, numba and the
#: compiled kernel): a warmed-up render process holds ~190 MiB on this machine before
#: any chain (docs/perf-notes.md); the planner takes the larger of this and the current
#: RSS + :data:`RUNTIME_OVERHEAD`
BASE_OVERHEAD = 200 << 20
#: what the running render adds beyond its planned arrays: zarr's event loop and codec
#: buffers, Dask's scheduler, thread stacks, small-object heap growth (measured at most
#: ~24 MiB above the model at 256³ and 512³, perf notes); the rest is the margin
RUNTIME_OVERHEAD = 48 << 20
#: a Dask worker process holds this much more than the render process the planner
#: measures (distributed's worker, its comms and event loop): at 64 MiB a 1024³ worker
#: peaked 8 MiB over its plan (863 against 855 MiB; perf notes), so 64 + ~30 of margin
WORKER_OVERHEAD = 96 << 20
#: bytes of Dask graph and scheduler state per task (measured 1.5-6 KB a task built),
#: charged beyond the first ``GRAPH_TASKS`` tasks, which the runtime allowance covers
TASK_BYTES = 4 << 10
GRAPH_TASKS = 4096
#: what a zarr read holds at its peak beyond the band it returns, per byte of the whole
#: chunks it decodes (compressed bytes, decoded chunks): measured 1.2 (a 1024² gradient
#: plane read alone, and ten 256² planes read at once; a 1024² plane's 256-row chunks
#: alike); a read of sharded arrays holds a second copy of the band (zarr's sharding
#: codec assembles the selection, then copies it out): measured by tracemalloc, zarr 3.1;
#: 1.3 leaves room for how many of a call's chunks zarr decodes at once
DECODE_FACTOR = 1.3
#: and zarr's own buffers of a call beyond the chunks (shard indexes, requests): 0.27 MiB
#: beyond 14.4 MiB measured (six planes of 128-row chunks), charged as a share of the rest
DECODE_EXTRA = 0.05
#: glibc malloc settings of a render process (:func:`settle_allocator`): one heap for
#: all threads (each thread's own arena keeps what it freed: up to ~50 MiB more at 256³),
#: buffers from 16 MiB up mmapped (returned to the OS when freed), and the heap trimmed
#: above 32 MiB free; smaller thresholds cost a page fault per page of every decode
#: buffer (a 1024² slab load: 265 against 145 ms at 256 KiB; perf notes)
ARENA_MAX = 1
MMAP_THRESHOLD = 16 << 20
TRIM_THRESHOLD = 32 << 20
#: a load asks zarr for as many whole chunks at once as fit this (at least one): zarr's
#: per-call overhead halves the read time of 256² planes read 16 at once (perf notes)
READ_BYTES = 8 << 20
#: a finished chain's frames are written a few views at a time, this many bytes a call
WRITE_BYTES = 4 << 20
#: a chain skips a checkpoint while its last one ended less than this many times that
#: one's duration ago, so checkpoints cost at most ~1/CHECKPOINT_RATIO of a chain's time
#: beyond its first (a 100-view 512² state: 0.55 s each, 17 % of the render when every
#: 4th slab wrote one; at 10, 136 checkpoints of 200 MiB still took ~27 s of a 140 s
#: 1024³ render: perf notes); a kill loses at most ~RATIO checkpoint times a chain
CHECKPOINT_RATIO = 50
#: the save speed a chain's first checkpoint is estimated at (bytes/s): the first waits
#: until the chain has run CHECKPOINT_RATIO times that estimate, as if the chain had
#: started with a checkpoint, so a short render writes none (a 100-view 256 x 173 state,
#: 68 MiB: 0.58-0.72 s each on this machine under load, ~190 MB/s quiet: perf notes)
CHECKPOINT_SPEED = 200 << 20
#: a chain offers a checkpoint every this many slabs (the render's default)
CHECKPOINT_EVERY = 4
#: slabs a chain loads ahead at most: the planner raises a render's ``prefetch`` to this
#: when the split it chose leaves room (the frames do not depend on it)
PREFETCH_MAX = 2
#: the smallest frame-store chunk (one view x one band) the planner makes before it splits
#: the views: zarr spends ~0.5-1 ms on each chunk written or read, the time to decode
#: ~0.5 MB, and consumers read one view at a time
MIN_FRAME_CHUNK = 128 << 10
#: bytes a voxel of a loaded slab: opacity float32 + gradient 3 x float32
SLAB_VOXEL = 16
#: ... and for tissue colours: the data values (as stored, up to 4 bytes) plus the
#: kernel's tissue index (searchsorted's int64 and the int32 copy, during the step)
DATA_VOXEL = 4
TISSUE_VOXEL = 20


def settle_allocator() -> bool:
    """Set glibc's malloc for a render (:data:`ARENA_MAX`, :data:`MMAP_THRESHOLD`,
    :data:`TRIM_THRESHOLD`); otherwise the mmap threshold grows to the largest buffer
    freed (up to 32 MiB), after which freed slabs stay in per-thread heaps. Call it
    before the threads start. Returns whether it was set (glibc only)."""
    return set_malloc(ARENA_MAX, MMAP_THRESHOLD, TRIM_THRESHOLD)


@dataclass(frozen=True)
class Footprint:
    """The planned peak of the process, by part (bytes)."""

    base: int
    chain: int
    chains: int
    decode: int
    loads: int
    kernel: int
    graph: int

    @property
    def total(self) -> int:
        return (self.base + self.chain * self.chains + self.decode * self.loads
                + self.kernel + self.graph)

    def describe(self) -> str:
        return (f"base {human_size(self.base)} + {self.chains} x {human_size(self.chain)} "
                f"chain + {self.loads} x {human_size(self.decode)} decode + kernel "
                f"{human_size(self.kernel)} + graph {human_size(self.graph)}")


@dataclass(frozen=True)
class Plan:
    """How a render is split: ``groups`` view groups of ``group`` views, ``bands`` row
    bands of ``band`` rows, slabs of ``slab`` planes (overlapping by one), ``prefetch``
    slabs loaded ahead of each chain, ``threads`` chains at once. ``peak`` is the
    planned peak of the process and ``limit`` the bound it was planned for."""

    views: int
    height: int
    group: int
    band: int
    slab: int
    prefetch: int
    threads: int
    bytes_per_chain: int
    budget: int
    peak: int = 0
    limit: int = 0
    parts: dict = field(default_factory=dict)
    #: chains holding state at once per process (0: ``threads``, plans made before it)
    concurrent: int = 0
    #: processes the chains run in (``--workers``); the peak is per process
    processes: int = 1

    @property
    def lanes(self) -> int:
        """Chains running at once in the whole render."""
        return (self.concurrent or self.threads) * self.processes

    @property
    def groups(self) -> int:
        return math.ceil(self.views / self.group)

    @property
    def bands(self) -> int:
        return math.ceil(self.height / self.band)

    def describe(self) -> str:
        text = (f"plan: {self.groups} view group(s) of {self.group}, {self.bands} row "
                f"band(s) of {self.band}, slabs of {self.slab} planes, prefetch "
                f"{self.prefetch}, {self.threads} thread(s), {self.concurrent or self.threads} "
                f"chain(s) at once, ~{human_size(self.bytes_per_chain)} per chain")
        if self.processes > 1:
            text += f", in each of {self.processes} worker processes"
        if self.peak:
            text += (f"; planned peak {human_size(self.peak)} of a "
                     f"{human_size(self.limit)} limit"
                     + (" per worker" if self.processes > 1 else ""))
        return text

    def to_attrs(self) -> dict:
        return asdict(self)


def planes_per_read(chunk_bytes: int, slab: int) -> int:
    """Whole chunks (planes) a load reads in one zarr call."""
    return max(1, min(slab, READ_BYTES // max(chunk_bytes, 1)))


def loaded_rows(band: int, halo: int = 0, row_scale: float = 1.0,
                volume_rows: int | None = None) -> int:
    """Volume rows a chain of ``band`` image rows loads: the band (``row_scale`` volume
    rows an image row) and its ``halo``, at most the volume's rows; ``band`` for HPO."""
    if halo == 0 and row_scale == 1.0:
        return band
    rows = math.ceil(band * row_scale) + halo
    return min(rows, volume_rows) if volume_rows else rows


def chain_bytes(group: int, band: int, width: int, nx: int, ny: int, slab: int,
                prefetch: int, with_data: bool, rows: int | None = None) -> int:
    """Bytes one chain holds at its peak: its state (a step updates it in place, on a
    cluster too), the slabs it holds (swept + prefetched), the tissue index of the swept
    slab, and a frame write (``WRITE_BYTES`` or one view, and the encoding) or a
    checkpoint's buffer."""
    state = group * band * width * 16  # colour (3 x float32) + coverage (float32)
    rows = band if rows is None else rows  # volume rows loaded (band and halo)
    voxels = rows * nx
    per_voxel = SLAB_VOXEL + (DATA_VOXEL if with_data else 0)
    slabs = (prefetch + 1) * slab * (voxels * per_voxel + rows * 8)
    tissue = slab * voxels * TISSUE_VOXEL if with_data else 0
    write = 2 * min(state, max(WRITE_BYTES, band * width * 16))
    checkpoint = min(state, CHECKPOINT_BUFFER)
    return state + slabs + tissue + max(write, checkpoint)


def decoded_rows(height: int, chunk_rows: int, y0: int, y1: int) -> int:
    """Rows of a plane zarr decodes to read rows ``y0:y1`` (whole chunks of
    ``chunk_rows`` rows: the whole plane for one-plane chunks)."""
    return min(height, (-(-y1 // chunk_rows) - y0 // chunk_rows) * chunk_rows)


def decode_bytes(nx: int, rows: int, slab: int, band: int, sharded: bool = False) -> int:
    """Bytes one load holds while zarr reads a band, a call's planes of gradient (float32
    x 3): ``DECODE_FACTOR`` times the whole chunks decoded (``rows`` a plane) plus the
    band of ``band`` rows it returns and a second copy of the band if ``sharded``, and
    ``DECODE_EXTRA`` of that for zarr's own buffers."""
    plane = rows * nx * 12
    held = DECODE_FACTOR * plane + (2 if sharded else 1) * band * nx * 12
    return int((1.0 + DECODE_EXTRA) * held * planes_per_read(plane, slab))


def kernel_bytes(group: int, width: int, nx: int, numba_threads: int) -> int:
    """The sweep kernel's scratch: per numba thread a colour cache (64 bytes a column a
    view, bounded), the live-ray index of its views and O(X + W) of buffers."""
    cache = min(COLOUR_CACHE_BYTES, group * nx * 64)
    views = max(1, min(group, COLOUR_CACHE_BYTES // max(64 * nx, 1)))
    return numba_threads * (cache + views * (width + 1) * 8 + 512 * nx + 64 * width)


def footprint(views: int, height: int, width: int, nx: int, nz: int, group: int,
              band: int, slab: int, *, prefetch: int, threads: int, base: int,
              with_data: bool, chunk_rows: int | None = None, numba_threads: int = 2,
              concurrent: int | None = None, with_graph: bool = True, halo: int = 0,
              row_scale: float = 1.0, volume_rows: int | None = None) -> Footprint:
    """The planned peak of a render (process) split into groups of ``group`` views and
    bands of ``band`` rows, with ``threads`` Dask threads and ``concurrent`` (default
    ``threads``) chains holding state at once; ``with_graph`` False for a worker process
    (the graph lives in the render process and the scheduler)."""
    chains = math.ceil(views / group) * math.ceil(height / band)
    slabs = max(1, math.ceil((nz - 1) / max(slab - 1, 1)))
    rows = loaded_rows(band, halo, row_scale, volume_rows)
    vol_rows = volume_rows or height
    return Footprint(
        base=base,
        chain=chain_bytes(group, band, width, nx, height, slab, prefetch, with_data, rows),
        chains=min(concurrent or threads, chains),
        decode=decode_bytes(nx, max(decoded_rows(vol_rows, chunk_rows or vol_rows, y, min(
            y + rows, vol_rows)) for y in range(0, vol_rows, max(1, min(rows, vol_rows)))),
            slab, min(rows, vol_rows), sharded=bool(chunk_rows and chunk_rows < vol_rows)),
        loads=threads,
        kernel=kernel_bytes(group, width, nx, numba_threads),
        graph=TASK_BYTES * max(0, chains * (4 * slabs + 3) - GRAPH_TASKS) if with_graph
        else 0)


def _halvings(n: int, lo: int) -> list[int]:
    out = [n]
    while out[-1] > lo:
        out.append(max(lo, out[-1] // 2))
    return out


def _splits(views: int, height: int, width: int, chunk_rows: int) -> list[tuple[int, int]]:
    """Candidate (group, band) splits in order of preference: all views with bands halved
    down to frame chunks of :data:`MIN_FRAME_CHUNK` (and, for a sharded volume, to its
    inner chunks: a shorter band decodes as much), then view groups halved, then shorter
    bands for one view."""
    bands = _halvings(height, 1)
    floor = chunk_rows if chunk_rows < height else 1
    low = next((b for b in reversed(bands) if b * width * 16 >= MIN_FRAME_CHUNK
                and b >= floor), bands[0])
    out = [(views, b) for b in bands if b >= low]
    g = views
    while g > 1:
        g = max(1, math.ceil(g / 2))
        out.append((g, low))
    return out + [(1, b) for b in bands if b < low]


def default_limit() -> int:
    return int(psutil.virtual_memory().available * DEFAULT_FRACTION)


def plan_render(views: int, height: int, width: int, nx: int, *, slab: int = SLAB_PLANES,
                prefetch: int = 1, threads: int = 2, memory_limit: int | None = None,
                with_data: bool = False, group: int | None = None,
                band: int | None = None, nz: int | None = None,
                chunk_rows: int | None = None, numba_threads: int | None = None,
                processes: int = 1, base: int | None = None, supersample: int = 1,
                halo: int = 0, row_scale: float = 1.0, volume_rows: int | None = None
                ) -> Plan:
    """Choose view-group size, band height and chains at once so the whole process
    stays within ``memory_limit`` (bytes; default half the available memory; with
    ``processes`` > 1 worker processes of ``threads`` Dask threads each, the limit and
    the plan are per worker). Splits are tried in order of preference, and for each,
    ``threads`` chains at once down to one: a taller band beats more chains at once;
    a split into fewer chains than ``processes`` is not made (a worker would idle).
    ``group``/``band`` force a split (tests, tuning). ``nz`` is the volume's planes
    (graph size), ``chunk_rows`` the rows zarr decodes to read a band of a plane
    (default: whole planes). ``base`` replaces the measured process (planning on
    paper). ``supersample`` N: the chains' state and the kernel's rays are N times the
    frames' ``width`` columns (the frames, and their chunks, stay ``width`` wide).
    ``halo``, ``row_scale``, ``volume_rows``: the rows a band of a general-ray camera
    loads (:func:`loaded_rows`). Raises :class:`ParameterError` saying the minimum when
    even one row of one view does not fit."""
    limit = memory_limit or default_limit()
    if base is None:
        base = process_base(RUNTIME_OVERHEAD, BASE_OVERHEAD)
        if processes > 1:
            base += WORKER_OVERHEAD
    nz = nz or 2 * slab
    if numba_threads is None:
        import numba

        numba_threads = numba.get_num_threads()

    rays = width * supersample  # columns of the state and the kernel

    def fp(g: int, b: int, s: int, c: int) -> Footprint:
        return footprint(views, height, rays, nx, nz, g, b, s, prefetch=prefetch,
                         threads=threads, base=base, with_data=with_data,
                         chunk_rows=chunk_rows, numba_threads=numba_threads,
                         concurrent=c, with_graph=processes == 1, halo=halo,
                         row_scale=row_scale, volume_rows=volume_rows)

    if group is not None or band is not None:
        g, b, s = group or views, band or height, slab
        g, b = max(1, min(g, views)), max(1, min(b, height))
        c = next((c for c in range(threads, 0, -1) if fp(g, b, s, c).total <= limit), 1)
        chosen = fp(g, b, s, c)
    else:
        chosen, g, b, s, c, smallest = None, views, height, slab, threads, None
        splits = _splits(views, height, width, chunk_rows or height)
        # every worker process needs a chain of its own
        splits = [(g, b) for g, b in splits if math.ceil(views / g) * math.ceil(height / b)
                  >= processes] or splits[-1:]
        for s in _halvings(slab, 2):
            for g, b in splits:
                for c in range(threads, 0, -1):
                    f = fp(g, b, s, c)
                    if f.total <= limit:
                        chosen = f
                        break
                    if smallest is None or f.total < smallest.total:
                        smallest = f
                if chosen is not None:
                    break
            if chosen is not None:
                break
        if chosen is None:
            raise ParameterError(f"memory limit {human_size(limit)} is too small for even one "
                                 f"row band; the minimum for this render is "
                                 f"{human_size(smallest.total)} ({smallest.describe()})")
    # a slab more loaded ahead where the split chosen leaves room for it (never at the
    # cost of a shorter band): a step then waits on its load less often
    for p in range(max(prefetch, PREFETCH_MAX), prefetch, -1):
        f = footprint(views, height, rays, nx, nz, g, b, s, prefetch=p, threads=threads,
                      base=base, with_data=with_data, chunk_rows=chunk_rows,
                      numba_threads=numba_threads, concurrent=chosen.chains,
                      with_graph=processes == 1, halo=halo, row_scale=row_scale,
                      volume_rows=volume_rows)
        if f.total <= limit:
            chosen, prefetch = f, p
            break
    plan = Plan(views, height, g, b, s, prefetch, threads, chosen.chain, limit - base,
                peak=chosen.total, limit=limit, parts=asdict(chosen), concurrent=chosen.chains,
                processes=processes)
    log.info(plan.describe())
    log.info("planned peak: %s", chosen.describe())
    return plan
