"""Honest outcomes (toolkit.outcome): a converged solve that misses its frame goal by more than
GOAL_TOLERANCE is ``goal_not_reached``, not success, in both planner backends and Ipopt, with the
distance and the rows that keep it away; a reached goal stays ``converged``; a problem without a
frame goal is not classified. Small panda problems (N = 50): each solve takes a fraction of a second
(the C builds a few seconds, cached)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import toolkit
from toolkit import Box, Problem, Robot, terms
from toolkit.cli import main
from toolkit.outcome import GOAL_TOLERANCE
from toolkit.reproduce import experiments

GOAL = [0.5, 0.0, 0.4]
FAR = [3.0, 0.0, 0.5]  # 3 m in front of the panda, far out of its reach


def reach(goal, box: bool = False, q_goal=None) -> Problem:
    """The README's own-terms reach on the panda, 1 s at 20 ms; with ``box`` a 20 cm box around the goal."""
    robot = Robot.load("panda")
    pb = Problem(robot, T=1.0, dt=0.02, q_goal=q_goal)
    pb.add_cost(terms.ee_position(goal), weight=1e4, stage="terminal")
    pb.add_cost(terms.control(), weight=1e-1)
    pb.add_cost(terms.posture(), weight=1e-2, stage="terminal")
    if box:
        pb.add_obstacle(Box(center=goal, size=[0.2, 0.2, 0.2]))
    return pb


def quiet(fn, *args, **kw):
    with warnings.catch_warnings():  # the joint goal's "cannot be reached" warning: expected here
        warnings.simplefilter("ignore", UserWarning)
        return fn(*args, **kw)


@pytest.fixture(scope="module")
def boxed():
    return {backend: quiet(toolkit.solve, quiet(reach, GOAL, box=True), backend=backend) for backend in ("python", "c")}


@pytest.mark.parametrize("backend", ["python", "c"])
def test_a_goal_inside_a_box_is_not_reached(boxed, backend):
    r = boxed[backend]
    goal = r.info["goal"]
    assert r.status == "goal_not_reached" and not r.success and r.stationary
    assert goal["solver_status"] == "converged"  # the stationary point is kept: only its label changed
    assert not goal["reached"] and goal["distance_m"] > GOAL_TOLERANCE
    assert abs(goal["distance_m"] - r.ee_error) < 1e-12
    # the rows that keep it away are link spheres against the box (obstacle 0), and the sentence says so
    assert goal["blocking_rows"] and all(n.endswith("~obstacle0") for n in goal["blocking_rows"])
    assert "the box at (0.5, 0, 0.4) keeps link sphere" in goal["explanation"]
    assert r.to_json()["goal"]["blocking_rows"] == goal["blocking_rows"]


def test_c_and_numpy_classify_the_box_alike(boxed):
    c, py = boxed["c"].info["goal"], boxed["python"].info["goal"]
    assert c["blocking_rows"] == py["blocking_rows"] and abs(c["distance_m"] - py["distance_m"]) < 1e-9


def test_ipopt_reports_the_box_goal_not_reached_too():
    r = quiet(toolkit.solve, quiet(reach, GOAL, box=True), method="ipopt")
    assert r.status == "goal_not_reached" and r.info["goal"]["distance_m"] > GOAL_TOLERANCE


@pytest.mark.parametrize("backend", ["python", "c"])
def test_an_unreachable_goal_3_m_away_is_not_reached(backend):
    robot = Robot.load("panda")
    r = toolkit.solve(reach(FAR, q_goal=robot.home), backend=backend)  # q_goal given: no IK to refuse it
    goal = r.info["goal"]
    assert r.status == "goal_not_reached" and not r.success
    assert goal["distance_m"] > 2.0 and goal["solver_status"] == "converged"
    assert "beyond the arm's reach" in goal["explanation"]


@pytest.mark.parametrize("backend", ["python", "c"])
def test_a_reachable_goal_stays_converged(backend):
    r = toolkit.solve(reach(GOAL), backend=backend)
    assert r.status == "converged" and r.success and r.info["goal"]["reached"]
    assert r.info["goal"]["distance_m"] < 1e-4 and r.info["goal"]["explanation"].endswith(": reached")


@pytest.mark.parametrize("backend", ["python", "c"])
def test_windows_that_keep_the_goal_away_are_named(backend):
    """A goal 2 rad round the base with the panda's three yaw joints held to +-0.1 rad: the windows
    (and the shoulder's model limit) that the motion toward the goal would cross are the blocking rows."""
    robot = Robot.load("panda")
    q = robot.home.copy()
    q[0] += 2.0
    goal = np.array(robot.fk()(q)[0]).ravel()
    windows = {name: (-0.1, 0.1) for name in ("panda_joint1", "panda_joint3", "panda_joint5")}
    pb = quiet(Problem, robot, T=1.0, dt=0.02, joint_limits=windows)
    pb.add_cost(terms.ee_position(goal), weight=1e4, stage="terminal")
    pb.add_cost(terms.control(), weight=1e-1)
    pb.add_cost(terms.posture(), weight=1e-2, stage="terminal")
    r = quiet(toolkit.solve, pb, backend=backend)
    goal = r.info["goal"]
    assert r.status == "goal_not_reached" and goal["distance_m"] > GOAL_TOLERANCE
    assert {"panda_joint1>=lower", "panda_joint3<=upper", "panda_joint5<=upper"} <= set(goal["blocking_rows"])
    assert "the window of panda_joint1 holds it at its lower bound (-0.1 rad)" in goal["explanation"]


