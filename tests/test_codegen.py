"""The generated C backend (toolkit.codegen) against CasADi and against the NumPy reference.

(a) every generated kernel equals its CasADi Function (and the problem's own Functions) at random
    inputs to 1e-12;
(b) the C solver repeats the NumPy solver iteration by iteration (same iterations, active-row
    counts and inner solves; cost, merit, predicted model decrease and penalty weight to 1e-9
    relative, the step exactly, the slope's sign; final xs and gains to 1e-9);
(c) statuses: converged, max_iterations, line_search_failed, infeasible_start.

Libraries are cached (``$TOOLKIT_CACHE`` or ``~/.cache/toolkit``), so only the first run compiles.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from toolkit.codegen import KERNELS, CSolver, build_library
from toolkit.planner.ilqr import ILQROptions, ProjectedILQR
from toolkit.planner.linearize import Linearizer
from toolkit.methods import plan
from toolkit.planner.methods import initial_path
from toolkit.problem.registry import load_problem
from support import CASES, assert_same_run, load_case, numpy_result, rel, solved_problem

# -- (a) kernels --------------------------------------------------------------------------------

def _random_inputs(f, rng):
    args = []
    for k in range(f.n_in()):
        name, n = f.name_in(k), f.numel_in(k)
        v = rng.uniform(0.1, 1.0, n) if name in ("sqrt_w",) else rng.normal(size=n)
        if name == "obstacles":  # (cx, cy, cz, r) columns, radius positive
            v = v.reshape(-1, 4)
            v[:, 3] = np.abs(v[:, 3]) * 0.1
            v = v.ravel()
        args.append(v)
    return args


@pytest.mark.parametrize("name,overrides", [("fetch_joint_limited", dict(dt=0.01)),
                                            ("panda_obstacle", dict(dt=0.02, T=3.0))])
def test_kernels_match_casadi(name, overrides):
    problem, _, _ = solved_problem(name, **overrides)
    lib = build_library(problem)
    rng = np.random.default_rng(1)
    assert set(lib.sources.functions) == set(KERNELS)
    for kernel in KERNELS:
        ref = lib.sources.functions[kernel]
        ext = ca.external(kernel, str(lib.path))
        assert (ext.n_in(), ext.n_out()) == (ref.n_in(), ref.n_out())
        for _ in range(5):
            args = _random_inputs(ref, rng)
            for a, b in zip(ext(*args) if ext.n_out() > 1 else [ext(*args)],
                            ref(*args) if ref.n_out() > 1 else [ref(*args)]):
                a, b = np.array(a), np.array(b)
                assert a.shape == b.shape
                assert np.max(np.abs(a - b), initial=0.0) <= 1e-12 * max(1.0, np.max(np.abs(b), initial=0.0)), kernel


@pytest.mark.parametrize("name,overrides", [("fetch_joint_limited", dict(dt=0.01)),
                                            ("panda_obstacle", dict(dt=0.02, T=3.0))])
def test_kernels_are_the_problem_functions(name, overrides):
    """The kernels' Functions reproduce the problem's Functions and the NumPy linearisation."""
    problem, xs_ref, us_ref = solved_problem(name, **overrides)
    funcs = build_library(problem).sources.functions
    rng = np.random.default_rng(2)
    xs = xs_ref + 0.05 * rng.normal(size=xs_ref.shape)
    us = us_ref + 0.05 * rng.normal(size=us_ref.shape)
    model = Linearizer(problem)(xs, us)
    sqrt_w = problem.stage_weights()
    nq = problem.nq

    def close(a, b):
        b = np.asarray(b, float)
        a = np.asarray(a, float).reshape(b.shape)
        assert np.max(np.abs(a - b), initial=0.0) <= 1e-12 * max(1.0, np.max(np.abs(b), initial=0.0))

    for i in rng.choice(problem.N, 6, replace=False):
        ins = (xs[i], us[i], problem.x_ref[i], problem.u_ref[i], sqrt_w[i], problem.param_data)
        l, q, Q, r, R, P = (np.array(o) for o in funcs["tk_stage_gn"](*ins))
        close(q.ravel(), model.q[i])
        close(Q.reshape(nq, nq).T, model.Q[i])  # the kernel's storage is row-major: CasADi sees M^T
        close(r.ravel(), model.r[i])
        close(R.reshape(nq, nq).T, model.R[i])
        close(P.reshape(nq, nq).T, model.P[i])
        close(l, problem.stage_cost(*ins))
        close(funcs["tk_stage_cost"](*ins), problem.stage_cost(*ins))
        cl = (xs[i], problem.lower, problem.upper, problem.obstacle_data, problem.param_data)
        rho, drho = (np.array(o) for o in funcs["tk_clearance_jac"](*cl))
        close(rho.ravel(), model.rho[i])
        close(drho.reshape(nq, problem.nc).T, model.drho[i])
        close(np.array(funcs["tk_clearance"](*cl)).ravel(), problem.clearance(*cl))
    phi, qN, QN, CN = (np.array(o) for o in funcs["tk_terminal_gn"](xs[-1], problem.param_data, problem.q_goal))
    close(qN.ravel(), model.q_terminal)
    close(QN.reshape(nq, nq).T, model.Q_terminal)  # Gauss-Newton (the Linearizer's default, no curvature)
    close(CN.reshape(nq, nq).T, np.array(Linearizer(problem).terminal(xs[-1], problem.param_data, problem.q_goal)[3]))
    close(funcs["tk_terminal_cost"](xs[-1], problem.param_data, problem.q_goal),
          problem.terminal_cost(xs[-1], problem.param_data, problem.q_goal))


# -- (b) C against NumPy, iteration by iteration -------------------------------------------------

@pytest.mark.parametrize("name", list(CASES))
def test_c_matches_numpy_iteration_by_iteration(name):
    problem, xs, us = solved_problem(name, **CASES[name])
    p = numpy_result(name, **CASES[name])
    solver = CSolver(problem)
    c = solver.solve(xs, us)
    assert_same_run(c, p)
    # the C core's own evaluation of the returned trajectory against the problem's Functions
    assert rel(c.cost, problem.cost(c.xs, c.us)) <= 1e-12
    assert abs(c.max_violation - problem.max_violation(c.xs, c.us)) <= 1e-15
    if name != "fetch_reach":
        assert max(h["active_rows"] for h in c.history) > 0  # the constrained path was exercised
    for key in ("time_linearize_s", "time_project_s", "time_backward_s", "time_forward_s", "build_time_s"):
        assert c.info[key] >= 0.0
    assert c.info["build_time_s"] == solver.build_time
    # the workspace is reused: a second solve repeats the first exactly
    c2 = solver.solve(xs, us)
    assert np.array_equal(c2.xs, c.xs) and np.array_equal(c2.gains, c.gains)
    assert [h["cost"] for h in c2.history] == [h["cost"] for h in c.history]


def test_field_mode_matches_numpy():
    """Mode F on the paper's case (its own joint goal: the band edge is active, about 270 rows)."""
    name, overrides = "fetch_joint_limited", dict(dt=0.01)
    problem, xs, us = solved_problem(name, **overrides)
    opts = (("constraint_mode", "field"),)
    p = numpy_result(name, options=opts, **overrides)
    assert max(h["active_rows"] for h in p.history) > 0
    c = CSolver(problem, ILQROptions(**dict(opts))).solve(xs, us)
    assert_same_run(c, p)


