"""An interrupted `toolkit reproduce` resumes where it stopped: no finished trial runs twice."""

import json
import os
import signal
import subprocess
import sys
import time

from toolkit.cli import main


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def test_interrupted_run_resumes_without_running_a_trial_twice(tmp_path, capsys):
    out = tmp_path / "rep"
    # 12 goals x 2 methods x 2 experiments = 48 trials of about 0.3 s each on the engine's local cluster
    command = [sys.executable, "-m", "toolkit.cli", "reproduce", "--goals", "12", "--methods", "adapt,rrt",
               "--workers", "2", "--out", str(out), "--json"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    first = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while len(_lines(out / "trials.jsonl")) < 10 and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        first.send_signal(signal.SIGTERM)  # as `kill` (a background job ignores SIGINT, Ctrl-C)
        first.wait(timeout=120)
    finally:
        if first.poll() is None:
            os.killpg(first.pid, signal.SIGKILL)  # only the group of the process this test started
            first.wait()
    interrupted = _lines(out / "trials.jsonl")
    assert 10 <= len(interrupted) < 48, first.stderr.read().decode()[-2000:]
    assert first.returncode == 130  # it was stopped, not finished
    assert not (out / "results.json").exists()

    assert main(["reproduce", "--goals", "12", "--methods", "adapt,rrt", "--workers", "2", "--out", str(out),
                 "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    records = _lines(out / "trials.jsonl")
    keys = [(r["trial"]["experiment"], r["trial"]["goal_index"], r["trial"]["method"]) for r in records]
    assert len(keys) == len(set(keys)) == 48  # every trial once
    assert printed["meta"]["trials_found_on_disk"] == len(interrupted)
    assert printed["meta"]["trials_run"] == 48 - len(interrupted)
    assert [r["trial"] for r in records[:len(interrupted)]] == [r["trial"] for r in interrupted]  # kept as they were
    assert {r["invocation"] for r in records[len(interrupted):]} == {1}
    result = json.loads((out / "results.json").read_text())
    assert len(result["trials"]) == 48
    run = json.loads((out / "run.json").read_text())
    assert [(i["found_on_disk"], i["ran"], i["finished"]) for i in run["invocations"]] == \
        [(0, len(interrupted), False), (len(interrupted), 48 - len(interrupted), True)]

    # a finished folder: nothing runs again, the table is rewritten from the disk
    assert main(["reproduce", "--goals", "12", "--methods", "adapt,rrt", "--out", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["meta"]["trials_run"] == 0
    assert len(_lines(out / "trials.jsonl")) == 48


def test_a_folder_of_another_setting_is_refused(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["reproduce", "--goals", "1", "--methods", "adapt", "--out", str(out), "--json"]) == 0
    capsys.readouterr()
    assert main(["reproduce", "--goals", "1", "--methods", "adapt", "--seed", "1", "--out", str(out)]) == 2
    assert "holds trials of another setting: seed 0 (now 1)" in capsys.readouterr().err


def test_a_running_cluster_by_its_scheduler_address(tmp_path, capsys):
    """--scheduler ADDRESS: the trials run on that cluster's workers (here a one-worker cluster of
    this test), which first build the compiled solvers."""
    import dask
    from dask.distributed import LocalCluster

    with dask.config.set({"distributed.worker.daemon": False}):  # its worker forks OMPL's children
        cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0")
    try:
        out = tmp_path / "rep"
        assert main(["reproduce", "--goals", "2", "--methods", "adapt,est", "--scheduler", cluster.scheduler_address,
                     "--out", str(out), "--json"]) == 0
        meta = json.loads(capsys.readouterr().out)["meta"]
        assert meta["scheduler"] == cluster.scheduler_address and meta["trials_run"] == 8
        assert len(_lines(out / "trials.jsonl")) == 8
    finally:
        cluster.close()
