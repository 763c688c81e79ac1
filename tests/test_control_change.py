"""terms.control_change(): r = u_i - u_{i-1}, through the previous control remembered in the state.

The problem's state becomes x = (q, u_prev) with u_prev+ = u (Problem.n_memory); terms and
constraints still see x = q. Checked: the memory columns hold the previous control, the term smooths
the controls, NumPy planner vs Ipopt on the same statement (1e-6), the C backend (general path,
A = [[I, 0], [0, 0]], B = [[dt I], [I]]) vs NumPy iteration by iteration (1e-9). At the torque and
the acceleration level, x = (q, v, u_prev): the second-order initial path rolled out with the memory
(C = NumPy exactly), both methods vs Ipopt, C vs NumPy iteration by iteration.
"""

import numpy as np
import pytest

from support import CHANGE_WEIGHT, assert_same_run, panda_problem
from toolkit import Problem, Robot, terms
from toolkit.problem.registry import load_problem
from toolkit.codegen import CSolver
from toolkit.methods import plan
from toolkit.planner.ilqr import ProjectedILQR
from toolkit.planner.methods import initial_path
from toolkit.reference import solve_ipopt


@pytest.fixture(scope="module")
def solved():
    pb = panda_problem(change_weight=10.0, z_min=0.2)
    return pb, plan(pb, "optimal-adapt", backend="python")


def test_state_remembers_the_previous_control(solved):
    pb, r = solved
    assert (pb.nx, pb.nu, pb.n_memory, pb.nx_dynamics) == (14, 7, 7, 7) and not pb.kinematic
    assert r.status == "converged"
    assert np.array_equal(r.xs[0], np.r_[pb.q0, np.zeros(7)])
    assert np.array_equal(r.xs[1:, 7:], r.us)  # u_prev+ = u exactly
    assert np.max(np.abs(r.xs[1:, :7] - r.xs[:-1, :7] - pb.dt * r.us)) < 1e-15  # q+ = q + dt u
    assert pb.max_violation(r.xs, r.us) < 1e-6


def test_the_term_smooths_the_controls(solved):
    _, r = solved
    plain = plan(panda_problem(z_min=0.2), "optimal-adapt", backend="c")
    change = lambda us: np.abs(np.diff(np.vstack([np.zeros(7), us]), axis=0)).max()  # noqa: E731
    assert change(r.us) < 0.2 * change(plain.us)


def test_matches_ipopt(solved):
    _, r = solved
    ip = solve_ipopt(r.problem, warm_start=r.reference)
    assert ip.status == "converged" and abs(r.cost - ip.cost) <= 1e-6 * ip.cost


def test_c_matches_numpy_iteration_by_iteration():
    pb = panda_problem(change_weight=10.0, z_min=0.2)
    xs, us = initial_path(pb, "optimal-adapt")
    assert np.array_equal(xs[1:, 7:], us)
    solved = pb.with_reference(xs, us)
    p = ProjectedILQR(solved).solve(xs, us)
    assert max(h["active_rows"] for h in p.history) > 0  # the window rows are held
    assert_same_run(CSolver(solved).solve(xs, us), p)


def test_paper_problem_with_a_control_change_term():
    robot = Robot.load("fetch")
    pb = Problem(robot, goal=[0.81, -0.05, 0.80], T=2.0, dt=0.02)
    cost_before = len(pb.costs)
    pb.add_cost(terms.control_change(), weight=1.0)
    assert len(pb.costs) == cost_before + 1 and pb.nx == 2 * pb.nq
    r = plan(pb, "optimal-adapt")
    assert r.status == "converged" and r.ee_error < 1e-2


def torque_problem(dynamics="torque", change_weight=None):
    """panda_torque (its windows, velocity limits and efforts) over 0.5 s at dt = 10 ms; at the
    acceleration level the change of q'' is weighed less (its controls are 10-100 rad/s^2)."""
    pb = load_problem("panda_torque", T=0.5, dt=0.01, dynamics=dynamics, limits=True)
    if change_weight is not None:
        pb.add_cost(terms.control_change(), weight=change_weight)
    return pb


