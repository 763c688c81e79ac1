"""Position IK (docs/method.md, 'The problem'): reaches reachable goals to 1e-6 m, reports the miss of others."""

import time

import numpy as np
import pytest

from toolkit import Robot
from toolkit.planner.ik import IKResult, solve_ik, unwind

GOAL = np.array([0.81, -0.05, 0.80])   # the paper's example goal
TOL = 1e-6


@pytest.fixture(scope="module")
def fetch():
    return Robot.load("fetch")


def _fk(robot, q):
    return np.array(robot.fk()(q)[0]).ravel()


def _random_goals(robot, n, seed):
    """FK of seeded random configurations inside the limits (continuous joints in [-pi, pi])."""
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    up = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    return [_fk(robot, rng.uniform(lo, up)) for _ in range(n)]


def test_fetch_example_goal(fetch):
    res = solve_ik(fetch, GOAL, fetch.home)
    assert isinstance(res, IKResult) and res.converged
    assert res.error < TOL
    assert np.linalg.norm(_fk(fetch, res.q) - GOAL) < TOL     # checked with the robot's own FK
    assert res.iterations <= 20
    t0 = time.perf_counter()
    for _ in range(10):
        solve_ik(fetch, GOAL, fetch.home)
    assert (time.perf_counter() - t0) / 10 < 0.02               # a few ms per solve


@pytest.mark.parametrize("name", ["fetch", "panda"])
def test_random_reachable_goals(name):
    robot = Robot.load(name)
    for goal in _random_goals(robot, 10, seed=1):
        res = solve_ik(robot, goal, robot.home)
        assert res.converged and res.error < TOL
        assert np.linalg.norm(_fk(robot, res.q) - goal) < TOL


def test_respect_limits_keeps_q_inside(fetch):
    for goal in _random_goals(fetch, 10, seed=2):
        res = solve_ik(fetch, goal, fetch.home, respect_limits=True)
        assert res.error < TOL
        assert np.all(res.q >= fetch.lower) and np.all(res.q <= fetch.upper)


def test_goal_at_start_and_small_step_stay_near_start(fetch):
    p0 = _fk(fetch, fetch.home)
    res = solve_ik(fetch, p0, fetch.home)
    assert res.iterations == 0 and np.array_equal(res.q, fetch.home)
    # a 1 cm move: the solution is close to the minimum-norm step |J^+ dp| (the pull keeps it there)
    dp = np.array([0.01, 0.0, 0.0])
    J = np.array(fetch.jacobian()(fetch.home))
    res = solve_ik(fetch, p0 + dp, fetch.home)
    assert res.error < TOL
    assert np.linalg.norm(res.q - fetch.home) < 1.1 * np.linalg.norm(np.linalg.pinv(J) @ dp)


def test_out_of_reach_goal_reports_the_miss_distance(fetch):
    far = np.array([3.0, 0.0, 1.0])
    # closest reachable point: on the sphere of radius 0.97845 m about the shoulder lift joint (stretched arm)
    p_lift = np.array(fetch.fk("shoulder_lift_joint")(np.zeros(fetch.nq))[0]).ravel()
    miss = np.linalg.norm(far - p_lift) - 0.97845
    with pytest.raises(ValueError, match=r"goal \(3, 0, 1\) m is out of reach of fetch: the closest "
                                         r"end-effector position found is 1\.8\d* m away") as info:
        solve_ik(fetch, far, fetch.home)
    assert info.value.result.error == pytest.approx(miss, abs=1e-3)
    res = solve_ik(fetch, far, fetch.home, strict=False)
    assert not res.converged
    assert res.error == pytest.approx(miss, abs=1e-3)
    assert np.linalg.norm(_fk(fetch, res.q) - far) == pytest.approx(res.error, abs=1e-12)


@pytest.mark.parametrize("kwargs, field", [
    (dict(p_goal=[np.nan, 0.0, 0.8]), "p_goal"),
    (dict(p_goal=[0.8, 0.0]), "p_goal"),
    (dict(q_start=np.full(7, np.nan)), "q_start"),
    (dict(q_start=np.zeros(6)), "q_start"),
    (dict(q_start=[0, 0, 0, 0, 0, np.inf, 0]), "q_start"),
    (dict(tol=0.0), "tol"),
    (dict(damping=-1.0), "damping"),
    (dict(pull=2.0), "pull"),
    (dict(max_iter=0), "max_iter"),
])
def test_bad_inputs_name_the_field(fetch, kwargs, field):
    args = dict(p_goal=GOAL, q_start=fetch.home)
    args.update(kwargs)
    p_goal, q_start = args.pop("p_goal"), args.pop("q_start")
    with pytest.raises(ValueError, match=field):
        solve_ik(fetch, p_goal, q_start, **args)


def test_start_outside_limits_is_refused_only_with_respect_limits(fetch):
    q = fetch.home.copy()
    q[0] = fetch.upper[0] + 0.5
    assert solve_ik(fetch, GOAL, q).converged
    with pytest.raises(ValueError, match="q_start is outside the joint limits.*shoulder_pan_joint"):
        solve_ik(fetch, GOAL, q, respect_limits=True)


