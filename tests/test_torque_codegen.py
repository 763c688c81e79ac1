"""The C backend at the torque level (x = (q, v), u = tau, dense A_i, B_i; TK_KINEMATIC 0).

(a) the generated kernels, the two dynamics kernels among them, equal their CasADi Functions at
    random inputs to 1e-12, and the dynamics kernels are the problem's semi-implicit ABA step and its
    Jacobians (the NumPy linearisation's A_i, B_i);
(b) the C solver repeats the NumPy solver iteration by iteration (test_codegen.assert_same_run,
    1e-9), unconstrained (panda_torque as Crocoddyl states it) and with the model's limits (joint
    windows, velocity rows on the state, effort rows on the control);
(c) the kinematic problems keep the specialised path; forced onto the general one (-DTK_KINEMATIC=0)
    they give the same run.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from support import assert_same_run, rel
from toolkit.codegen import KERNELS, CSolver, build_library
from toolkit.codegen.generate import is_kinematic
from toolkit.planner.ilqr import ProjectedILQR
from toolkit.planner.linearize import Linearizer
from toolkit.planner.methods import initial_path
from toolkit.problem.registry import load_problem

CASES = {"free": dict(T=0.5, dt=0.02), "limits": dict(T=0.5, dt=0.02, limits=True)}
_solved = {}


def solved(case):
    """panda_torque tracking its initial path, the path, and the NumPy planner's result."""
    if case not in _solved:
        problem = load_problem("panda_torque", **CASES[case])
        xs, us = initial_path(problem, "optimal-adapt")
        problem = problem.with_reference(xs, us)
        _solved[case] = problem, xs, us, ProjectedILQR(problem).solve(xs, us)
    return _solved[case]