def test_terminal_curvature_matches_numpy():
    """curvature="on": Q_N gets the positive part of the terminal residual's curvature (the C core's
    convexify against linearize.convexify)."""
    name, opts = "fetch_joint_limited", (("curvature", "on"),)
    problem, xs, us = solved_problem(name, **CASES[name])
    p = numpy_result(name, options=opts, **CASES[name])
    assert p.status == "converged"
    assert_same_run(CSolver(problem, ILQROptions(**dict(opts))).solve(xs, us), p)


def test_generic_structure_paths_match_numpy():
    """The core compiled without the structure shortcuts (P = 0, constant / diagonal R) agrees too."""
    name = "fetch_joint_limited"
    problem, xs, us = solved_problem(name, **CASES[name])
    solver = CSolver(problem, defines={"TK_P_ZERO": 0, "TK_R_CONST": 0, "TK_R_DIAG": 0})
    assert solver._lib.tk_config_p_zero() == 0
    assert_same_run(solver.solve(xs, us), numpy_result(name, **CASES[name]))


def _coupled_cost(problem):
    """The problem with extra stage residuals coupling u and x: P != 0, R non-diagonal and non-constant."""
    other = problem.with_reference(problem.x_ref, problem.u_ref)
    nq, dt = problem.nq, problem.dt
    x, u, x_ref, u_ref = (ca.SX.sym(n, nq) for n in ("x", "u", "x_ref", "u_ref"))
    sqrt_w, p = ca.SX.sym("sqrt_w", 2), ca.SX.sym("p", problem.n_params)  # the goal, then the weights
    ins, names = [x, u, x_ref, u_ref, sqrt_w, p], ["x", "u", "x_ref", "u_ref", "sqrt_w", "p"]
    r = ca.vertcat(problem.stage_residual(*ins),
                   np.sqrt(dt) * 0.3 * (u[0] + u[1] - x[2]), np.sqrt(dt) * 0.2 * u[0] * x[1])
    other.stage_residual = ca.Function("stage_residual", ins, [r], names, ["r"])
    other.stage_cost = ca.Function("stage_cost", ins, [0.5 * ca.sumsqr(r)], names, ["l"])
    return other


