"""The one executor: runs a stage's tasks where its :class:`~holostream.params.Execution`
says (like Dask's own ``get_scheduler``), with progress.

- locally: Dask's threaded scheduler on a pool of ``threads`` threads that, on the way
  out (also on an error or Ctrl-C), waits for the tasks still running, so nothing writes
  after a stage ends;
- on a new ``LocalCluster`` of ``workers`` processes (one Dask thread each; the numba
  kernels get the cores shared out, :func:`worker_threads`), or on the running scheduler
  at ``scheduler``. ``memory_limit`` is each worker's ``memory_limit``; the stages plan
  their work within it, so distributed is told the limit but neither spills, pauses nor
  restarts workers (a paused worker holding a render chain's state would never resume).

:func:`run_graph` computes Dask delayed objects (gradient, classify, render);
:func:`run_each` runs one function per item (ingest, whose local run is serial and
in-process).
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from holostream.errors import ParameterError
from holostream.params import Execution
from holostream.progress import Progress

log = logging.getLogger("holostream")


def worker_threads(workers: int) -> int:
    """Numba threads of each worker of a local cluster of ``workers`` processes: the
    cores shared out."""
    return max(1, (os.cpu_count() or 1) // max(workers, 1))


def cluster_size(scheduler: str) -> int:
    """Worker processes of the running cluster at ``scheduler`` (at least one)."""
    with cluster_client(Execution(scheduler=scheduler), announce=False) as client:
        return max(1, len(client.scheduler_info().get("workers", {})))


def process_count(execution: Execution) -> int:
    """Processes a stage's tasks run in: 1 locally, else the cluster's workers."""
    if not execution.cluster:
        return 1
    if execution.workers is not None:
        return execution.workers
    assert execution.scheduler is not None
    return cluster_size(execution.scheduler)


@contextlib.contextmanager
def cluster_client(execution: Execution, *, announce: bool = True) -> Iterator[Any]:
    """A ``distributed.Client``: on a new ``LocalCluster`` of ``execution.workers``
    processes (one thread each), or on ``execution.scheduler``."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:  # pragma: no cover - a dependency, but say so plainly
        raise ParameterError("Dask distributed is not installed (pip install distributed)") \
            from None
    quiet = logging.ERROR if logging.getLogger().level > logging.DEBUG else logging.DEBUG
    for name in ("distributed", "bokeh", "tornado"):  # distributed configures its own
        logging.getLogger(name).setLevel(quiet)
    if execution.scheduler is not None:
        try:
            client = Client(execution.scheduler, timeout="10s")
        except OSError as exc:
            raise ParameterError(f"cannot reach the Dask scheduler at {execution.scheduler}: "
                                 f"{exc}") from None
        cluster = None
    else:
        workers = execution.workers
        if workers is None or workers < 1:
            raise ParameterError(f"--workers must be at least 1, not {workers}")
        import dask

        threads = worker_threads(workers)
        memory = {f"distributed.worker.memory.{k}": False
                  for k in ("target", "spill", "pause", "terminate")}
        with dask.config.set(memory):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=logging.CRITICAL,
                                   memory_limit=execution.memory_limit or "auto",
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


@contextlib.contextmanager
def local_pool(threads: int) -> Iterator[ThreadPoolExecutor]:
    """A thread pool for Dask's local scheduler that, on the way out (also on an error
    or Ctrl-C), waits for the tasks still running: nothing writes after a stage ends."""
    pool = ThreadPoolExecutor(threads)
    try:
        yield pool
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _counter(bar: Progress, units: Mapping[str, int]) -> Any:
    from dask.callbacks import Callback

    class Units(Callback):
        """Feeds ``bar`` with ``units[key]`` as each task finishes."""

        def _posttask(self, key: Any, result: Any, dsk: Any, state: Any, id: Any) -> None:
            n = units.get(str(key))
            if n:
                bar.update(n)

    return Units()


def run_graph(tasks: Sequence[Any], execution: Execution, bar: Progress, *,
              units: Mapping[str, int],
              cluster_units: Mapping[str, int] | None = None) -> list[Any]:
    """The values of ``tasks`` (Dask delayed objects; anything else is passed through),
    computed where ``execution`` says. Each finished task adds ``units[key]`` to ``bar``
    (on a cluster, each finished task of ``tasks`` adds ``cluster_units[key]``, default
    ``units``)."""
    import dask
    from dask.delayed import Delayed

    if not execution.cluster:
        import dask.threaded

        # the threaded scheduler itself, not its name: dask looks for a distributed
        # Client for a named scheduler, importing distributed (~0.25 s; perf notes)
        with _counter(bar, units), local_pool(execution.threads) as pool:
            return list(dask.compute(list(tasks), scheduler=dask.threaded.get,
                                     pool=pool)[0])
    from distributed import as_completed

    per_future = units if cluster_units is None else cluster_units
    delayed = [t for t in tasks if isinstance(t, Delayed)]
    with cluster_client(execution) as client:
        futures = client.compute(delayed)
        for fut in as_completed(futures):
            bar.update(per_future.get(str(fut.key), 0))
        results = iter(client.gather(futures))
    return [next(results) if isinstance(t, Delayed) else t for t in tasks]


def run_each(task: Callable[[int, int, Any], Any], items: Sequence[tuple[int, int]],
             execution: Execution, bar: Progress, *, name: str,
             before_local: Callable[[], None] | None = None) -> None:
    """``task(k0, k1, on_plane)`` for each item: here, in order, with ``on_plane`` the
    bar's update (after ``before_local``), or as one cluster task each (keys
    ``NAME-k0``), the bar advancing ``k1 - k0`` as each finishes."""
    if not items:
        return
    if not execution.cluster:
        if before_local is not None:
            before_local()
        for k0, k1 in items:
            task(k0, k1, bar.update)
        return
    from distributed import as_completed

    with cluster_client(execution) as client:
        futures = [client.submit(task, k0, k1, None, key=f"{name}-{k0}", pure=False)
                   for k0, k1 in items]
        sizes = {f.key: k1 - k0 for f, (k0, k1) in zip(futures, items, strict=True)}
        for fut in as_completed(futures):
            fut.result()  # raises the task's error here
            bar.update(sizes[fut.key])
