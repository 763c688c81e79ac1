"""OMPL RRT / EST baselines (toolkit.sampling): validity, limits, kinematics, reproducibility, bad input.

Seeded and short (budgets of 1-5 s; every run below stops at its first exact solution, well within
its budget: panda_obstacle RRT seed 13 needs ~0.5 s (OMPL 2.0.1) / ~0.8 s (1.7.0), the others
< 0.1 s on the development machine; RRT needs 1.5-7.5 s with most seeds on panda_obstacle).
EST needs OMPL Python bindings that expose ``ompl.geometric.EST``: the 1.7.0 wheel the project pins
does (the 2.0.0 / 2.0.1 wheels do not: ompl/ompl#1419), and a test checks that both planners are there.
"""

import math

import numpy as np
import pytest

from toolkit import Problem, Robot, Sphere
from toolkit.problem.registry import load_problem
from toolkit.sampling import (PLANNERS, available_planners, ompl_version,
                              plan_sampling, time_parametrize)

AVAILABLE = available_planners()
PLANNER_PARAMS = list(PLANNERS)


def test_both_planners_are_bound():
    assert set(AVAILABLE) == {"rrt", "est"}, f"ompl {ompl_version()} binds only {AVAILABLE}"

# between two states checked by OMPL (joint-space step <= resolution = 0.01 rad) a link sphere moves
# by at most ~ L * resolution with L ~ 1 m for these arms: sampled states may graze an obstacle by
# up to ~ L * resolution / 2 = 5 mm (measured: none does; the minimum sampled clearance is > 0)
SAMPLED_CLEARANCE_TOL = 5e-3


@pytest.fixture(scope="module")
def fetch_reach():
    return load_problem("fetch_reach", dt=0.01)


@pytest.fixture(scope="module")
def fetch_limited():
    return load_problem("fetch_joint_limited", dt=0.01)


@pytest.fixture(scope="module")
def panda():
    return load_problem("panda_obstacle", dt=0.01)


_CACHE = {}


def _plan(problem, planner, **kw):
    """Plans are cached per (problem, planner, options): several tests read the same run."""
    key = (id(problem), planner, tuple(sorted(kw.items())))
    if key not in _CACHE:
        _CACHE[key] = plan_sampling(problem, planner, **kw)
    return _CACHE[key]


# (budget, seed) per problem: seeds whose run solves quickly; the budget leaves a > 5x margin
PANDA_RUN = {"rrt": dict(time_budget=5.0, seed=13), "est": dict(time_budget=2.0, seed=0)}
FETCH_RUN = dict(time_budget=1.0, seed=0)


def _check_trajectory(problem, plan):
    xs, us, dt = plan.xs, plan.us, problem.dt
    assert xs.shape == (plan.K + 1, problem.nq) and us.shape == (plan.K, problem.nq)
    assert np.all(np.isfinite(xs)) and np.all(np.isfinite(us))
    np.testing.assert_array_equal(xs[0], problem.q0)
    np.testing.assert_array_equal(plan.waypoints[0], problem.q0)
    # kinematic consistency x_{i+1} = x_i + dt u_i and velocity limits (no tolerance on the limits)
    np.testing.assert_allclose(xs[1:], xs[:-1] + dt * us, rtol=0, atol=1e-12)
    assert np.all(np.abs(us) <= problem.velocity_limit)
    assert plan.duration == pytest.approx(plan.K * dt)
    assert plan.segment_durations.sum() == pytest.approx(plan.duration)
    # joint windows kept by every sample
    assert np.all(xs >= problem.lower - 1e-9) and np.all(xs <= problem.upper + 1e-9)
    # every waypoint is a state OMPL validated: all clearance rows >= 0
    assert np.min(problem.clearances(plan.waypoints)) >= 0
    # the sampled states: see SAMPLED_CLEARANCE_TOL
    rho = problem.clearances(xs)
    assert np.min(rho) >= -SAMPLED_CLEARANCE_TOL
    assert plan.min_clearance == pytest.approx(np.min(rho))
    # the path length is that of the waypoints
    assert plan.path_length == pytest.approx(np.sum(np.linalg.norm(np.diff(plan.waypoints, axis=0), axis=1)))
    # on the problem's horizon: the problem's own violation measure (clearances, limits, dynamics)
    if plan.K <= problem.N:
        xs_N, us_N = plan.padded(problem.N)
        assert problem.max_violation(xs_N, us_N) <= SAMPLED_CLEARANCE_TOL


