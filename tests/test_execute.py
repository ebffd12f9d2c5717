"""The executor seam: execution settings reach the scheduler they describe."""

from __future__ import annotations

import dask
import pytest

from holostream.errors import ParameterError
from holostream.execute import cluster_client, run_graph
from holostream.params import Execution
from holostream.progress import Progress


def test_memory_limit_reaches_the_local_cluster() -> None:
    limit = 300 << 20
    with cluster_client(Execution(workers=1, memory_limit=limit), announce=False) as client:
        workers = client.scheduler_info()["workers"].values()
        assert [w["memory_limit"] for w in workers] == [limit]
        assert [w["nthreads"] for w in workers] == [1]


def test_local_and_cluster_runs_agree_and_count_progress() -> None:
    tasks = [dask.delayed(pow, pure=True)(k, 2, dask_key_name=f"sq-{k}") for k in range(5)]
    units = {f"sq-{k}": k + 1 for k in range(5)}
    results = {}
    for ex in (Execution(threads=2), Execution(workers=2)):
        with Progress("t", 15, enabled=False) as bar:
            results[ex.cluster] = run_graph([*tasks, "passed"], ex, bar, units=units)
            assert bar.done == 15
    assert results[False] == results[True] == [0, 1, 4, 9, 16, "passed"]


def test_a_worker_count_is_not_a_thread_count() -> None:
    assert Execution(workers=4).tasks_per_process == 1
    assert Execution(threads=3).tasks_per_process == 3
    with pytest.raises(ParameterError, match="--workers must be at least 1"):
        Execution(workers=0)
