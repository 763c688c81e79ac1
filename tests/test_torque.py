"""Torque- and acceleration-level problems (x = (q, v), u = tau or q̈): the NumPy planner against
Ipopt on the same statement, fetch_torque_limited (the paper's constrained case at the torque
level), the second-order initial paths, the planner's statuses on non-finite rollouts and
factorisations, and the plan executed with the planner's gains (toolkit.simulate.execute_policy)."""

import numpy as np
import pytest

from toolkit.methods import plan
from toolkit.planner import ilqr
from toolkit.planner.adapt import adapt_path
from toolkit.planner.ilqr import ProjectedILQR
from toolkit.planner.methods import double_integrator_lqr_gain, initial_path
from toolkit.problem.registry import load_problem
from toolkit.reference import solve_ipopt
from toolkit.simulate import execute_policy
from support import open_loop_path

PAN = (-0.1, 0.1)


def gap(result, reference):
    return abs(result.cost - reference.cost) / abs(reference.cost)


def defects(pb, xs, us):
    return np.max(np.abs(np.array(pb.dynamics.map(pb.N)(xs[:-1].T, us.T)).T - xs[1:]))


@pytest.fixture(scope="module")
def solved():
    pb = load_problem("panda_torque", T=0.5, dt=0.02)
    r = plan(pb, "optimal-adapt", backend="python")
    return pb, r, solve_ipopt(r.problem, warm_start=r.reference)


def test_panda_torque_matches_ipopt(solved):
    pb, r, ip = solved
    assert (pb.nx, pb.nu) == (14, 7)
    assert r.status == "converged" and ip.status == "converged"
    assert gap(r, ip) <= 1e-6
    # the semi-implicit step through the toolkit's ABA holds along the plan
    assert defects(pb, r.xs, r.us) < 1e-12 and np.array_equal(r.xs[0], pb.x0)


def test_same_cost_as_crocoddyl_on_the_plan(solved):
    croc = pytest.importorskip("crocoddyl", reason="crocoddyl is in the bench extra only")
    from toolkit import bench_crocoddyl

    pb, r, _ = solved
    problem = bench_crocoddyl.make_problem(pb.N, pb.dt, pb.q0, pb.params["goal"])
    assert croc is not None
    assert abs(bench_crocoddyl.cost_of(problem, r.xs, r.us) - r.cost) <= 1e-9 * r.cost


# -- fetch_torque_limited ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def fetch():
    pb = load_problem("fetch_torque_limited")
    r = plan(pb, "optimal-adapt", backend="python")
    return pb, r


def test_fetch_torque_limited_statement(fetch):
    pb, _ = fetch
    assert (pb.dynamics_kind, pb.N, pb.dt) == ("torque", 250, 0.02)
    np.testing.assert_array_equal(pb.control_limit, pb.robot.effort_limit)  # the URDF's efforts
    assert (pb.lower[0], pb.upper[0]) == PAN
    names = [c.name for c in pb.costs]
    assert "control" in names and pb.costs[names.index("control")].spec.name == "gravity_compensation"


def test_fetch_torque_limited_matches_ipopt_and_keeps_its_rows(fetch):
    pb, r = fetch
    assert r.status == "converged" and r.iterations <= 15
    ip = solve_ipopt(r.problem, warm_start=(r.xs, r.us))
    assert ip.status == "converged"
    assert gap(r, ip) <= 1e-6  # measured 5.8e-7
    # the pan window, the efforts and the velocity limits on the whole trajectory
    assert PAN[0] - 1e-6 <= r.xs[:, 0].min() and r.xs[:, 0].max() <= PAN[1] + 1e-6
    assert r.xs[:, 0].min() < PAN[0] + 1e-6  # and the window is active (held on an arc)
    assert np.all(np.abs(r.us) <= pb.control_limit)
    assert np.all(np.abs(r.xs[:, pb.nq:]) <= pb.velocity_limit + 1e-4)
    assert defects(pb, r.xs, r.us) < 1e-12 and r.max_violation < 1e-6
    assert np.all(np.isfinite(r.gains))


