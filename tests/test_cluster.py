"""The documented multi-machine path, on this machine: `dask scheduler`, two `dask worker` processes,
each with its own TOOLKIT_CACHE (as separate machines have), then `toolkit reproduce --scheduler`.

The workers are `dask worker`'s defaults (a nanny and a daemonic worker process): the OMPL
baselines' child must start there, and each worker builds the compiled solvers before its first trial.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from toolkit.cli import main

DASK = str(Path(sys.executable).with_name("dask"))  # the command of the environment the tests run in


def _start(command, log: Path, env=None) -> subprocess.Popen:
    with open(log, "wb") as f:  # its own session: the nanny and its worker process stop together
        return subprocess.Popen(command, stdout=f, stderr=subprocess.STDOUT, env=env, start_new_session=True)


def _stop(process: subprocess.Popen) -> None:
    """SIGTERM to the process group this test started, SIGKILL if it has not ended within 10 s."""
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()


@pytest.fixture
def dask_cluster(tmp_path):
    """(scheduler address, the two workers' cache folders) of a scheduler and two workers on 127.0.0.1."""
    from dask.distributed import Client

    scheduler_file = tmp_path / "scheduler.json"
    processes = []
    try:
        processes.append(_start([DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                 "--scheduler-file", str(scheduler_file)], tmp_path / "scheduler.log"))
        deadline = time.monotonic() + 60
        while not scheduler_file.exists() and processes[0].poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert scheduler_file.exists(), (tmp_path / "scheduler.log").read_text()
        address = json.loads(scheduler_file.read_text())["address"]
        caches = [tmp_path / f"cache{n}" for n in range(2)]
        for n, cache in enumerate(caches):
            env = {**os.environ, "TOOLKIT_CACHE": str(cache), "OMP_NUM_THREADS": "1"}
            processes.append(_start([DASK, "worker", address, "--nthreads", "1", "--host", "127.0.0.1",
                                     "--no-dashboard", "--name", f"worker{n}"], tmp_path / f"worker{n}.log", env))
        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=60)
        yield address, caches
    finally:
        for process in reversed(processes):
            _stop(process)


def test_reproduce_on_a_dask_scheduler_and_two_dask_workers(dask_cluster, tmp_path, capsys, monkeypatch):
    address, caches = dask_cluster
    client_cache = tmp_path / "client_cache"
    monkeypatch.setenv("TOOLKIT_CACHE", str(client_cache))  # the workers build, not this process
    out = tmp_path / "rep"
    # 2 goals x (Adapt, the C backend; RRT, OMPL's child) x 2 experiments = 8 trials
    assert main(["reproduce", "--goals", "2", "--methods", "adapt,rrt", "--scheduler", address, "--out", str(out),
                 "--json"]) == 0
    meta = json.loads(capsys.readouterr().out)["meta"]
    assert (meta["scheduler"], meta["trials_run"], meta["trials_failed"]) == (address, 8, 0)
    records = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    assert all("trial" in r for r in records), [r["failed"]["error"] for r in records if "failed" in r]
    keys = {(r["trial"]["experiment"], r["trial"]["goal_index"], r["trial"]["method"]) for r in records}
    assert len(records) == len(keys) == 8
    rrt = [r["trial"] for r in records if r["trial"]["method"] == "rrt"]
    assert len(rrt) == 4 and all(t["sampling_solved"] and t["sampling_states"] > 0 for t in rrt)
    # each worker built the same solvers into its own cache (Fetch's joints 0 and 1 have model limits:
    # their windows are runtime data of the one solver without windows)
    built = [{lib.parent.name for lib in cache.glob("codegen/*/libtk_ilqr.so")} for cache in caches]
    assert built[0] and built[0] == built[1], built
    assert not client_cache.exists()