def test_a_problem_without_a_frame_goal_is_not_classified():
    robot = Robot.load("panda")
    pb = Problem(robot, T=1.0, dt=0.02, q_goal=robot.home)
    pb.add_cost(terms.posture(robot.home + 0.2), weight=1e2, stage="terminal")  # a joint target, no frame goal
    pb.add_cost(terms.control(), weight=1e-1)
    r = toolkit.solve(pb, backend="python")
    assert pb.goal_check is None and "goal" not in r.info and r.status == "converged"


def test_a_goal_of_weight_zero_is_not_asked_for():
    robot = Robot.load("panda")
    pb = Problem(robot, T=1.0, dt=0.02, q_goal=robot.home)
    pb.add_cost(terms.ee_position(FAR), weight=0.0, stage="terminal")
    pb.add_cost(terms.control(), weight=1e-1)
    r = toolkit.solve(pb, backend="python")
    assert pb.goal_check is None and "goal" not in r.info and r.status == "converged"


def test_the_goal_check_follows_the_problem_terms():
    pb = reach(GOAL)
    first = pb.goal_check
    assert first is pb.goal_check  # built once
    pb.add_obstacle(Box(center=[0.3, 0.3, 0.3], size=[0.1, 0.1, 0.1]))
    assert pb.goal_check is not first and pb.goal_check.size1_out(2) == pb.nc  # rebuilt with the new rows


BOXED_FILE = """
from toolkit import Box, Problem, Robot, terms

def make_problem(**overrides):
    pb = Problem(Robot.load("panda"), T=1.0, dt=0.02)
    pb.add_cost(terms.ee_position(%r), weight=1e4, stage="terminal")
    pb.add_cost(terms.control(), weight=1e-1)
    pb.add_cost(terms.posture(), weight=1e-2, stage="terminal")
    pb.add_obstacle(Box(center=%r, size=[0.2, 0.2, 0.2]))
    return pb
""" % (GOAL, GOAL)


def test_the_cli_prints_the_miss_and_exits_1(tmp_path, capsys):
    path = tmp_path / "boxed.py"
    path.write_text(BOXED_FILE)
    code = quiet(main, ["solve", str(path), "--backend", "python"])
    out = capsys.readouterr().out
    assert code == 1 and "goal_not_reached" in out
    assert "goal not reached: the end effector ends" in out and "keeps link sphere" in out


def test_the_experiments_tolerance_is_the_outcome_tolerance():
    assert experiments.GOAL_TOLERANCE is GOAL_TOLERANCE


def test_pose_goal_rotation_counts():
    """A pose goal whose rotation is missed (its weight 1e-6: the position pulls 1e10 times harder) is
    not reached."""
    robot = Robot.load("panda")
    q = robot.home + np.array([0.3, 0.2, 0.0, -0.2, 0.0, 0.3, 0.0])
    p, R = (np.array(v) for v in robot.fk()(q))
    turned = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @ R  # 90 degrees about z
    pb = Problem(robot, T=1.0, dt=0.02, q_goal=q)
    pb.add_cost(terms.ee_position(p.ravel()), weight=1e4, stage="terminal")
    pb.add_cost(terms.ee_orientation(turned), weight=1e-6, stage="terminal")
    pb.add_cost(terms.control(), weight=1e-1)
    r = toolkit.solve(pb, backend="python")
    goal = r.info["goal"]
    assert r.status == "goal_not_reached" and goal["distance_m"] < 1e-3
    # the end's rotation is the posture the position pull leaves, about 90 degrees off the turned goal
    assert goal["rotation_error_rad"] > 1.0 and "rad from its goal rotation" in goal["explanation"]


def test_an_experiment_trial_of_a_goal_not_reached_plan_is_no_success(monkeypatch):
    """The experiments count a trial reached only if its plan does not say goal_not_reached: the same
    plan of the paper's example goal, its execution within GOAL_TOLERANCE, is a success as the planner
    labels it and no success relabelled (the label is all that differs)."""
    real = experiments.plan
    trials = {}
    for label in ("converged", "goal_not_reached"):
        def relabelled(*args, _label=label, **kw):
            r = real(*args, **kw)
            r.status = _label
            return r

        monkeypatch.setattr(experiments, "plan", relabelled)
        trials[label], _ = experiments.run_trial("unconstrained", 0, experiments.EXAMPLE_GOAL, "optimal-adapt",
                                                 dt=0.01, backend="c", restricted_joint=None, seed=0)
    ok, missed = trials["converged"], trials["goal_not_reached"]
    assert ok.final_error == missed.final_error <= GOAL_TOLERANCE
    assert ok.reached and ok.success and not missed.reached and not missed.success