def test_second_order_initial_paths_keep_efforts_and_velocity_limits(fetch):
    pb, _ = fetch
    # the open-loop path of before (the kinematic Adapt path's torques by RNEA) asks 2.1x the pan's effort
    nq, dt, n = pb.nq, pb.dt, pb.N
    path = adapt_path(pb.robot, pb.q0, pb.q_goal, T=n * dt, dt=dt)
    v = np.vstack([np.zeros(nq), path.us])
    tau = np.array(pb.robot.rnea().map(n)(path.xs[:-1].T, v[:-1].T, (np.diff(v, axis=0) / dt).T)).T
    assert np.max(np.abs(tau[:, 0])) > 2 * pb.control_limit[0]
    for method in ("optimal-adapt", "optimal-lqr"):
        xs, us = initial_path(pb, method)
        assert defects(pb, xs, us) == 0.0  # a trajectory of the problem's own dynamics
        assert np.all(np.abs(us) <= pb.control_limit)
        assert np.all(np.abs(xs[:, nq:]) <= pb.velocity_limit * (1 + 1e-12))
        assert np.linalg.norm(pb.ee_positions(xs[-1:])[0] - pb.params["goal"]) < 0.05


def test_double_integrator_lqr_is_critically_damped():
    dt, T = 1e-3, 0.5
    kq, kv = double_integrator_lqr_gain(dt, T)
    assert kq == pytest.approx(1 / T ** 2, rel=1e-2) and kv == pytest.approx(2 / T, rel=1e-2)
    A = np.array([[1 - dt * dt * kq, dt - dt * dt * kv], [-dt * kq, 1 - dt * kv]])
    assert np.max(np.abs(np.linalg.eigvals(A))) < 1  # the closed loop of the semi-implicit step


def test_plan_tracked_with_the_planners_gains(fetch):
    pb, r = fetch
    lo, hi = pb.lower, pb.upper
    # on the plan's own discretisation the policy replays the plan
    replay = execute_policy(pb, r.xs, r.us, r.gains)
    assert np.max(np.abs(replay.state_error)) < 1e-9
    # a 1 ms plant (the 20 ms plan's step no longer matches it) from a start 0.01 rad off
    rng = np.random.default_rng(0)
    x0 = pb.x0 + np.r_[0.01 * rng.choice([-1.0, 1.0], pb.nq), np.zeros(pb.nq)]
    x0[0] = 0.0  # the pan starts on the plan (in the window)
    run = execute_policy(pb, r.xs, r.us, r.gains, dt_sim=1e-3, x0=x0)
    assert run.max_position_error < 0.03  # measured 0.026 rad (0.021 from the plan's start)
    assert np.max(np.abs(run.state_error[-1, :pb.nq])) < 2e-3
    assert run.window_violation(lo, hi) < 1e-3  # measured 2.6e-4 rad (the plan rides the window's edge)
    assert run.effort_ratio < 1 and not run.saturated.any()
    assert np.linalg.norm(pb.ee_positions(run.xs[-1:])[0] - pb.params["goal"]) < 1e-3  # measured 1.7e-5 m
    # without the gains the same plant diverges
    with pytest.raises(FloatingPointError):
        execute_policy(pb, r.xs, r.us, None, dt_sim=1e-3, x0=x0)


# -- statuses, never NaN, never an exception -------------------------------------------------------------

@pytest.fixture(scope="module")
def short():
    """fetch_torque_limited over 1 s (N = 50): the statuses' tests."""
    pb = load_problem("fetch_torque_limited", T=1.0)
    xs, us = open_loop_path(pb)
    return pb.with_reference(xs, us), xs, us


def finite(result):
    return all(np.all(np.isfinite(a)) for a in (result.xs, result.us, result.gains)) and np.isfinite(result.cost)


def test_diverging_clipped_rollout_falls_back_to_the_given_controls(short):
    pb, xs, us = short
    solver = ProjectedILQR(pb)
    assert not np.all(np.isfinite(solver.rollout(xs, us)[0]))  # clipped at the efforts: NaN
    r = solver.solve(xs, us)
    assert finite(r) and r.status in ("converged", "line_search_failed", "max_iterations")
    assert "initial_rollout" in r.info