def test_coupled_stage_cost_matches_numpy():
    """A stage cost with P != 0 and a state-dependent, non-diagonal R takes the generic paths."""
    base, xs, us = solved_problem("fetch_joint_limited", **CASES["fetch_joint_limited"])
    problem = _coupled_cost(base)
    solver = CSolver(problem, ILQROptions(max_iter=4))
    structure = solver.library.sources.structure
    assert not structure["p_zero"] and not structure["r_const"] and not structure["r_diag"]
    p = ProjectedILQR(problem, ILQROptions(max_iter=4)).solve(xs, us)
    assert max(h["active_rows"] for h in p.history) > 0
    assert_same_run(solver.solve(xs, us), p)


@pytest.mark.slow
def test_panda_obstacle_full_horizon():
    overrides = dict(dt=0.02)
    problem, xs, us = solved_problem("panda_obstacle", **overrides)
    assert_same_run(CSolver(problem).solve(xs, us), numpy_result("panda_obstacle", **overrides))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["fetch_reach", "fetch_joint_limited"])
def test_c_matches_numpy_at_1ms(name):
    """The paper's dt = 1 ms (N = 5000); the NumPy run takes minutes."""
    overrides = dict(dt=0.001)
    problem, xs, us = solved_problem(name, **overrides)
    assert_same_run(CSolver(problem).solve(xs, us), numpy_result(name, **overrides))


# -- (c) statuses --------------------------------------------------------------------------------

@pytest.mark.parametrize("options,status", [
    (dict(max_iter=1), "max_iterations"),
    (dict(max_iter=0), "max_iterations"),
    # only the full step is tried, it does not decrease the merit by 90% of its slope, and no retry
    (dict(alpha_min=1.0, c1=0.9, max_mu_increases=0), "line_search_failed"),
    (dict(), "converged"),
])
def test_statuses(options, status):
    name = "fetch_joint_limited"
    problem, xs, us = solved_problem(name, **CASES[name])
    p = numpy_result(name, options=tuple(options.items()), **CASES[name])
    c = CSolver(problem, ILQROptions(**options)).solve(xs, us)
    assert p.status == status
    assert_same_run(c, p)
    if options.get("max_iter") == 0:
        assert c.iterations == 0 and not np.any(c.gains)


def test_infeasible_start():
    base = load_problem("fetch_joint_limited", dt=0.01)
    q0 = base.q0.copy()
    q0[0] = 0.12  # shoulder pan outside its +-0.1 window
    problem = load_problem("fetch_joint_limited", dt=0.01, q0=q0, allow_infeasible_start=True)
    xs_ref, us_ref = initial_path(problem, "optimal-adapt")
    problem = problem.with_reference(xs_ref, us_ref)
    options = ILQROptions(max_iter=1)
    p = ProjectedILQR(problem, options).solve(xs_ref, us_ref)
    c = CSolver(problem, options).solve(xs_ref, us_ref)
    assert p.status == "infeasible_start"
    assert_same_run(c, p)


