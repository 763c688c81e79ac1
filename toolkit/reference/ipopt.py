"""Ground truth: the problem by direct transcription, solved by Ipopt through CasADi.

Decision variables are every state and input, (x_0..x_N, u_0..u_{N-1}); the dynamics are
equality constraints and every inequality is hard:

    min  sum_i l_i(x_i, u_i) + phi(x_N)
    s.t. x_0 = q0 (variable bounds),  x_{i+1} - x_i - dt u_i = 0,
         rho(x_i) >= 0 (i = 1..N),    -u_max <= u_i <= u_max,
         rho(x_i, u_i) >= 0 (i = 0..N-1, the mixed constraints' rows)

The NLP is built on SX from the problem's own Functions (mapped over the stages), so Ipopt
gets exact first and second derivatives with the problem's sparsity.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ..checks import positive
from ..result import CONVERGED, FAILED, INFEASIBLE_START, MAX_ITERATIONS, Result

DEFAULT_OPTIONS = {"tol": 1e-8, "max_iter": 3000, "print_level": 0, "sb": "yes", "mu_strategy": "adaptive"}

_STATUS = {"Solve_Succeeded": CONVERGED, "Solved_To_Acceptable_Level": CONVERGED,
           "Maximum_Iterations_Exceeded": MAX_ITERATIONS, "Maximum_CpuTime_Exceeded": MAX_ITERATIONS,
           "Infeasible_Problem_Detected": INFEASIBLE_START}


def transcribe(problem, symbolic="SX"):
    """The NLP dict, bounds and variable layout of the direct transcription.

    Joint windows are linear in x, so they are variable bounds on x_1..x_N; the other clearance
    rows (obstacles) and the mixed rows on (x_i, u_i) are general constraints.
    """
    nx, nu, N = problem.nx, problem.nu, problem.N
    sym = getattr(ca, symbolic)
    X, U = sym.sym("X", nx, N + 1), sym.sym("U", nu, N)
    stage = problem.stage_cost.map(N)(X[:, :-1], U, problem.x_ref[:-1].T, problem.u_ref.T,
                                      problem.stage_weights().T, problem.param_data)
    J = ca.sum2(stage) + problem.terminal_cost(X[:, -1], problem.param_data, problem.q_goal_data())
    defects = problem.dynamics.map(N)(X[:, :-1], U) - X[:, 1:]
    g = [ca.vec(defects)]
    lbg, ubg = [np.zeros(nx * N)], [np.zeros(nx * N)]
    rows = [k for k, kind in enumerate(problem.constraint_kinds) if kind != "joint"]
    if rows:
        rho = problem.clearance.map(N)(X[:, 1:], problem.lower, problem.upper, problem.obstacle_data,
                                       problem.param_data)[rows, :]
        g.append(ca.vec(rho))
        lbg.append(np.zeros(len(rows) * N))
        ubg.append(np.full(len(rows) * N, np.inf))
    if problem.ni:
        g.append(ca.vec(problem.input_rows.map(N)(X[:, :-1], U, problem.param_data)))
        lbg.append(np.zeros(problem.ni * N))
        ubg.append(np.full(problem.ni * N, np.inf))
    free = np.full(nx - problem.nq, np.inf)  # a second-order state's velocities: rows, not bounds
    lbx_X = np.tile(np.r_[problem.lower, -free][:, None], (1, N + 1))
    ubx_X = np.tile(np.r_[problem.upper, free][:, None], (1, N + 1))
    lbx_X[:, 0] = ubx_X[:, 0] = problem.x0
    vmax = np.tile(problem.control_limit[:, None], (1, N))
    nlp = {"x": ca.vertcat(ca.vec(X), ca.vec(U)), "f": J, "g": ca.vertcat(*g)}
    bounds = {"lbx": np.concatenate([lbx_X.ravel("F"), -vmax.ravel("F")]),
              "ubx": np.concatenate([ubx_X.ravel("F"), vmax.ravel("F")]),
              "lbg": np.concatenate(lbg), "ubg": np.concatenate(ubg)}
    return nlp, bounds


def solve_ipopt(problem, warm_start=None, options=None, trust_radius=None) -> Result:
    """Solve ``problem`` with Ipopt. warm_start: (xs, us) initial guess (default: the reference path).

    trust_radius (rad): also keep every state within this of the warm start's, a test of local
    optimality (a local minimum of the problem is one of this one, inside the box)."""
    if trust_radius is not None:
        trust_radius = positive(trust_radius, "trust_radius", allow_zero=True)
    nx, nu, N = problem.nx, problem.nu, problem.N
    t_build = time.perf_counter()
    nlp, bounds = transcribe(problem)
    opts = {**DEFAULT_OPTIONS, **(options or {})}
    solver = ca.nlpsol("ipopt_reference", "ipopt", nlp, {"ipopt": opts, "print_time": False})
    build_time = time.perf_counter() - t_build

    xs0, us0 = (problem.x_ref, problem.u_ref) if warm_start is None else warm_start
    xs0, us0 = np.array(xs0, dtype=float), np.array(us0, dtype=float)
    xs0[0] = problem.x0
    guess = np.concatenate([xs0.ravel(), us0.ravel()])
    if trust_radius is not None:
        n = xs0.size  # the states lead the variables
        bounds["lbx"][:n] = np.maximum(bounds["lbx"][:n], xs0.ravel() - trust_radius)
        bounds["ubx"][:n] = np.minimum(bounds["ubx"][:n], xs0.ravel() + trust_radius)
    t0 = time.perf_counter()
    try:
        sol = solver(x0=guess, **bounds)
        z = np.array(sol["x"]).ravel()
        error = None
    except RuntimeError as err:  # an evaluation error inside Ipopt: report it with the guess
        z, error = guess, str(err)
    solve_time = time.perf_counter() - t0
    stats = solver.stats()
    xs = z[:nx * (N + 1)].reshape(N + 1, nx)
    us = z[nx * (N + 1):].reshape(N, nu)
    ipopt_status = stats.get("return_status", "unknown")
    status = FAILED if error else _STATUS.get(ipopt_status, FAILED)
    info = {"ipopt_status": ipopt_status, "build_time_s": build_time,
            "n_variables": int(nlp["x"].numel()), "n_constraints": int(nlp["g"].numel())}
    if error:
        info["error"] = error
    return Result(xs=xs, us=us, cost=problem.cost(xs, us), status=status,
                  iterations=int(stats.get("iter_count", 0)), solve_time=solve_time,
                  max_violation=problem.max_violation(xs, us), ee_error=problem.ee_error(xs),
                  method="ipopt", backend="casadi", info=info)