def test_rollout_diverging_either_way_is_failed(short):
    pb, xs, us = short
    r = ProjectedILQR(pb, ilqr.ILQROptions(clip_velocity=False)).solve(xs, 1e6 * us)
    assert r.status == "failed" and finite(r) and "not finite" in r.info["error"]


def test_lq_factorisation_error_is_a_status(short, monkeypatch):
    pb, xs, us = short
    start = ProjectedILQR(pb, ilqr.ILQROptions(clip_velocity=False)).rollout(xs, us, np.zeros((pb.N, pb.nu, pb.nx)),
                                                                             np.zeros((pb.N, pb.nu)))

    def raises(*args, **kwargs):
        raise ValueError("array must not contain infs or NaNs")

    monkeypatch.setattr(ilqr, "solve_lq_regularised", raises)
    monkeypatch.setattr(ilqr.l1qp, "solve", raises)
    r = ProjectedILQR(pb, ilqr.ILQROptions(clip_velocity=False)).solve(xs, us)
    assert r.status == "line_search_failed" and finite(r) and "infs or NaNs" in r.info["error"]
    np.testing.assert_array_equal(r.xs, start[0])  # the best iterate: the start


def test_non_finite_model_is_a_status(short):
    pb, xs, us = short
    solver = ProjectedILQR(pb)
    linearize = solver.linearize

    def poisoned(xs_, us_):
        model = linearize(xs_, us_)
        model.B[3, 0, 0] = np.nan
        return model

    solver.linearize = poisoned
    r = solver.solve(*initial_path(pb, "optimal-adapt"))
    assert r.status == "line_search_failed" and finite(r) and r.info["error"] == "the local model is not finite"


# -- optimal-lqr and the acceleration level -----------------------------------------------------------------

@pytest.mark.parametrize("dynamics", ["torque", "acceleration"])
@pytest.mark.parametrize("method", ["optimal-adapt", "optimal-lqr"])
def test_both_methods_at_both_levels_match_ipopt(dynamics, method):
    pb = load_problem("panda_torque", T=0.5, dt=0.02, dynamics=dynamics, limits=True)
    r = plan(pb, method, backend="python")
    ip = solve_ipopt(r.problem, warm_start=(r.xs, r.us))
    assert r.status == "converged" and ip.status == "converged"
    # tol is relative to 1 + |Phi|: at the acceleration level the cost is 0.32
    assert abs(r.cost - ip.cost) <= 1e-6 * (1 + abs(ip.cost))
    assert np.all(np.abs(r.us) <= pb.control_limit) and r.max_violation < 1e-4


def test_panda_torque_at_1ms_matches_ipopt():
    """N = 1000, on the C backend (the NumPy run of the same iterations took 12.5 s; C = NumPy at the
    torque level is tests/test_torque_codegen.py's): 17 iterations at tol = 1e-7; at the default 1e-6
    it stops after 14 iterations 1.1e-6 above Ipopt (steps alternating alpha = 1 and 1/2, the last full
    step realising 13 % of its model's decrease)."""
    pb = load_problem("panda_torque", dt=0.001)
    assert pb.N == 1000
    r = plan(pb, "optimal-adapt", backend="c", tol=1e-7)
    ip = solve_ipopt(r.problem, warm_start=(r.xs, r.us))
    assert r.status == "converged" and ip.status == "converged"
    assert gap(r, ip) <= 1e-6


def test_an_initial_path_that_diverges_is_a_status():
    """Dynamics fuzz case 95 (tiago, torque level, the model's limits, a moving start, dt = 12 ms):
    the Adapt path's closed-loop rollout, its torques at the efforts, diverges (velocities 1e279 by
    stage 68); plan() raised from with_reference. Now status failed at x0, finite, the stage named;
    the LQR path of the same problem converges."""
    from validation import fuzz

    pb = fuzz.FAMILIES["dynamics"](0, 95).problem()
    r = plan(pb, "optimal-adapt", backend="python")
    assert r.status == "failed" and finite(r) and not r.success
    assert r.info["error"] == "the optimal-adapt initial path is not finite from stage 68"
    assert np.array_equal(r.xs, np.tile(pb.x0, (pb.N + 1, 1)))
    assert plan(pb, "optimal-lqr", backend="python").status == "converged"
