"""Slab sizing of the gradient and classify passes: how many planes a slab task takes so
its working set fits a budget, and ``threads`` of them (with their halos) fit the
process's memory limit beside its base (:func:`holostream.memstat.process_base`)."""

from __future__ import annotations

import numpy as np

from holostream.errors import ParameterError
from holostream.memstat import process_base, set_malloc
from holostream.store.limits import human_size

#: bytes a voxel of a slab task holds (data, gradients, magnitudes, opacities, temporaries)
SLAB_BYTES_PER_VOXEL = 28


#: what a gradient/classify process adds beyond its slab tasks' working sets (the 8 MiB
#: of decoded data planes shared by the tasks, ``derive.PLANE_CACHE_BYTES``, included)
SLAB_RUNTIME_OVERHEAD = 64 << 20


#: glibc malloc of a local gradient/classify pass (:func:`settle_allocator`): one heap for
#: all threads, buffers below 8 MiB (a slab task's planes and temporaries) from the heap
#: and reused, the heap trimmed above 16 MiB free. With glibc's defaults every plane-sized
#: temporary was a fresh mmap, page-faulted page by page: 512³, 1.1 million faults and
#: ~4 s of system time of ~13 s of CPU, and per-thread heaps (perf notes)
ARENA_MAX = 1
MMAP_THRESHOLD = 8 << 20
TRIM_THRESHOLD = 16 << 20


def settle_allocator() -> bool:
    """Set glibc's malloc for a local gradient/classify pass (:data:`ARENA_MAX`,
    :data:`MMAP_THRESHOLD`, :data:`TRIM_THRESHOLD`); False if not glibc."""
    return set_malloc(ARENA_MAX, MMAP_THRESHOLD, TRIM_THRESHOLD)


def slab_size(plane_voxels: int, budget: int = 8 << 20, memory_limit: int | None = None,
              threads: int = 2, halo: int = 1) -> int:
    """Planes per slab task so one task's working set stays near ``budget`` bytes (and
    ``threads`` of them, with their halos, within ``memory_limit``)."""
    per_plane = max(plane_voxels * SLAB_BYTES_PER_VOXEL, 1)
    if memory_limit is not None:
        from holostream.raycast.render_plan import BASE_OVERHEAD

        base = process_base(SLAB_RUNTIME_OVERHEAD, BASE_OVERHEAD)
        room = (memory_limit - base) // threads
        if room < per_plane * (1 + 2 * halo):
            need = base + threads * per_plane * (1 + 2 * halo)
            raise ParameterError(f"memory limit {human_size(memory_limit)} is too small for "
                                 f"one plane of this volume; the minimum is {human_size(need)}")
        budget = min(budget, room - 2 * halo * per_plane)
    return int(np.clip(budget // per_plane, 1, 32))


def plan_slabs(nz: int, plane_voxels: int, budget: int = 8 << 20, *,
               size: int | None = None) -> list[tuple[int, int]]:
    """Split ``nz`` planes into slabs of consecutive planes, one task each (``size``
    planes, or as many as fit ``budget`` at ~28 bytes a voxel)."""
    size = size or slab_size(plane_voxels, budget)
    return [(k0, min(k0 + size, nz)) for k0 in range(0, nz, size)]