def test_bounds_hold_and_continuous_joints_stay_near_the_start(fetch):
    lower = np.where(np.isfinite(fetch.lower), fetch.lower, -np.inf)
    upper = np.where(np.isfinite(fetch.upper), fetch.upper, np.inf)
    lower[0], upper[0] = -0.1, 0.1  # the paper's shoulder-pan window
    res = solve_ik(fetch, GOAL, fetch.home, respect_limits=True, lower=lower, upper=upper)
    assert res.converged and -0.1 <= res.q[0] <= 0.1
    for goal in _random_goals(fetch, 10, seed=3):
        res = solve_ik(fetch, goal, fetch.home)
        turns = fetch.continuous
        assert np.all(np.abs(res.q[turns] - fetch.home[turns]) <= np.pi + 1e-12)  # the equivalent angle nearest
        assert np.linalg.norm(_fk(fetch, res.q) - goal) < TOL


def test_unwind_takes_the_nearest_turn_inside_the_bounds():
    turn = np.array([True, True, False])
    q = np.array([7.0, 3.5, 7.0])
    # the continuous joints at the equivalent angle nearest q_start; the other joint untouched
    np.testing.assert_allclose(unwind(q, np.zeros(3), turn, np.full(3, -8.0), np.full(3, 8.0)),
                               [7.0 - 2 * np.pi, 3.5 - 2 * np.pi, 7.0])
    # the nearest (3.5 - 2 pi = -2.78) outside the bounds: one turn less, here none
    np.testing.assert_allclose(unwind(q, np.zeros(3), turn, np.full(3, -1.0), np.full(3, 8.0)),
                               [7.0 - 2 * np.pi, 3.5, 7.0])
    # without respect_limits the bounds do not count
    np.testing.assert_allclose(unwind(q, np.zeros(3), turn, np.full(3, -1.0), np.full(3, 8.0), respect_limits=False),
                               [7.0 - 2 * np.pi, 3.5 - 2 * np.pi, 7.0])


def test_a_problems_joint_goal_does_not_turn_continuous_joints_by_whole_turns():
    # A problem's joint goal has finite bounds on every joint, the travel vmax T of the horizon
    # (forearm roll: +-7.85 rad in 5 s), where the IK's answer was unwound only for infinite bounds:
    # this shelf goal (seed 0, goal 25) had its forearm roll at -6.58 rad and its wrist roll at
    # -7.54 rad (the same pose as -0.29 and -1.26 rad), and the Adapt path drove them there.
    from toolkit import scene

    problem = scene.make_problem([0.9096391773682666, -0.4123788383488397, 0.682152141092795], 0.01, "shelf")
    turns = problem.robot.continuous
    assert problem.joint_goal_info["reached"] and problem.joint_goal_info["clear"]
    assert np.all(np.abs(problem.q_goal[turns] - problem.q0[turns]) <= np.pi + 1e-12)


def test_accept_keeps_searching_and_reports(fetch):
    calls = []

    def never(q):
        calls.append(q)
        return False

    res = solve_ik(fetch, GOAL, fetch.home, accept=never, restarts=2)
    assert not res.accepted and res.converged and len(calls) == 3  # q_start, then both restarts
    res = solve_ik(fetch, GOAL, fetch.home, accept=lambda q: q[0] > 0.5, restarts=8)
    assert res.accepted == (res.q[0] > 0.5)


def test_bad_bounds_are_refused(fetch):
    with pytest.raises(ValueError, match="lower <= upper"):
        solve_ik(fetch, GOAL, fetch.home, respect_limits=True, lower=np.ones(7), upper=np.zeros(7))


def test_nearest_keeps_the_successful_restart_nearest_the_start():
    """nearest=True: where the run from q_start fails, every restart runs and the success nearest
    q_start is returned (the first success otherwise)."""
    import warnings

    warnings.simplefilter("ignore")
    fetch = Robot.load("fetch")
    goal = [-0.415, -0.289, 0.823]  # behind the robot: the run from home stops in a local minimum
    args = dict(respect_limits=True, strict=False)
    alone = solve_ik(fetch, goal, fetch.home, restarts=0, **args)
    first = solve_ik(fetch, goal, fetch.home, restarts=8, **args)
    near = solve_ik(fetch, goal, fetch.home, restarts=8, nearest=True, **args)
    assert not alone.converged and first.converged and near.converged
    assert np.linalg.norm(near.q - fetch.home) < np.linalg.norm(first.q - fetch.home) - 0.5  # 3.37 against 4.12 rad
    assert near.iterations > first.iterations  # every restart ran


@pytest.mark.parametrize("goal", [[0.5, 0.0, 0.4], [0.5, -0.05, 0.4]])
def test_the_ik_that_keeps_the_rows_ends_on_the_obstacle_closest_to_the_goal(goal):
    """A goal inside a 20 cm box (centre (0.5, 0, 0.4)): the IK that keeps the rows slides the hand's
    sphere (radius 6 cm) onto the box's -x face, the one it meets coming from q0, 16 cm from both goals
    (10 cm to the face, plus the sphere), its violation below 1e-10 m. A local search, as Ipopt from q0,
    which ends there too (the second goal's -y face, 11 cm, is not found). With the nullspace pull in
    every stage the second stopped 1.9e-5 m short (no step decreased the error once the damping had
    grown)."""
    from toolkit import Box, Problem, terms

    pb = Problem(Robot.load("panda"), T=1.0, dt=0.02)
    pb.add_cost(terms.ee_position(goal), weight=1e4, stage="terminal")
    pb.add_obstacle(Box(center=[0.5, 0.0, 0.4], size=[0.2, 0.2, 0.2]))
    lower, upper = pb._reach_box(pb.T)
    q, reached, error, clear = pb._ik_clear(*pb._ik_task(pb._frame_goals()), lower, upper)
    assert not reached and clear
    assert abs(error - 0.16) < 1e-8
    rows = np.array(pb.constraint_kinds) != "joint"
    assert pb.clearances(q)[rows].min() > -1e-10
