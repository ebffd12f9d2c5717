"""Dask distributed for holostream's stages: a local cluster of worker processes, or a
running scheduler given by address."""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator
from typing import Any

from holostream.errors import ParameterError

log = logging.getLogger("holostream")


def worker_threads(workers: int) -> int:
    """Numba threads of each worker of a local cluster of ``workers`` processes: the
    cores shared out."""
    return max(1, (os.cpu_count() or 1) // max(workers, 1))


def cluster_size(scheduler: str) -> int:
    """Worker processes of the running cluster at ``scheduler`` (at least one)."""
    with cluster_client(scheduler=scheduler, announce=False) as client:
        return max(1, len(client.scheduler_info().get("workers", {})))


@contextlib.contextmanager
def cluster_client(workers: int | None = None, scheduler: str | None = None, *,
                   announce: bool = True) -> Iterator[Any]:
    """A ``distributed.Client``: on a new ``LocalCluster`` of ``workers`` processes (one
    thread each; the sweep kernel uses the cores it is given), or on ``scheduler``."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:  # pragma: no cover - a dependency, but say so plainly
        raise ParameterError("Dask distributed is not installed (pip install distributed)") \
            from None
    quiet = logging.ERROR if logging.getLogger().level > logging.DEBUG else logging.DEBUG
    for name in ("distributed", "bokeh", "tornado"):  # distributed configures its own
        logging.getLogger(name).setLevel(quiet)
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except OSError as exc:
            raise ParameterError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") \
                from None
        cluster = None
    else:
        if workers is None or workers < 1:
            raise ParameterError(f"--workers must be at least 1, not {workers}")
        threads = worker_threads(workers)
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.CRITICAL,
                               env={"NUMBA_NUM_THREADS": str(threads),
                                    "OMP_NUM_THREADS": str(threads)})
        client = Client(cluster)
    if announce:
        print(f"Dask dashboard: {client.dashboard_link}", flush=True)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
