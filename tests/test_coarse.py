"""The coarse start (toolkit.planner.coarse): grid choice, restriction and prolongation, the coarse
problem, and that starting from the coarse solution ends at the fine problem's optimum, the same in
the C and NumPy backends."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from support import assert_same_run, rel
from toolkit.planner import coarse
from toolkit.methods import plan
from toolkit.problem.registry import load_problem


@pytest.mark.parametrize("N,dt,coarse_dt,expected", [
    (5000, 0.001, 0.01, 10),   # the headline grid: 500 coarse stages of 10 ms
    (5000, 0.001, 0.02, 20),
    (1001, 0.001, 0.01, 7),    # 1001 = 7 * 11 * 13: the largest divisor <= 10
    (1000, 0.005, 0.01, 2),
    (500, 0.01, 0.01, 1),      # already coarse
    (500, 0.02, 0.01, 1),
    (7, 0.001, 0.01, 1),       # prime, and f <= N / 2: no divisor left
    (5000, 0.001, 0.0, 1),
    (5000, 0.001, None, 1),
])
def test_factor(N, dt, coarse_dt, expected):
    assert coarse.factor(N, dt, coarse_dt) == expected


@pytest.mark.parametrize("bad", [-0.01, float("nan"), float("inf"), "0.01", True])
def test_factor_rejects_bad_coarse_dt(bad):
    with pytest.raises(ValueError, match="coarse_dt"):
        coarse.factor(5000, 0.001, bad)


def test_restrict_and_prolong():
    rng = np.random.default_rng(0)
    N, nq, f, dt = 60, 3, 4, 0.01
    q0, us = rng.normal(size=nq), rng.normal(size=(N, nq))
    xs = np.vstack([q0, q0 + np.cumsum(dt * us, axis=0)])
    xs_c, us_c = coarse.restrict(xs, us, f)
    assert xs_c.shape == (N // f + 1, nq) and us_c.shape == (N // f, nq)
    # the coarse path of x+ = x + f dt u passes through the fine path's knots
    assert np.allclose(np.vstack([q0, q0 + np.cumsum(f * dt * us_c, axis=0)]), xs_c, atol=1e-13, rtol=0)
    xs_f, us_f = coarse.prolong(q0, dt, us_c, f)
    assert us_f.shape == us.shape and np.array_equal(us_f[:f], np.tile(us_c[0], (f, 1)))
    assert np.allclose(xs_f[::f], xs_c, atol=1e-13, rtol=0)  # the prolonged path keeps the knots
    assert np.allclose(coarse.restrict(xs_f, us_f, f)[1], us_c, atol=1e-14, rtol=0)


def test_coarsened_problem():
    fine = load_problem("fetch_joint_limited", dt=0.002, w_T=2e3)
    rng = np.random.default_rng(1)
    fine = fine.with_reference(fine.x_ref + 0.01 * rng.normal(size=fine.x_ref.shape), rng.normal(size=fine.u_ref.shape))
    c = fine.coarsened(5)
    assert (c.N, c.T) == (fine.N // 5, fine.T) and c.dt == pytest.approx(0.01, rel=1e-15)
    assert dataclasses.asdict(c.weights) == dataclasses.asdict(fine.weights)
    for name in ("q0", "goal", "q_goal", "lower", "upper", "velocity_limit"):
        assert np.array_equal(getattr(c, name), getattr(fine, name)), name
    assert c.constraint_names == fine.constraint_names
    assert np.array_equal(c.x_ref, fine.x_ref[::5])
    assert np.allclose(c.u_ref, fine.u_ref.reshape(-1, 5, fine.nq).mean(axis=1), atol=1e-15)
    assert np.array_equal(c.stage_weights(), fine.stage_weights()[::5])  # the same weights at the knots, bitwise
    for bad in (0, 3, 2.0):
        with pytest.raises(ValueError, match="factor"):
            fine.coarsened(bad)


def test_coarse_start_reaches_the_fine_optimum():
    """fetch_joint_limited at dt = 2 ms (N = 2500, coarse grid 10 ms): the same optimum as the solve
    without the coarse start, to the stopping rule's tolerance (relative merit change 1e-6)."""
    problem = load_problem("fetch_joint_limited", dt=0.002)
    direct = plan(problem, coarse_dt=None)
    started = plan(problem)
    assert direct.status == started.status == "converged"
    assert "coarse_factor" not in direct.info
    info = started.info
    assert (info["coarse_factor"], info["coarse_N"], info["coarse_status"]) == (5, 500, "converged")
    assert info["coarse_iterations"] == len(info["coarse_history"]) > 0
    assert started.solve_time >= info["coarse_time_s"] + info["initial_path_time_s"]
    assert started.iterations < direct.iterations
    assert rel(started.cost, direct.cost) <= 1e-6
    assert started.max_violation <= 1e-6 and abs(started.ee_error - direct.ee_error) <= 1e-6
    assert np.max(np.abs(started.xs - direct.xs)) <= 1e-3  # rad (measured 1.7e-4)
    assert started.info["active_rows"] == direct.info["active_rows"]


def test_coarse_start_c_matches_numpy():
    """Both phases agree between the backends, iteration by iteration (dt = 5 ms, factor 2)."""
    problem = load_problem("fetch_joint_limited", dt=0.005)
    c = plan(problem, backend="c")
    p = plan(problem, backend="python")
    assert c.info["coarse_factor"] == p.info["coarse_factor"] == 2
    assert c.info["coarse_status"] == p.info["coarse_status"] == "converged"
    hc, hp = c.info["coarse_history"], p.info["coarse_history"]
    assert len(hc) == len(hp)
    for a, b in zip(hc, hp):
        assert (a["active_rows"], a["inner_solves"], a["step"]) == (b["active_rows"], b["inner_solves"], b["step"])
        assert rel(a["cost"], b["cost"]) <= 1e-9 and rel(a["merit"], b["merit"]) <= 1e-9
    assert rel(c.info["coarse_cost"], p.info["coarse_cost"]) <= 1e-9
    assert_same_run(c, p)
