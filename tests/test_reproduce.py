"""`toolkit reproduce` on 3 goals: every method runs, the outputs are written, the windows hold."""

import json

import numpy as np
import pytest

from toolkit.cli import main
from toolkit.reproduce import make_goals
from toolkit.reproduce.experiments import EXAMPLE_GOAL, GOAL_BOX, METHODS


def test_goals_are_seeded_reachable_and_in_front():
    goals = make_goals(6, seed=3)
    np.testing.assert_array_equal(goals, make_goals(6, seed=3))
    np.testing.assert_array_equal(goals[0], EXAMPLE_GOAL)
    assert np.all((GOAL_BOX[:, 0] <= goals[1:]) & (goals[1:] <= GOAL_BOX[:, 1]))
    assert not np.array_equal(goals, make_goals(6, seed=4))


def test_reproduce_three_goals(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["reproduce", "--goals", "3", "--seed", "0", "--out", str(out), "--workers", "2", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    result = json.loads((out / "results.json").read_text())
    assert printed["summary"] == result["summary"]
    assert len(result["trials"]) == 3 * len(METHODS) * 2
    for name in ("results.md", "ee_xyz.png", "joint_errors.png", "restricted_joint.png", "performance.png"):
        assert (out / name).stat().st_size > 0, name
    table = (out / "results.md").read_text()
    assert "Optimal-Adapt" in table and "0.109" in table  # ours beside the paper's
    for experiment in ("unconstrained", "constrained"):
        assert set(result["summary"][experiment]) == set(METHODS)
    optimal = [t for t in result["trials"] if t["experiment"] == "constrained" and t["method"] == "optimal-adapt"]
    assert all(t["constraints_kept"] for t in optimal)
    assert all(t["window_violation"] <= 0.01 for t in optimal)
    # coal's judgement beside the count: the bundled Fetch on its link spheres, nothing to meet in free space
    assert all(t["judge_geometry"] == "spheres" and t["judge_min_distance"] is None for t in result["trials"])
    # the Adapt path ignores the windows: on the paper's example (joint 1 at +-0.1) it breaks it
    adapt0 = next(t for t in result["trials"] if t["experiment"] == "constrained" and t["method"] == "adapt"
                  and t["goal_index"] == 0)
    assert adapt0["window_violation"] > 0.1


def test_reproduce_bad_input():
    from toolkit.reproduce import reproduce

    with pytest.raises(ValueError, match="goals must be >= 1"):
        reproduce(goals=0)
    with pytest.raises(ValueError, match="unknown method"):
        reproduce(goals=1, methods=("magic",))
