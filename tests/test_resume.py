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


def test_a_failing_trial_is_recorded_the_others_run_and_the_next_run_retries_it_once(tmp_path, capsys, monkeypatch):
    out = tmp_path / "rep"
    command = ["reproduce", "--goals", "1", "--methods", "adapt", "--workers", "1", "--out", str(out), "--json"]

    def run():
        assert main(command) == 0
        return json.loads(capsys.readouterr().out), json.loads((out / "results.json").read_text())

    monkeypatch.setenv("TOOLKIT_TRIAL_FAULT", "constrained/0/adapt")  # the engine's workers inherit it
    printed, result = run()
    assert (printed["meta"]["trials_run"], printed["meta"]["trials_failed"]) == (2, 1)
    assert [t["experiment"] for t in result["trials"]] == ["unconstrained"]
    assert (printed["summary"]["unconstrained"]["adapt"]["n"], printed["summary"]["unconstrained"]["adapt"]["failed"]) \
        == (1, 0)
    assert printed["summary"]["constrained"]["adapt"] == {"n": 0, "failed": 1}
    [failed] = result["failed_trials"]
    assert (failed["experiment"], failed["goal_index"], failed["method"], failed["attempts"]) == \
        ("constrained", 0, "adapt", 1)
    assert failed["error"].startswith("RuntimeError: TOOLKIT_TRIAL_FAULT")
    assert "Traceback" in failed["traceback"] and "in _task" in failed["traceback"]  # the worker's own
    assert "**Failed trials** (1" in (out / "results.md").read_text()

    printed, result = run()  # retried, fails again
    assert (printed["meta"]["trials_run"], printed["meta"]["trials_failed"]) == (1, 1)
    assert result["failed_trials"][0]["attempts"] == 2
    monkeypatch.delenv("TOOLKIT_TRIAL_FAULT")
    printed, result = run()  # failed twice: it stays failed, nothing runs
    assert (printed["meta"]["trials_run"], printed["meta"]["trials_failed"]) == (0, 1)
    lines = _lines(out / "trials.jsonl")
    assert sorted(("trial" in r, r["invocation"]) for r in lines) == [(False, 0), (False, 1), (True, 0)]
    run_file = json.loads((out / "run.json").read_text())
    assert [(i["ran"], i["failed"]) for i in run_file["invocations"]] == [(2, 1), (1, 1), (0, 0)]


def test_a_retried_trial_that_succeeds_counts_as_run(tmp_path, capsys, monkeypatch):
    out = tmp_path / "rep"
    command = ["reproduce", "--goals", "1", "--methods", "adapt", "--workers", "1", "--out", str(out), "--json"]
    monkeypatch.setenv("TOOLKIT_TRIAL_FAULT", "unconstrained/0/adapt")
    assert main(command) == 0
    assert json.loads(capsys.readouterr().out)["meta"]["trials_failed"] == 1
    monkeypatch.delenv("TOOLKIT_TRIAL_FAULT")
    assert main(command) == 0
    printed = json.loads(capsys.readouterr().out)
    assert (printed["meta"]["trials_run"], printed["meta"]["trials_failed"]) == (1, 0)
    assert printed["summary"]["unconstrained"]["adapt"]["n"] == 1
    assert json.loads((out / "results.json").read_text())["failed_trials"] == []


def test_a_line_cut_by_a_kill_is_dropped_and_the_next_starts_a_line(tmp_path):
    from toolkit.reproduce.journal import Journal

    lines = tmp_path / "trials.jsonl"
    lines.write_text(json.dumps({"invocation": 0, "trial": {"k": 1}}) + "\n" + '{"invocation": 0, "tri')
    journal = Journal(lines, tmp_path / "run.json", {"seed": 0}, key=lambda r: (r["k"],), field="trial")
    assert list(journal.results) == [(1,)]
    journal.begin(wanted=2, found=1)
    journal.add({"k": 2})
    assert [r["trial"]["k"] for r in _lines(lines)] == [1, 2]
