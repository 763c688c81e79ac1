"""Ground truth: the problem by direct transcription, solved by Ipopt through CasADi.

Decision variables are every state and input, (x_0..x_N, u_0..u_{N-1}); the dynamics are
equality constraints and every inequality is hard:

    min  sum_i l_i(x_i, u_i) + phi(x_N)
    s.t. x_0 = q0 (variable bounds),  x_{i+1} - x_i - dt u_i = 0,
         rho(x_i) >= 0 (i = 1..N),    -u_max <= u_i <= u_max,
         rho(x_i, u_i) >= 0 (i = 0..N-1, the mixed constraints' rows)

The NLP is built on SX from the problem's own Functions (mapped over the stages), so Ipopt
gets exact first and second derivatives with the problem's sparsity. For second-order dynamics
(x = (q, v), the ABA of the torque level inside every defect) the flat SX graph of N ABAs made
CasADi's symbolic Hessian the bottleneck (fetch_torque_limited, N = 250: 52 s to build, 12.6 s to
solve; MX with CasADi's own derivatives: 0.7 s and 49 s); there the NLP is MX and the constraint
Jacobian and the Lagrangian's Hessian are given to Ipopt assembled from per-stage SX derivatives
mapped over the stages (:func:`stage_derivatives`): the same exact derivatives, built in about a
second.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from ..checks import positive
from ..outcome import classify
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


def _scatter(nrow, ncol, rows, cols, values):
    """The MX matrix (nrow, ncol) with values[k] at (rows[k], cols[k]) (no duplicates)."""
    sp, mapping = ca.Sparsity.triplet(nrow, ncol, list(map(int, rows)), list(map(int, cols)), True)
    order = np.empty(len(rows), dtype=int)
    order[np.asarray(mapping, dtype=int)] = np.arange(len(rows))
    return ca.MX(sp, values[order.tolist()])


def _block_triplets(sparsity, N, row_of, col_of):
    """(rows, cols) of the nonzeros of N mapped blocks of one sparsity (the map's horzcat order:
    block by block, each column-major), row_of(i, r) and col_of(i, c) the global indices."""
    r, c = (np.asarray(a, dtype=int) for a in sparsity.get_triplet())
    rows = np.concatenate([row_of(i, r) for i in range(N)]) if N else np.zeros(0, int)
    cols = np.concatenate([col_of(i, c) for i in range(N)]) if N else np.zeros(0, int)
    return rows, cols


def stage_derivatives(problem):
    """(nlp, bounds, jac_g, hess_lag) of the transcription with MX variables and the derivatives
    assembled from per-stage SX Functions: the Jacobian of (f(x_i, u_i), the rows of x_{i+1}, the
    mixed rows of (x_i, u_i)) and the Hessian of the stage Lagrangian
    lam_f l_i + lambda_i . f(x_i, u_i) + mu_i . rho(x_i) + nu_i . rho_mixed(x_i, u_i), block diagonal
    in (x_i, u_i) (the defect's -x_{i+1} is linear), and of the terminal lam_f phi + mu_N . rho(x_N)."""
    nx, nu, N = problem.nx, problem.nu, problem.N
    nlp, bounds = transcribe(problem, "MX")
    rows = [k for k, kind in enumerate(problem.constraint_kinds) if kind != "joint"]
    nr, ni = len(rows), problem.ni
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    w = ca.vertcat(x, u)
    pdata = ca.DM(problem.param_data)
    rho = problem.clearance(x, problem.lower, problem.upper, problem.obstacle_data, pdata)[rows] if nr else ca.SX(0, 1)
    rin = problem.input_rows(x, u, pdata) if ni else ca.SX(0, 1)
    f = problem.dynamics(x, u)
    # the constraint Jacobian's stage blocks
    Jf = ca.Function("jf", [x, u], [ca.jacobian(f, w)])
    Jr = ca.Function("jr", [x], [ca.jacobian(rho, x)])
    Ji = ca.Function("ji", [x, u], [ca.jacobian(rin, w)])
    # the Hessian's stage blocks
    x_ref, u_ref = ca.SX.sym("x_ref", nx), ca.SX.sym("u_ref", nu)
    sqrt_w = ca.SX.sym("sqrt_w", problem.n_profiled)
    lam_f, lam, mu, nu_ = ca.SX.sym("lam_f"), ca.SX.sym("lam", nx), ca.SX.sym("mu", nr), ca.SX.sym("nu", ni)
    L = lam_f * problem.stage_cost(x, u, x_ref, u_ref, sqrt_w, pdata) + ca.dot(lam, f) + ca.dot(mu, rho) + ca.dot(nu_, rin)
    Hs = ca.Function("hs", [x, u, x_ref, u_ref, sqrt_w, lam_f, lam, mu, nu_], [ca.triu(ca.hessian(L, w)[0])])
    LN = lam_f * problem.terminal_cost(x, pdata, ca.DM(problem.q_goal_data())) + ca.dot(mu, rho)
    HN = ca.Function("hn", [x, lam_f, mu], [ca.triu(ca.hessian(LN, x)[0])])

    z = ca.MX.sym("z", nlp["x"].numel())
    X = ca.reshape(z[:nx * (N + 1)], nx, N + 1)
    U = ca.reshape(z[nx * (N + 1):], nu, N)
    xcol = lambda i, c: i * nx + c  # noqa: E731
    ucol = lambda i, c: nx * (N + 1) + i * nu + c  # noqa: E731
    wcol = lambda i, c: np.where(c < nx, xcol(i, c), ucol(i, c - nx))  # noqa: E731
    ng = nx * N + nr * N + ni * N
    g_of = ca.Function("g", [nlp["x"]], [nlp["g"]])(z)

    # Jacobian: defects (rows i nx ..), then the state rows of x_{i+1}, then the mixed rows
    parts, R, C = [], [], []
    jf = Jf.map(N)(X[:, :-1], U)
    r, c = _block_triplets(Jf.sparsity_out(0), N, lambda i, r: i * nx + r, wcol)
    parts.append(jf.nz[:]); R.append(r); C.append(c)
    idx = np.arange(nx)
    R.append(np.concatenate([i * nx + idx for i in range(N)])); C.append(np.concatenate([xcol(i + 1, idx) for i in range(N)]))
    parts.append(ca.MX(-np.ones(nx * N)))
    if nr:
        jr = Jr.map(N)(X[:, 1:])
        r, c = _block_triplets(Jr.sparsity_out(0), N, lambda i, r: nx * N + i * nr + r, lambda i, c: xcol(i + 1, c))
        parts.append(jr.nz[:]); R.append(r); C.append(c)
    if ni:
        ji = Ji.map(N)(X[:, :-1], U)
        r, c = _block_triplets(Ji.sparsity_out(0), N, lambda i, r: nx * N + nr * N + i * ni + r, wcol)
        parts.append(ji.nz[:]); R.append(r); C.append(c)
    # each part as a column: the nonzeros of a mapped 1-row Jacobian (one state row, nr = 1) come out
    # as a row, which vertcat refuses beside the columns
    J = _scatter(ng, z.numel(), np.concatenate(R), np.concatenate(C), ca.vertcat(*map(ca.vec, parts)))
    jac_g = ca.Function("jac_g", [z, ca.MX.sym("p", 0)], [g_of, J], ["x", "p"], ["g", "jac_g_x"])

    # Hessian of the Lagrangian (upper triangle)
    lf, lg = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", ng)
    lam_dyn = ca.reshape(lg[:nx * N], nx, N)
    mu_all = ca.horzcat(ca.MX.zeros(nr, 1), ca.reshape(lg[nx * N:nx * N + nr * N], nr, N))  # rows of x_0..x_N
    nu_all = ca.reshape(lg[nx * N + nr * N:], ni, N)
    hs = Hs.map(N)(X[:, :-1], U, problem.x_ref[:-1].T, problem.u_ref.T, problem.stage_weights().T,
                   ca.repmat(lf, 1, N), lam_dyn, mu_all[:, :-1], nu_all)
    r, c = _block_triplets(Hs.sparsity_out(0), N, wcol, wcol)
    hn = HN(X[:, -1], lf, mu_all[:, -1])
    rN, cN = (np.asarray(a, dtype=int) + nx * N for a in HN.sparsity_out(0).get_triplet())
    H = _scatter(z.numel(), z.numel(), np.r_[r, rN], np.r_[c, cN], ca.vertcat(hs.nz[:], hn.nz[:]))
    hess_lag = ca.Function("hess_lag", [z, ca.MX.sym("p", 0), lf, lg], [H],
                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    return nlp, bounds, jac_g, hess_lag


def solve_ipopt(problem, warm_start=None, options=None, trust_radius=None) -> Result:
    """Solve ``problem`` with Ipopt. warm_start: (xs, us) initial guess (default: the reference path).

    trust_radius (rad): also keep every state within this of the warm start's, a test of local
    optimality (a local minimum of the problem is one of this one, inside the box)."""
    if trust_radius is not None:
        trust_radius = positive(trust_radius, "trust_radius", allow_zero=True)
    nx, nu, N = problem.nx, problem.nu, problem.N
    t_build = time.perf_counter()
    opts = {**DEFAULT_OPTIONS, **(options or {})}
    if problem.dynamics_kind == "kinematic":
        nlp, bounds = transcribe(problem)
        solver = ca.nlpsol("ipopt_reference", "ipopt", nlp, {"ipopt": opts, "print_time": False})
    else:  # per-stage derivatives (module docstring)
        nlp, bounds, jac_g, hess_lag = stage_derivatives(problem)
        solver = ca.nlpsol("ipopt_reference", "ipopt", nlp, {"ipopt": opts, "print_time": False,
                                                              "jac_g": jac_g, "hess_lag": hess_lag})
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
    result = Result(xs=xs, us=us, cost=problem.cost(xs, us), status=status,
                    iterations=int(stats.get("iter_count", 0)), solve_time=solve_time,
                    max_violation=problem.max_violation(xs, us), ee_error=problem.ee_error(xs),
                    method="ipopt", backend="casadi", info=info)
    return classify(problem, result)  # a converged point that misses its frame goal: goal_not_reached
