"""Where the trials run: Dask distributed, a local cluster by default or a scheduler's address.

Why Dask distributed (and not Ray): it is pure Python on PyPI (Ray brings a large compiled wheel,
its own object store and daemons), its ``LocalCluster`` of worker processes *is* its
local mode, so the same code runs on a laptop and on a cluster, and ``as_completed`` hands
each trial back the moment it ends, which is what streaming results to disk needs. A trial is a
plain function call of seconds (plan, execute, measure), so a task scheduler is all it takes: no
actors, no shared state.

On several machines (each with the toolkit installed, the same version)::

    dask scheduler --port 8786                  # on one machine, HOST
    dask worker tcp://HOST:8786 --nthreads 1    # on every machine, as many as it has cores
    toolkit reproduce --scheduler tcp://HOST:8786 ...

The workers are Dask's own, daemonic processes; the OMPL baselines' child process is forked without
multiprocessing (:func:`toolkit.sampling.ompl_planner._in_child`), so no worker option is needed.

The task function (and ``prepare``) go to the workers by cloudpickle, once per sweep: a module
registered with ``cloudpickle.register_pickle_by_value`` (a validation script imported by the
tests) then travels by value to workers that do not have it. (Dask itself would pickle a function
passed as an argument by reference.)

A task that raises does not end the sweep: its exception comes back as a :class:`TaskError` (the
worker's traceback as text) to ``on_error``, and the other tasks go on. So does a task whose worker
died under it (Dask gives up on it after its ``allowed-failures`` restarts).
"""

from __future__ import annotations

import logging
import os
import threading
import traceback
import uuid
from dataclasses import dataclass
from typing import Callable, Iterable


@dataclass
class TaskError:
    """What a task raised: ``error`` "Type: message", ``traceback`` the text where it was raised."""

    error: str
    traceback: str


def run_tasks(fn: Callable, tasks: Iterable[dict], on_result: Callable, on_error: Callable, workers: int = 2,
              scheduler: str | None = None, prepare: Callable | None = None) -> None:
    """Run ``fn(**task)`` for every task on the engine and call, in this process as each one ends (in
    completion order), ``on_result(task, value)`` or, if it raised, ``on_error(task, TaskError)``.
    ``prepare``: a function run once in every worker process before its first task (e.g. building
    compiled solvers into that machine's cache; a worker that joins later prepares too). An error of
    ``prepare`` is that task's error. KeyboardInterrupt cancels what is still queued."""
    tasks = list(tasks)
    if not tasks:
        return
    import cloudpickle
    from dask.distributed import Client, LocalCluster, as_completed

    if scheduler:
        client, cluster = Client(scheduler), None
    else:
        os.environ.setdefault("OMP_NUM_THREADS", "1")  # the workers inherit it: one thread per trial
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.ERROR)
        client = Client(cluster)
    sweep = (uuid.uuid4().hex, cloudpickle.dumps((fn, prepare)))
    try:
        futures = {client.submit(_call, sweep, task, pure=False): n for n, task in enumerate(tasks)}
        for future in as_completed(futures):
            task = tasks[futures[future]]
            if future.status == "error":  # not fn's exception (_call returns those): the worker died under it
                err = future.exception()
                on_error(task, TaskError(f"{type(err).__name__}: {err}",
                                         "".join(traceback.format_exception(err))))
            else:
                value = future.result()
                if isinstance(value, TaskError):
                    on_error(task, value)
                else:
                    on_result(task, value)
            future.release()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


_sweeps: dict = {}  # in a worker process: sweep token -> its task function, once its prepare has run here
_prepare_lock = threading.Lock()  # a worker of several threads prepares once


def _call(sweep: tuple, task: dict):
    """In a worker: load the sweep's function and prepare, once per process, then ``fn(**task)``, its
    exception returned as a TaskError (with this process's traceback, which a re-raised exception
    would not carry)."""
    try:
        token, payload = sweep
        with _prepare_lock:
            if token not in _sweeps:
                import cloudpickle

                fn, prepare = cloudpickle.loads(payload)
                if prepare is not None:
                    prepare()
                _sweeps[token] = fn
        return _sweeps[token](**task)  # the task's keywords kept apart from submit()'s own (key, priority, ...)
    except Exception as err:  # noqa: BLE001 - a failing task is a result of the sweep
        return TaskError(f"{type(err).__name__}: {err}", traceback.format_exc())