def _check_solved(problem, plan):
    assert plan.solved and plan.exact and not plan.approximate
    assert plan.status == "Exact solution"
    np.testing.assert_allclose(plan.xs[-1], plan.q_goal, rtol=0, atol=1e-12)
    assert plan.goal_distance <= 1e-12
    assert problem.ee_error(plan.xs) < 1e-5
    assert plan.planning_time > 0 and plan.planning_time < plan.time_budget
    assert plan.n_states is None or plan.n_states >= 1
    assert plan.K >= 1 and len(plan.waypoints) >= 2


# -- solving ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("planner", PLANNER_PARAMS)
def test_fetch_reach(fetch_reach, planner):
    plan = _plan(fetch_reach, planner, **FETCH_RUN)
    assert plan.planner == planner and plan.goal_source == "problem"
    np.testing.assert_array_equal(plan.q_goal, fetch_reach.q_goal)
    _check_solved(fetch_reach, plan)
    _check_trajectory(fetch_reach, plan)


@pytest.mark.parametrize("planner", PLANNER_PARAMS)
def test_fetch_joint_limited_keeps_the_window(fetch_limited, planner):
    pb = fetch_limited
    k = pb.robot.joint_names.index("shoulder_pan_joint")
    assert pb.lower[k] <= pb.q_goal[k] <= pb.upper[k]  # the problem's IK goal lies inside the window...
    plan = _plan(pb, planner, **FETCH_RUN)
    assert plan.goal_source == "problem"  # ...so the planner takes it
    assert pb.lower[k] <= plan.q_goal[k] <= pb.upper[k]
    _check_solved(pb, plan)
    _check_trajectory(pb, plan)
    assert np.all(plan.xs[:, k] >= -0.1 - 1e-9) and np.all(plan.xs[:, k] <= 0.1 + 1e-9)
    assert np.min(pb.clearances(plan.xs)) >= -1e-9  # joint rows only: exact by convexity
    # the state space bounds: windows, continuous joints q0 +- pi
    lower, upper = plan.info["bounds"]
    for j in range(pb.nq):
        if np.isfinite(pb.lower[j]):
            assert lower[j] == pb.lower[j] and upper[j] == pb.upper[j]
        else:
            assert lower[j] <= pb.q0[j] - math.pi and upper[j] >= pb.q0[j] + math.pi


@pytest.mark.parametrize("planner", PLANNER_PARAMS)
def test_panda_obstacle_clearances(panda, planner):
    plan = _plan(panda, planner, **PANDA_RUN[planner])
    _check_solved(panda, plan)
    _check_trajectory(panda, plan)
    # the straight joint path collides: the planner really had to go around
    s = np.linspace(0.0, 1.0, 101)[:, None]
    assert np.min(panda.clearances(panda.q0 + s * (panda.q_goal - panda.q0))) < 0
    assert len(plan.waypoints) >= 3
    assert plan.path_length <= plan.info["raw_path_length"] + 1e-12  # shortcutting never lengthens


def test_shortcut_off_keeps_the_raw_path(fetch_reach):
    planner = AVAILABLE[0]
    plan = plan_sampling(fetch_reach, planner, time_budget=1.0, seed=1, shortcut=False)
    assert plan.simplification_time == 0.0
    np.testing.assert_array_equal(plan.waypoints[:len(plan.raw_waypoints)], plan.raw_waypoints)
    _check_solved(fetch_reach, plan)
    _check_trajectory(fetch_reach, plan)


