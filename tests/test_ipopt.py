"""The Ipopt reference: an LQ oracle, and the constrained problems at dt = 0.01 s."""

import numpy as np
import pytest

import toolkit
from toolkit import Problem, Robot
from toolkit.problem.registry import load_problem


def scalar_riccati(a, c, dt, r, w_q, g, x0):
    """Per-joint LQ: min sum_i dt/2 (a_i (x_i - r)^2 + c u_i^2) + w_q/2 (x_N - g)^2, x+ = x + dt u."""
    N = a.size
    S, s = w_q, -w_q * g
    K, k = np.zeros(N), np.zeros(N)
    for i in reversed(range(N)):
        H, G, gv = dt * c + dt ** 2 * S, dt * S, dt * s
        K[i], k[i] = -G / H, -gv / H
        S, s = dt * a[i] + S - G ** 2 / H, -dt * a[i] * r + s + G * k[i]
    xs, us = [x0], []
    for i in range(N):
        us.append(K[i] * xs[-1] + k[i])
        xs.append(xs[-1] + dt * us[-1])
    return np.array(xs), np.array(us)


def test_linear_quadratic_case_equals_riccati():
    """Goal cost off (w_p0 = w_T = 0): the cost is quadratic in q, u; no constraint is active."""
    robot = Robot.load("fetch")
    q_goal = robot.home + np.array([0.05, -0.1, 0.1, -0.1, 0.2, 0.1, -0.2])
    pb = Problem(robot, goal=[0.81, -0.05, 0.80], T=1.0, dt=0.01, q_goal=q_goal, velocity_limits=False,
                 w_p0=0.0, w_T=0.0, w_q=10.0)
    res = toolkit.solve(pb, method="ipopt", ipopt={"tol": 1e-12})
    assert res.status == "converged"
    w = pb.weights
    a = w.w_x0 * (1 - pb.times[:-1] / pb.T) + w.w_xmin
    for j in range(pb.nq):
        xs, us = scalar_riccati(a, w.w_du + w.w_u, pb.dt, pb.q0[j], w.w_q, q_goal[j], pb.q0[j])
        assert np.max(np.abs(res.xs[:, j] - xs)) < 1e-6
        assert np.max(np.abs(res.us[:, j] - us)) < 1e-6


@pytest.mark.parametrize("name", ["fetch_joint_limited", "panda_obstacle"])
def test_constrained_problems_at_dt_10ms(name):
    pb = load_problem(name, dt=0.01)
    res = toolkit.solve(pb, method="ipopt")
    assert res.status == "converged", res.info
    assert res.xs.shape == (pb.N + 1, pb.nq) and res.us.shape == (pb.N, pb.nq)
    assert res.max_violation < 1e-6
    assert np.min(pb.clearances(res.xs[1:])) > -1e-6
    assert res.ee_error < 0.01
    assert res.cost == pytest.approx(pb.cost(res.xs, res.us))
    rows = pb.clearances(res.xs[1:])
    assert np.min(rows) < 1e-4, "the constraint should be active in this problem"


def test_ipopt_failure_is_a_status_with_the_iterate():
    pb = load_problem("fetch_reach", dt=0.01)
    res = toolkit.solve(pb, method="ipopt", ipopt={"max_iter": 2})
    assert res.status == "max_iterations"
    assert np.all(np.isfinite(res.xs)) and res.iterations == 2


def test_unknown_method_and_option():
    pb = load_problem("fetch_reach", dt=0.05)
    with pytest.raises(ValueError, match="unknown method 'magic'"):
        toolkit.solve(pb, method="magic")
    with pytest.raises(TypeError, match="unknown option"):
        toolkit.solve(pb, method="ipopt", tolerance=1)


def test_trust_radius_keeps_the_states_near_the_warm_start():
    """solve_ipopt(trust_radius=r): every state within r of the warm start's (the fuzz harness's
    local-minimum test); without it the same solve moves farther."""
    from toolkit.reference import solve_ipopt

    robot = Robot.load("fetch")
    pb = Problem(robot, goal=[0.81, -0.05, 0.80], T=0.5, dt=0.05)
    start = (pb.x_ref, pb.u_ref)
    free = solve_ipopt(pb, warm_start=start)
    boxed = solve_ipopt(pb, warm_start=start, trust_radius=0.01)
    assert free.status == "converged"
    # held within 0.01 rad of the start, the arm cannot reach the goal: converged there, the goal missed
    assert boxed.status == "goal_not_reached" and boxed.stationary
    assert np.max(np.abs(free.xs - pb.x_ref)) > 0.05
    assert np.max(np.abs(boxed.xs - pb.x_ref)) <= 0.01 + 1e-6  # Ipopt relaxes bounds by ~1e-8 (relative)
    assert boxed.cost > free.cost


@pytest.mark.parametrize("radius", (-0.1, float("nan"), float("inf"), "wide", [0.1, 0.2]))
def test_trust_radius_must_be_a_non_negative_number(radius):
    pb = Problem(Robot.load("fetch"), goal=[0.81, -0.05, 0.80], T=0.5, dt=0.05)
    with pytest.raises(ValueError, match="trust_radius must be"):
        toolkit.solve(pb, method="ipopt", trust_radius=radius)


def test_a_single_state_row_at_the_torque_level():
    """One state row alone (a floor under the hand, nr = 1) at the torque level: the mapped row
    Jacobian's nonzeros came out as a row beside the defects' columns and the transcription raised
    ("vertcat dimension mismatch"; the dynamics fuzz family's cases 7, 28, 31, 38). Ipopt and the
    NumPy planner now meet at the same optimum (1e-6 (1 + |J|))."""
    from toolkit import terms

    robot = Robot.load("panda")
    pb = Problem(robot, T=0.2, dt=0.02, q0=robot.home, dynamics="torque", model_limits=False,
                 velocity_limits=False, effort_limits=False)
    goal = np.array(robot.fk()(robot.home)[0]).ravel() + [0.05, 0.0, 0.0]
    pb.add_cost(terms.ee_position(goal), weight=1e2, stage="terminal")
    pb.add_cost(terms.control(), weight=1e-3)
    pb.add_constraint(lambda x: robot.fk()(x[:robot.nq])[0][2], lower=0.05, name="floor")
    planner = toolkit.solve(pb, backend="python")
    ipopt = toolkit.solve(planner.problem, method="ipopt", warm_start=planner.reference)
    assert ipopt.status == planner.status == "converged"
    assert abs(planner.cost - ipopt.cost) <= 1e-6 * (1 + abs(ipopt.cost))
