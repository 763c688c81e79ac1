"""toolkit.validate: the planner and Ipopt on the same problem, as a typed report with its JSON, each
side's set-up, solve and wall time apart and the speedup on both (the solve alone, the wall time)."""

import json
import re

import pytest

from toolkit import Result, validate
from toolkit.cli import main
from toolkit.problem.registry import load_problem
from toolkit.validate import Timing, ValidationReport

SMALL = ["--set", "T=0.5", "--set", "dt=0.025"]  # N = 20


@pytest.fixture(scope="module")
def report():
    return validate(load_problem("fetch_joint_limited", T=0.5, dt=0.025))


def test_the_report_holds_both_results_and_the_problem_they_solved(report):
    assert isinstance(report, ValidationReport)
    assert isinstance(report.planner, Result) and isinstance(report.ipopt, Result)
    assert report.planner.method == "optimal-adapt" and report.ipopt.method == "ipopt"
    assert report.problem is report.planner.problem  # the planner's reference path included
    assert report.planner.status == report.ipopt.status == "converged"
    assert abs(report.cost_gap) < 1e-4 and report.max_state_diff < 1e-2


def test_each_side_has_its_setup_solve_and_wall_time(report):
    planner, ipopt = report.planner_time, report.ipopt_time
    assert isinstance(planner, Timing) and isinstance(ipopt, Timing)
    assert planner.solve == report.planner.solve_time and ipopt.solve == report.ipopt.solve_time
    assert ipopt.setup == report.ipopt.info["build_time_s"] > 0  # the NLP's construction
    assert planner.setup > 0 and planner.wall == pytest.approx(planner.setup + planner.solve)
    assert ipopt.wall >= ipopt.setup + ipopt.solve  # both timed inside the call
    assert report.speedup_solve == pytest.approx(ipopt.solve / planner.solve)
    assert report.speedup_wall == pytest.approx(ipopt.wall / planner.wall)


def test_to_json_is_the_report_in_json(report):
    data = json.loads(json.dumps(report.to_json()))
    assert set(data) == {"planner", "ipopt", "cost_gap", "max_state_diff", "time", "speedup_solve", "speedup_wall"}
    assert data["planner"]["N"] == data["ipopt"]["N"] == 20
    assert data["time"] == {"planner": report.planner_time.to_json(), "ipopt": report.ipopt_time.to_json()}
    assert set(data["time"]["ipopt"]) == {"setup_s", "solve_s", "wall_s"}
    assert data["speedup_wall"] == report.speedup_wall and data["cost_gap"] == report.cost_gap


def test_the_cli_prints_setup_wall_time_and_both_speedups(capsys):
    assert main(["validate", "fetch_joint_limited", *SMALL]) == 0
    out = capsys.readouterr().out
    assert re.search(r"set-up \(s\) +\d+\.\d{3} +\d+\.\d{3}\n", out), out
    assert re.search(r"wall time \(s\) +\d+\.\d{3} +\d+\.\d{3}\n", out), out
    assert re.search(r"speedup t_ipopt/t_planner: \d+\.\dx on the solve alone, \d+\.\dx on the wall time with "
                     r"set-up \(planner: the joint goal, the code generation, its (compiled library found in the "
                     r"cache|library compiled \(first use\)); Ipopt: the NLP's construction\)", out), out
    assert main(["validate", "fetch_joint_limited", *SMALL, "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["problem"] == "fetch_joint_limited" and set(summary["time"]) == {"planner", "ipopt"}
    assert summary["speedup_solve"] > 0 and summary["speedup_wall"] > 0