@pytest.mark.parametrize("planner", PLANNER_PARAMS)
def test_goal_ball_is_completed_to_the_goal(fetch_reach, planner):
    # a wide goal ball and short extensions: RRT's tree stops inside the ball, short of the goal
    # (EST may land on the goal itself: it samples it with its goal bias)
    plan = plan_sampling(fetch_reach, planner, time_budget=2.0, seed=0, goal_tolerance=0.5, extension_range=0.2)
    reached = np.linalg.norm(plan.raw_waypoints[-1] - plan.q_goal)
    assert reached <= 0.5
    if planner == "rrt":
        assert reached > 0
    _check_solved(fetch_reach, plan)  # ...and the last straight motion takes the path to the goal
    _check_trajectory(fetch_reach, plan)


@pytest.mark.parametrize("planner", PLANNER_PARAMS)
def test_trapezoid_profile(fetch_limited, planner):
    linear = _plan(fetch_limited, planner, **FETCH_RUN)
    trap = _plan(fetch_limited, planner, profile="trapezoid", acceleration_limit=2.0, **FETCH_RUN)
    np.testing.assert_array_equal(trap.waypoints, linear.waypoints)
    _check_solved(fetch_limited, trap)
    _check_trajectory(fetch_limited, trap)
    assert trap.duration > linear.duration
    acc = np.diff(trap.us, axis=0) / fetch_limited.dt
    assert np.max(np.abs(acc)) <= 2.0 * (1 + 1e-6) + 1e-9  # rest-to-rest, within the acceleration limit
    np.testing.assert_allclose(trap.us[[0, -1]], 0.0, atol=2.0 * fetch_limited.dt)


# -- reproducibility ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("planner", PLANNER_PARAMS)
def test_same_seed_same_waypoints(panda, planner):
    first = _plan(panda, planner, **PANDA_RUN[planner])
    again = plan_sampling(panda, planner, **PANDA_RUN[planner])  # a fresh run, after other OMPL runs
    assert first.solved and again.solved  # both stopped at their first solution, not at the clock
    np.testing.assert_array_equal(again.raw_waypoints, first.raw_waypoints)
    np.testing.assert_array_equal(again.waypoints, first.waypoints)
    np.testing.assert_array_equal(again.xs, first.xs)
    assert again.n_states == first.n_states


@pytest.mark.parametrize("planner", PLANNER_PARAMS)
def test_other_seed_other_tree(fetch_reach, planner):
    runs = [plan_sampling(fetch_reach, planner, time_budget=1.0, seed=s, shortcut=False) for s in range(4)]
    assert all(r.solved for r in runs)
    trees = {(r.n_states, r.raw_waypoints.tobytes()) for r in runs}
    assert len(trees) > 1  # the seed reaches OMPL's sampling


# -- failures are reported, not raised ------------------------------------------------------------------
def test_budget_too_small_returns_unsolved(panda):
    for planner in AVAILABLE:
        plan = plan_sampling(panda, planner, time_budget=1e-6, seed=0)
        assert not plan.solved and not plan.exact
        assert plan.status in ("Timeout", "Approximate solution")
        if plan.approximate:  # the tree's state closest to the goal
            assert len(plan.waypoints) >= 2
        else:
            np.testing.assert_array_equal(plan.xs, panda.q0[None])
            assert plan.K == 0 and plan.us.shape == (0, panda.nq) and plan.duration == 0.0
        _check_trajectory(panda, plan)


def test_unreachable_goal_returns_approximate_path(panda):
    planner = AVAILABLE[0]
    plan = plan_sampling(panda, planner, time_budget=0.3, seed=0, q_goal=panda.upper + 0.1)  # outside the space
    assert not plan.solved and not plan.exact
    assert plan.goal_source == "given"
    assert plan.goal_distance > 0.1
    _check_trajectory(panda, plan)


def test_invalid_start_is_reported():
    robot = Robot.load("panda")
    home_ee = np.array([0.307, 0.0, 0.487])
    pb = Problem(robot, goal=[0.45, -0.35, 0.35], T=5.0, dt=0.01, obstacles=[Sphere(center=home_ee, radius=0.05)],
                 allow_infeasible_start=True)
    assert np.min(pb.clearances(pb.q0)) < 0
    for planner in AVAILABLE:
        plan = plan_sampling(pb, planner, time_budget=0.5)
        assert not plan.solved and "invalid start" in plan.status.lower()
        np.testing.assert_array_equal(plan.xs, pb.q0[None])