# -- the in-process library memo ------------------------------------------------------------------

def test_library_reused_without_generating_again(monkeypatch):
    """A problem with the same Functions, dimensions and dt reuses the library built before in this
    process (no code generation); other defines, or changed Functions, are built (or found) anew."""
    from toolkit.codegen import build as build_module

    problem, _, _ = solved_problem("fetch_joint_limited", **CASES["fetch_joint_limited"])
    first = build_library(problem)
    same = load_case("fetch_joint_limited", **CASES["fetch_joint_limited"])  # another instance
    calls = []
    real = build_module.gen.generate
    monkeypatch.setattr(build_module.gen, "generate", lambda *a, **k: calls.append(1) or real(*a, **k))
    again = build_library(same)
    assert calls == [] and again.path == first.path and again.cached and again.compile_time == 0.0
    # no false sharing (these may have been built earlier in the session: only their paths are checked)
    assert build_library(same, defines={"TK_P_ZERO": 0}).path != first.path
    assert build_library(_coupled_cost(same)).path != first.path
    assert build_library(load_problem("fetch_joint_limited", dt=0.02)).path != first.path


# -- the plan() hook -----------------------------------------------------------------------------

def test_plan_backend_c():
    problem = load_problem("fetch_reach", dt=0.01)
    c = plan(problem, "optimal-adapt", backend="c")
    p = plan(problem, "optimal-adapt", backend="python")
    assert c.backend == "c" and c.method == "optimal-adapt" and "initial_path_time_s" in c.info
    assert_same_run(c, p)
    with pytest.raises(ValueError, match="backend"):
        plan(problem, "optimal-adapt", backend="fortran")


@pytest.mark.parametrize("name", ["fetch_joint_limited", "panda_obstacle"])
def test_evaluate_matches_problem(name):
    """CSolver.evaluate (the C kernels) against Problem.cost and Problem.max_violation, on a seeded
    trajectory that breaks windows, velocity limits and the dynamics."""
    problem, xs, us = solved_problem(name, **CASES[name])
    rng = np.random.default_rng(3)
    xs2 = xs + 0.3 * rng.normal(size=xs.shape)
    us2 = us + 3.0 * rng.normal(size=us.shape)
    solver = CSolver(problem)
    for a, b in ((xs, us), (xs2, us2)):
        cost, violation = solver.evaluate(a, b)
        assert rel(cost, problem.cost(a, b)) <= 1e-12
        assert abs(violation - problem.max_violation(a, b)) <= 1e-12 * max(1.0, violation)
    assert solver.evaluate(xs2, us2)[1] > 0.1
    with pytest.raises(ValueError, match="shapes"):
        solver.evaluate(xs[:-1], us)


def test_adapt_method_runs_the_c_loop():
    """method="adapt" with the C backend uses the library's Adapt loop (as Optimal-Adapt does)."""
    problem = load_problem("fetch_joint_limited", dt=0.01)
    c = plan(problem, "adapt", backend="c")
    p = plan(problem, "adapt", backend="python")
    assert (c.backend, p.backend) == ("c", "python") and c.iterations == p.iterations == 0
    assert np.max(np.abs(c.xs - p.xs)) <= 1e-12 and np.max(np.abs(c.us - p.us)) <= 1e-12
    assert rel(c.cost, p.cost) <= 1e-12


def test_adapt_loop_in_c_matches_numpy():
    """The C loop of the Adapt path (used by the C backend) equals the NumPy loop (1e-12)."""
    from toolkit.codegen import CSolver
    from toolkit.planner.adapt import adapt_path

    problem = load_problem("fetch_joint_limited", dt=0.01)
    solver = CSolver(problem)
    for velocity_limit in (None, True):
        ref = adapt_path(problem.robot, problem.q0, problem.q_goal, T=problem.T, dt=problem.dt,
                         velocity_limit=velocity_limit)
        fast = adapt_path(problem.robot, problem.q0, problem.q_goal, T=problem.T, dt=problem.dt,
                          velocity_limit=velocity_limit, loop=solver.adapt_loop)
        for a, b in ((ref.xs, fast.xs), (ref.us, fast.us), (ref.tau, fast.tau)):
            assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(a)))