@pytest.mark.parametrize("dynamics", ["torque", "acceleration"])
def test_second_order_initial_path_remembers_the_controls(dynamics):
    pb = torque_problem(dynamics, CHANGE_WEIGHT[dynamics])
    assert (pb.nx, pb.nx_dynamics, pb.n_memory) == (21, 14, 7)
    xs, us = initial_path(pb, "optimal-adapt")
    assert np.array_equal(xs[0, 14:], pb.previous_control_at_start()) and np.array_equal(xs[1:, 14:], us)
    # the (q, v) columns are the rollout without the term: the memory does not enter the dynamics
    xp, up = initial_path(torque_problem(dynamics), "optimal-adapt")
    assert np.array_equal(xs[:, :14], xp) and np.array_equal(us, up)
    solver = CSolver(pb.with_reference(xs, us))
    xc, uc = initial_path(pb, "optimal-adapt", closed_loop=solver.closed_loop)
    assert np.array_equal(xc, xs) and np.array_equal(uc, us)


@pytest.mark.parametrize("dynamics", ["torque", "acceleration"])
@pytest.mark.parametrize("method", ["optimal-adapt", "optimal-lqr"])
def test_second_order_matches_ipopt(dynamics, method):
    pb = torque_problem(dynamics, CHANGE_WEIGHT[dynamics])
    r = plan(pb, method, backend="c")
    ip = solve_ipopt(r.problem, warm_start=(r.xs, r.us))
    assert r.status == "converged" and ip.status == "converged"
    # the planner's tol (1e-6) is relative to 1 + |Phi| (test_torque): measured 2.8e-7 .. 1.4e-6 of the cost
    assert abs(r.cost - ip.cost) <= 1e-6 * (1 + abs(ip.cost))
    assert np.array_equal(r.xs[1:, 14:], r.us) and r.max_violation < 1e-4


def test_torque_change_is_counted_from_the_holding_torque():
    """u_{-1} = RNEA(q0, 0, 0), the torque that held the arm at rest: the change of the first stage is
    what it adds to gravity (counted from 0, the term charged holding the arm up: max |dtau| rose
    from 2.6 to 5.7 N m at weight 1, the first torque pulled toward 0)."""
    pb = torque_problem(change_weight=10.0)
    hold = pb.previous_control_at_start()
    assert np.max(np.abs(hold - np.array(pb.robot.rnea()(pb.q0, np.zeros(7), np.zeros(7))).ravel())) == 0.0
    assert np.abs(hold).max() > 20  # the panda's elbow holds 22 N m at home
    change = lambda us: np.abs(np.diff(np.vstack([hold, us]), axis=0)).max()  # noqa: E731
    plain = plan(torque_problem(), "optimal-adapt", backend="c")
    smooth = plan(pb, "optimal-adapt", backend="c")
    # measured: 5.6 -> 0.88 N m per stage
    assert smooth.status == "converged" and change(smooth.us) < 0.25 * change(plain.us)


@pytest.mark.parametrize("dynamics", ["torque", "acceleration"])
def test_second_order_c_matches_numpy_iteration_by_iteration(dynamics):
    pb = torque_problem(dynamics, CHANGE_WEIGHT[dynamics])
    xs, us = initial_path(pb, "optimal-adapt")
    solved = pb.with_reference(xs, us)
    p = ProjectedILQR(solved).solve(xs, us)
    assert p.status == "converged"
    if dynamics == "torque":  # the efforts' rows are held (at the acceleration level none binds)
        assert max(h["active_rows"] for h in p.history) > 0
    # with every limit of the panda the elastic QP's Newton systems round apart between BLAS and the
    # C loops (test_torque_codegen.TOL["limits"]): every decision the same, merits within 1e-6
    assert_same_run(CSolver(solved).solve(xs, us), p, rtol=1e-6, atol_violation=1e-8)