# -- bad input ---------------------------------------------------------------------------------------------
def test_unknown_planner_lists_the_known_ones(fetch_reach):
    with pytest.raises(ValueError, match="unknown planner 'prm'.*rrt, est"):
        plan_sampling(fetch_reach, "prm")
    with pytest.raises(ValueError, match="unknown planner"):
        plan_sampling(fetch_reach, None)


@pytest.mark.parametrize("budget", [0, -1.0, float("nan"), float("inf"), "soon"])
def test_bad_time_budget(fetch_reach, budget):
    with pytest.raises(ValueError, match="time_budget"):
        plan_sampling(fetch_reach, "rrt", time_budget=budget)


@pytest.mark.parametrize("kw, match", [(dict(seed=-1), "seed"), (dict(seed=1.5), "seed"),
                                       (dict(goal_tolerance=0), "goal_tolerance"),
                                       (dict(resolution=-0.1), "resolution"),
                                       (dict(profile="cubic"), "profile"),
                                       (dict(q_goal=[0.0, 1.0]), "q_goal")])
def test_bad_options(fetch_reach, kw, match):
    with pytest.raises(ValueError, match=match):
        plan_sampling(fetch_reach, AVAILABLE[0], time_budget=1.0, **kw)


def test_planner_names_are_case_insensitive(fetch_reach):
    plan = plan_sampling(fetch_reach, AVAILABLE[0].upper(), **FETCH_RUN)
    assert plan.planner == AVAILABLE[0] and plan.solved


# -- time parametrisation ---------------------------------------------------------------------------------
def test_time_parametrize_linear():
    W = np.array([[0.0, 0.0], [1.0, -0.5], [1.0, -0.5], [0.4, 0.5]])
    v = np.array([2.0, 0.5])
    xs, us, durations = time_parametrize(W, v, 0.01)
    # segment durations: max_j |dq_j| / v_j = max(0.5, 1.0) = 1.0 s and max(0.3, 2.0) = 2.0 s (repeat skipped)
    np.testing.assert_allclose(durations, [1.0, 2.0], atol=0.01 + 1e-12)
    assert len(xs) == 1 + round(durations.sum() / 0.01)
    for w in W:  # the waypoints are samples, exactly
        assert np.any(np.all(xs == w, axis=1))
    assert np.all(np.abs(us) <= v)
    np.testing.assert_allclose(xs[1:], xs[:-1] + 0.01 * us, rtol=0, atol=1e-14)
    assert np.max(np.abs(us[:, 1])) == pytest.approx(0.5, rel=1e-6)  # the slowest joint runs at its limit


def test_time_parametrize_degenerate_and_unlimited():
    xs, us, durations = time_parametrize([[0.3, 0.3]], [1.0, 1.0], 0.01)
    assert xs.shape == (1, 2) and us.shape == (0, 2) and durations.size == 0
    xs, us, _ = time_parametrize([[0.0], [1.0]], [np.inf], 0.01)  # no velocity limit: one step
    np.testing.assert_array_equal(xs, [[0.0], [1.0]])
    with pytest.raises(ValueError, match="velocity limits"):
        time_parametrize([[0.0], [1.0]], [0.0], 0.01)


def test_time_parametrize_trapezoid():
    xs, us, durations = time_parametrize([[0.0, 0.0], [2.0, 1.0]], [1.0, 1.0], 0.01, "trapezoid", 4.0)
    # path speed <= 1/2 and acceleration <= 4/2: t_acc = 0.25 s, cruise 1.75 s, total 2.25 s
    assert durations[0] == pytest.approx(2.25, abs=0.01 + 1e-12)
    assert np.all(np.abs(us) <= 1.0)
    assert np.max(np.abs(np.diff(us, axis=0))) / 0.01 <= 4.0 * (1 + 1e-9)
    np.testing.assert_array_equal(xs[-1], [2.0, 1.0])
