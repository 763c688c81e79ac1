"""Where the trials run: Dask distributed, a local cluster by default or a scheduler's address.

Why Dask distributed (and not Ray): it is pure Python on PyPI (Ray brings a large compiled wheel,
its own object store and daemons), its ``LocalCluster`` of worker processes *is* its
local mode, so the same code runs on a laptop and on a cluster (``dask scheduler`` / ``dask worker
tcp://HOST:8786`` on the machines, then ``--scheduler tcp://HOST:8786``), and ``as_completed`` hands
each trial back the moment it ends, which is what streaming results to disk needs. A trial is a
plain function call of seconds (plan, execute, measure), so a task scheduler is all it takes: no
actors, no shared state.

Worker processes are started non-daemonic: the OMPL baselines fork a child per plan
(:func:`toolkit.sampling.ompl_planner._in_child`), and a daemonic process may not have children.
"""

from __future__ import annotations

import logging
import os
from typing import Callable, Iterable


def run_tasks(fn: Callable, tasks: Iterable[dict], on_result: Callable, workers: int = 2,
              scheduler: str | None = None, prepare: Callable | None = None) -> None:
    """Run ``fn(**task)`` for every task on the engine and call ``on_result(task, value)`` in this
    process as each one ends (in completion order). ``prepare``: a function run once on every worker
    of a real cluster before the tasks (e.g. building compiled solvers into that machine's cache).
    An exception of a task is raised here; KeyboardInterrupt cancels what is still queued."""
    tasks = list(tasks)
    if not tasks:
        return
    import dask
    from dask.distributed import Client, LocalCluster, as_completed

    if scheduler:
        client, cluster = Client(scheduler), None
        if prepare is not None:
            client.run(prepare)
    else:
        os.environ.setdefault("OMP_NUM_THREADS", "1")  # the workers inherit it: one thread per trial
        with dask.config.set({"distributed.worker.daemon": False}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=logging.ERROR)
        client = Client(cluster)
    try:
        futures = {client.submit(_call, fn, task, pure=False): n for n, task in enumerate(tasks)}
        for future in as_completed(futures):
            value = future.result()
            on_result(tasks[futures[future]], value)
            future.release()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _call(fn, task: dict):
    return fn(**task)  # the task's keywords kept apart from submit()'s own (key, priority, ...)