def test_kernels_match_casadi():
    problem, xs, us, _ = solved("limits")
    lib = build_library(problem)
    assert set(lib.sources.functions) == set(KERNELS)
    rng = np.random.default_rng(5)
    for kernel in KERNELS:
        ref = lib.sources.functions[kernel]
        ext = ca.external(kernel, str(lib.path))
        for _ in range(3):
            args = [rng.normal(size=ref.numel_in(k)) for k in range(ref.n_in())]
            outs_c = ext(*args) if ext.n_out() > 1 else [ext(*args)]
            outs_r = ref(*args) if ref.n_out() > 1 else [ref(*args)]
            for a, b in zip(outs_c, outs_r):
                a, b = np.array(a), np.array(b)
                assert np.max(np.abs(a - b), initial=0.0) <= 1e-12 * max(1.0, np.max(np.abs(b), initial=0.0)), kernel
    # the dynamics kernels are the problem's step and the linearisation's A_i, B_i (row-major storage)
    f, jac = lib.sources.functions["tk_dynamics"], lib.sources.functions["tk_dynamics_jac"]
    model = Linearizer(problem)(xs, us)
    for i in (0, problem.N // 2, problem.N - 1):
        assert np.max(np.abs(np.array(f(xs[i], us[i])).ravel() - np.array(problem.dynamics(xs[i], us[i])).ravel())) == 0.0
        A, B = (np.array(o) for o in jac(xs[i], us[i]))
        assert np.max(np.abs(A.reshape(problem.nx, problem.nx).T - model.A[i])) <= 1e-12
        assert np.max(np.abs(B.reshape(problem.nu, problem.nx).T - model.B[i])) <= 1e-12


# "limits" takes an elastic QP step at iteration 0: its gains come from interior-point Newton systems
# at a gap of 1e-12 (row weights ~1 / gap), where the two backends' rounding (BLAS against the C
# loops) leaves K 1.6e-6 apart, and its line search takes second-order corrections (the rows of
# x_{i+1} are curved in (x_i, u_i) through the dynamics), which carry that difference into the
# steps; every decision of the 27 iterations is the same, the merits in between stay within 4e-7
# and the trajectories within 1e-8, the final cost within 1e-13
TOL = {"free": dict(rtol=1e-9), "limits": dict(rtol=1e-6, atol_violation=1e-8)}


@pytest.mark.parametrize("case", list(CASES))
def test_c_matches_numpy_iteration_by_iteration(case):
    problem, xs, us, p = solved(case)
    c = CSolver(problem).solve(xs, us)
    assert c.status == "converged"
    assert_same_run(c, p, **TOL[case])
    assert rel(c.cost, problem.cost(c.xs, c.us)) <= 1e-12
    assert abs(c.max_violation - problem.max_violation(c.xs, c.us)) <= 1e-12
    if case == "limits":
        assert problem.nc > 0 and np.isfinite(problem.control_limit).all()


def test_evaluate_counts_the_dynamics_defect():
    """tk_evaluate's violation includes |f(x_i, u_i) - x_{i+1}| through the generated ABA step."""
    problem, xs, us, _ = solved("free")
    solver = CSolver(problem)
    cost, violation = solver.evaluate(xs, us)
    assert rel(cost, problem.cost(xs, us)) <= 1e-12 and violation <= 1e-12
    broken = xs.copy()
    broken[5, 9] += 0.25  # a joint velocity off the step
    cost, violation = solver.evaluate(broken, us)
    assert abs(violation - problem.max_violation(broken, us)) <= 1e-12 and violation >= 0.25 - 1e-12


def test_structure_detection():
    assert is_kinematic(load_problem("fetch_reach", dt=0.01))
    assert not is_kinematic(load_problem("panda_torque", T=0.5, dt=0.02))
    lib = build_library(load_problem("fetch_reach", dt=0.01))
    assert "#define TK_KINEMATIC 1" in (lib.path.parent / "problem_config.h").read_text()


@pytest.fixture(scope="module")
def fetch_torque():
    problem = load_problem("fetch_torque_limited")
    xs, us = initial_path(problem, "optimal-adapt")
    problem = problem.with_reference(xs, us)
    return problem, xs, us, ProjectedILQR(problem).solve(xs, us)


def test_fetch_torque_limited_c_matches_numpy(fetch_torque):
    """The paper's constrained case at the torque level (pan window, efforts, velocity rows; 61 rows
    active at the start): the same run in C. This test found the projection cache reusing a stage's
    projection across models for window rows, whose E = C B_i changes with B_i at the torque level."""
    problem, xs, us, p = fetch_torque
    c = CSolver(problem).solve(xs, us)
    assert p.status == "converged" and max(h["active_rows"] for h in p.history) > 50
    assert_same_run(c, p)


@pytest.mark.parametrize("name", ["fetch_joint_limited", "panda_obstacle"])
def test_general_path_on_kinematic_problems(name):
    """-DTK_KINEMATIC=0 runs the dense path (A, B from the generated kernels) on a kinematic problem:
    the same run as NumPy, as the specialised path gives it."""
    from support import CASES as KINEMATIC, numpy_result, solved_problem

    problem, xs, us = solved_problem(name, **KINEMATIC[name])
    c = CSolver(problem, defines={"TK_KINEMATIC": 0}).solve(xs, us)
    assert "#define TK_KINEMATIC" in (CSolver(problem).library.path.parent / "problem_config.h").read_text()
    assert_same_run(c, numpy_result(name, **KINEMATIC[name]))


@pytest.mark.parametrize("dynamics", ["torque", "acceleration"])
@pytest.mark.parametrize("method", ["optimal-adapt", "optimal-lqr"])
def test_closed_loop_initial_path_in_c(dynamics, method):
    """The second-order initial paths rolled out by tk_closed_loop equal the NumPy rollout exactly
    (fetch_torque_limited's Adapt path asks 2.1x the pan's effort: the scaling into the efforts runs)."""
    problem = load_problem("fetch_torque_limited", dynamics=dynamics)
    solver = CSolver(problem)
    xs, us = initial_path(problem, method)
    xc, uc = initial_path(problem, method, loop=solver.adapt_loop, closed_loop=solver.closed_loop)
    assert np.array_equal(xs, xc) and np.array_equal(us, uc)
    assert np.all(np.abs(us) <= problem.control_limit)


def test_initial_rollout_fallback_and_failed_start():
    """The C core's counterpart of ProjectedILQR.solve's start: a clipped initial rollout that diverges
    is rolled out unclipped (the same run as NumPy after it), one that diverges both ways ends at once
    with status failed at x0 (finite numbers, as NumPy's)."""
    from support import open_loop_path
    from toolkit.planner.ilqr import ILQROptions

    problem = load_problem("fetch_torque_limited", T=1.0)
    xs, us = open_loop_path(problem)
    problem = problem.with_reference(xs, us)
    p = ProjectedILQR(problem).solve(xs, us)
    assert "initial_rollout" in p.info
    # its first two steps are elastic QP steps from a start 2.1x past the pan's effort (merit 5e4):
    # every decision the same, the merits of iterations 2-4 within 4e-8, the final cost within 1e-14
    c = CSolver(problem).solve(xs, us)
    assert_same_run(c, p, rtol=1e-7, atol_violation=1e-9)
    assert rel(c.cost, p.cost) <= 1e-12
    o = ILQROptions(clip_velocity=False)
    p = ProjectedILQR(problem, o).solve(xs, 1e6 * us)
    c = CSolver(problem, o).solve(xs, 1e6 * us)
    assert p.status == c.status == "failed" and c.iterations == 0
    assert np.array_equal(c.xs, p.xs) and np.array_equal(c.us, p.us) and np.all(np.isfinite(c.gains))
    assert rel(c.cost, p.cost) <= 1e-12 and abs(c.max_violation - p.max_violation) <= 1e-9 * p.max_violation
