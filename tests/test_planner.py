"""The paper's planner end to end (default backend: the generated C solver, itself checked against the
NumPy reference iteration by iteration in test_codegen.py), judged against Ipopt and the constraints.

Tolerances: joint windows 1e-6 rad in pin mode (docs/method.md, 'Stopping rule'); obstacles 1e-4 m (the iLQR's
obstacle tolerance; the rank cut of the projection merges nearly dependent sphere rows, which leaves
a least-squares residual of ~5e-5 m); goal within 1 cm; planner cost within 1% of Ipopt's optimum
on the same problem (the acceptance bound of the planner issue).
"""

import dataclasses

import numpy as np
import pytest

import toolkit
from toolkit import Result
from toolkit.problem.registry import load_problem
from toolkit.validate import validate
from toolkit.planner.ilqr import ILQROptions


@pytest.fixture(scope="module")
def joint_limited():
    return load_problem("fetch_joint_limited", dt=0.01)


@pytest.fixture(scope="module")
def joint_goal_outside():
    """fetch_joint_limited with the joint goal of the unrestricted arm (pan -0.76 rad, outside the
    +-0.1 window): the problem's own joint goal is now solved inside the windows (pan -0.096), where
    the optimum never reaches the window; this one pulls the arm against it, as the paper's case."""
    free = load_problem("fetch_joint_limited", dt=0.01, joint_limits={})
    return load_problem("fetch_joint_limited", dt=0.01, q_goal=free.q_goal)


def test_joint_limited_pin_mode_matches_ipopt(joint_goal_outside):
    report = validate(joint_goal_outside, method="optimal-adapt", constraint_mode="pin")
    res, pb = report.planner, report.problem
    assert res.status == "converged"
    assert res.iterations <= 10
    pan = res.xs[:, 0]
    assert pan.min() >= -0.1 - 1e-6 and pan.max() <= 0.1 + 1e-6
    assert np.min(pan) < -0.1 + 1e-6, "the window is active on this problem"
    assert res.ee_error < 0.01
    assert abs(report.cost_gap) < 0.01
    assert report.max_state_diff < 1e-2
    # the reference path the planner tracked is the Adapt path, and it breaks the window
    assert pb.x_ref[:, 0].min() < -0.3


def test_running_out_of_re_solves_is_not_convergence(joint_limited):
    """With one LQ solve per iteration the primal-dual rule cannot settle inside an iteration: the
    step is then the elastic QP's (one more solve) and its rows carry over, and "converged" must
    still mean the optimum of the default run (the active set it ends on is a KKT point), here to
    the solver's own tolerance, tol (1 + |J|), and 1e-3 rad on the path (the valley is flat: Ipopt's
    path differs from ours by 2e-4 rad)."""
    full = toolkit.solve(joint_limited, method="optimal-adapt")
    one = toolkit.solve(joint_limited, method="optimal-adapt", max_inner=1, max_iter=100)
    assert max(h["inner_solves"] for h in one.history) == 2
    assert one.status == "converged"
    assert abs(one.cost - full.cost) <= 1e-6 * (1 + full.cost)
    assert np.max(np.abs(one.xs - full.xs)) < 1e-3


@pytest.mark.parametrize("backend", ["c", "python"])
def test_an_elastic_step_at_zero_penalty_weight_is_no_certificate(joint_limited, backend):
    """w_h = 0 (allowed) with one LQ solve per iteration: the first step is the elastic QP's at
    w = 0, where no row constrains it. It used to return d = 0 with a zero bound, and the solve
    "converged" after one iteration at the initial path (cost 6.55, 64x the optimum)."""
    full = toolkit.solve(joint_limited, method="optimal-adapt")
    zero = toolkit.solve(joint_limited, method="optimal-adapt", backend=backend, w_h=0.0, max_inner=1, max_iter=100)
    assert zero.history[0]["penalty"] == 0.0 and zero.history[0]["inner_solves"] == 2
    assert zero.status == "converged"
    assert abs(zero.cost - full.cost) <= 1e-6 * (1 + full.cost)
    assert zero.max_violation <= 1e-6


def test_joint_limited_field_mode_stays_inside_the_band(joint_limited):
    res = toolkit.solve(joint_limited, method="optimal-adapt", constraint_mode="field")
    assert res.status == "converged"
    pan = res.xs[:, 0]
    assert pan.min() > -0.1 and pan.max() < 0.1
    # mode F settles at the band edge rho = rho_0 (0.02 rad): the limit is effectively tightened
    assert pan[-1] == pytest.approx(-0.08, abs=1e-3)
    assert res.ee_error < 0.01


def test_panda_obstacle_keeps_every_link_sphere_out():
    pb = load_problem("panda_obstacle", dt=0.01)
    res = toolkit.solve(pb, method="optimal-adapt")
    assert res.status == "converged"
    rho = res.problem.clearances(res.xs)
    obstacle_rows = np.array(res.problem.constraint_kinds) == "obstacle"
    assert rho[:, obstacle_rows].min() > -1e-4
    assert rho[:, ~obstacle_rows].min() > -1e-6
    # the Adapt path it started from goes through the obstacle
    assert res.problem.clearances(res.reference[0])[:, obstacle_rows].min() < -0.05
    assert res.ee_error < 0.01


@pytest.mark.parametrize("method", ["optimal-adapt", "optimal-lqr"])
def test_unconstrained_reach_converges_in_few_iterations(method):
    pb = load_problem("fetch_reach", dt=0.01)
    report = validate(pb, method=method)
    res = report.planner
    assert res.status == "converged" and res.iterations <= 6
    assert res.ee_error < 0.01
    assert abs(report.cost_gap) < 1e-4
    keys = {"iteration", "cost", "merit", "violation", "active_rows", "step", "regularization", "inner_solves",
            "predicted", "slope", "penalty"}
    assert all(keys <= set(h) for h in res.history)


def test_adapt_alone_is_the_initial_path():
    pb = load_problem("fetch_reach", dt=0.01)
    res = toolkit.solve(pb, method="adapt")
    assert res.iterations == 0
    np.testing.assert_array_equal(res.xs, res.reference[0])


def test_a_result_has_declared_fields_only():
    """The problem solved, the initial path and the gains are fields of Result (None where a method
    has none), and nothing else can be attached to a result at run time."""
    pb = load_problem("fetch_reach", T=0.5, dt=0.02)
    res = toolkit.solve(pb, method="optimal-adapt")
    assert {"problem", "reference", "gains"} <= {f.name for f in dataclasses.fields(Result)}
    assert res.problem.N == pb.N and np.array_equal(res.problem.x_ref, res.reference[0])
    assert res.gains.shape == (pb.N, pb.nu, pb.nx)
    ipopt = toolkit.solve(pb, method="ipopt")
    assert ipopt.problem is None and ipopt.reference is None and ipopt.gains is None
    with pytest.raises(AttributeError):
        res.attached = "no"


def test_statuses_never_nan():
    pb = load_problem("fetch_reach", dt=0.02)
    for options, status in [(dict(max_iter=1), "max_iterations"),
                            (dict(alpha_min=1.0, c1=0.9999), "line_search_failed")]:  # no step is good enough
        res = toolkit.solve(pb, method="optimal-adapt", **options)
        assert res.status == status, options
        assert np.all(np.isfinite(res.xs)) and np.all(np.isfinite(res.us)) and np.isfinite(res.cost)
    pb = load_problem("fetch_reach", dt=0.02, joint_limits={"shoulder_pan_joint": (0.05, 0.2)},
                      allow_infeasible_start=True)
    res = toolkit.solve(pb, method="optimal-adapt")
    assert res.status == "infeasible_start"
    assert np.all(np.isfinite(res.xs))
    # the pan joint moves at most v_max dt = 0.025 rad a step (its velocity rows): the first stages
    # cannot reach the window; from stage 3 on it holds
    assert res.xs[1, 0] == pytest.approx(pb.velocity_limit[0] * pb.dt)
    assert res.xs[3:, 0].min() >= 0.05 - 1e-6


def test_bad_planner_options():
    pb = load_problem("fetch_reach", dt=0.05)  # the Adapt model is unstable at this dt: options fail first
    with pytest.raises(ValueError, match="constraint_mode must be one of pin, field"):
        toolkit.solve(pb, method="optimal-adapt", constraint_mode="penalty")
    with pytest.raises(TypeError, match="unknown option"):
        toolkit.solve(pb, method="optimal-adapt", tolerance=1)
    with pytest.raises(ValueError, match="max_inner must be an integer, got 2.5"):
        toolkit.solve(pb, method="optimal-adapt", max_inner=2.5)
    with pytest.raises(ValueError, match="max_inner must be >= 1, got 0"):
        toolkit.solve(pb, method="optimal-adapt", max_inner=0)
    with pytest.raises(ValueError, match="tol must be a finite number, got nan"):
        toolkit.solve(pb, method="optimal-adapt", tol=float("nan"))
    with pytest.raises(ValueError, match="has backends c, python"):
        toolkit.solve(pb, method="optimal-adapt", backend="gpu")
    with pytest.raises(ValueError, match="estimated model unstable at dt = 0.05 s"):
        toolkit.solve(pb, method="optimal-adapt")


@pytest.mark.parametrize("options, field", [
    (dict(tol=-1e-6), "tol"), (dict(c1=1.0), "c1"), (dict(c1=0.0), "c1"), (dict(alpha_min=2.0), "alpha_min"),
    (dict(tau_rank=0.0), "tau_rank"), (dict(mu0=-1e-3), "mu0"), (dict(mu_min=1e-2), "mu0"),
    (dict(rho_0_joint=0.0), "rho_0_joint"), (dict(w_h=-1.0), "w_h"), (dict(tol=float("nan")), "tol")])
def test_options_out_of_range_name_the_field(options, field):
    with pytest.raises(ValueError, match=field):
        ILQROptions(**options)
