"""Local model of a problem along a nominal trajectory (docs/method.md, 'Local model').

Built from the problem's own CasADi Functions, so the planner cannot drift from what Ipopt solves:

    l_i = 1/2 ||r_i||^2:  q = dl/dx,  Q = d2l/dx2,  r = dl/du,  R = d2l/du2,  P = d2l/dudx
    phi = 1/2 ||r_N||^2:  q_N = dphi/dx,  Q_N = d2phi/dx2
    x_{i+1} = f(x_i, u_i):  A = df/dx,  B = df/du
    clearances: rho(x_i) and drho/dx at i = 1..N
    input rows: rho(x_i, u_i), F = drho/dx and E = drho/du at i = 0..N-1

The stage Hessians are Gauss-Newton (J^T J of the stage residual). The terminal one is J^T J too,
plus, with ``curvature`` (ILQROptions.curvature: by default when the joint goal cannot be reached
within the windows and the travel of the horizon), the positive semidefinite part of the residual
curvature sum_k r_k d2r_k/dx2: the term a goal out of reach leaves (a residual of a few cm times
w_T = 1e4 against the 1e-2 weights of the end effector's nullspace), without which the model is
flat along the nullspace, where the true cost is curved, and steps overshoot (docs/method.md,
"Globalisation"). Where the goal is reached Gauss-Newton is Newton's method at a zero residual,
and converges fastest.

The mixed constraints' rows are curved too (an end effector's speed ||J(q) u||^2): near feasibility
the solver adds the positive semidefinite part of their curvature -sum lam d2rho/d(x, u)2, with the
multipliers of its last step, to the stage blocks (Linearizer.add_input_curvature).

Every stage is evaluated in one call of the mapped Function.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np


@dataclass
class LocalModel:
    """The local model, stage-major arrays: q (N, nq), Q (N, nq, nq), ..., rho (N+1, nc)."""

    cost: float
    q: np.ndarray
    Q: np.ndarray
    r: np.ndarray
    R: np.ndarray
    P: np.ndarray
    q_terminal: np.ndarray
    Q_terminal: np.ndarray
    A: np.ndarray
    B: np.ndarray
    rho: np.ndarray       # (N+1, nc), row 0 at x_0 (cannot be influenced)
    drho: np.ndarray      # (N+1, nc, nq)
    input_rho: np.ndarray  # (N, ni) the input rows rho(x_i, u_i) of stages 0..N-1 (row stages 1..N)
    input_F: np.ndarray    # (N, ni, nq) their d rho / dx_i
    input_E: np.ndarray    # (N, ni, nq) their d rho / du_i


def cost_change(model, dx, du) -> tuple[float, float]:
    """The local model's change along the step (dx (N+1, n), du (N, m)): its linear part g.d and its
    quadratic part 1/2 d^T H d (Gauss-Newton H, as the model holds it)."""
    x, xN = dx[:-1], dx[-1]
    linear = np.einsum("in,in->", model.q, x) + np.einsum("im,im->", model.r, du) + model.q_terminal @ xN
    quadratic = (0.5 * np.einsum("in,inj,ij->", x, model.Q, x) + 0.5 * np.einsum("im,imj,ij->", du, model.R, du)
                 + np.einsum("im,imn,in->", du, model.P, x) + 0.5 * xN @ model.Q_terminal @ xN)
    return float(linear), float(quadratic)


def stage_model(problem, x, u, x_ref, u_ref, sqrt_w, p):
    """Symbolic Gauss-Newton (l, q, Q, r, R, P) of one stage (see the module docstring)."""
    res = problem.stage_residual(x, u, x_ref, u_ref, sqrt_w, p)
    Jx, Ju = ca.jacobian(res, x), ca.jacobian(res, u)
    return 0.5 * ca.sumsqr(res), Jx.T @ res, Jx.T @ Jx, Ju.T @ res, Ju.T @ Ju, Ju.T @ Jx


def terminal_model(problem, x, p, q_goal):
    """Symbolic (phi, q_N, Q_N^GN, C_N) of the terminal cost: the Gauss-Newton Hessian J^T J and the
    residual curvature C_N = sum_k r_k d2r_k/dx2 (the exact Hessian is their sum); the solver uses
    J^T J + the positive part of C_N (convexify)."""
    res = problem.terminal_residual(x, p, q_goal)
    J = ca.jacobian(res, x)
    phi = 0.5 * ca.sumsqr(res)
    qN = J.T @ res
    return phi, qN, J.T @ J, ca.jacobian(qN, x) - J.T @ J


def input_rows_curvature(problem, x, u, p, lam):
    """Symbolic curvature -sum_k lam_k d2rho_k/dz2 of the mixed constraints' input rows rho(x, u) >= 0 with
    multipliers lam >= 0, z = (x, u) (nx + nu square): the rows' part of the Lagrangian's Hessian, which
    the Gauss-Newton model lacks (ProjectedILQR._model adds its positive semidefinite part)."""
    z = ca.vertcat(x, u)
    rho = problem.input_rows(x, u, p)
    return ca.hessian(-ca.dot(lam, rho), z)[0]


def convexify(QN, CN):
    """Q_N^GN + the positive semidefinite part of the residual curvature C_N (its eigenvalues below 0
    dropped): the curvature that a goal out of reach leaves, without the indefinite directions that
    would make the LQ non-convex."""
    CN = 0.5 * (CN + CN.T)
    lam, V = np.linalg.eigh(CN)
    return QN + (V * np.maximum(lam, 0.0)) @ V.T


class Linearizer:
    """Mapped derivative Functions of one problem (built once)."""

    def __init__(self, problem, curvature: bool = False):
        self.problem = problem
        self.curvature = curvature  # add the terminal residual's convexified curvature to Q_N
        nq, nx, nu, N = problem.nq, problem.nx, problem.nu, problem.N
        x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
        x_ref, u_ref = ca.SX.sym("x_ref", nx), ca.SX.sym("u_ref", nu)
        sqrt_w, p = ca.SX.sym("sqrt_w", problem.n_profiled), ca.SX.sym("p", problem.n_params)
        stage = ca.Function("stage_model", [x, u, x_ref, u_ref, sqrt_w, p],
                            list(stage_model(problem, x, u, x_ref, u_ref, sqrt_w, p)))
        self.stage = stage.map(N)
        q_goal = ca.SX.sym("q_goal", nq)
        self.terminal = ca.Function("terminal_model", [x, p, q_goal], list(terminal_model(problem, x, p, q_goal)))
        f = problem.dynamics(x, u)
        self.dynamics = ca.Function("dynamics_jac", [x, u], [ca.jacobian(f, x), ca.jacobian(f, u)]).map(N)
        lo, up, obs = ca.SX.sym("lower", nq), ca.SX.sym("upper", nq), ca.SX.sym("obstacles", problem.obstacle_data.size)
        self.clearance = ca.Function("clearance_and_jacobian", [x, lo, up, obs, p],
                                     [problem.clearance(x, lo, up, obs, p), problem.clearance_jacobian(x, lo, up, obs, p)]
                                     ).map(N + 1)
        self.input_rows = ca.Function("input_rows_and_jacobian", [x, u, p],
                                      [problem.input_rows(x, u, p), *problem.input_rows_jacobian(x, u, p)]).map(N)
        if problem.ni:
            lam = ca.SX.sym("lam", problem.ni)
            self.input_curvature = ca.Function("input_rows_curvature", [x, u, p, lam],
                                               [input_rows_curvature(problem, x, u, p, lam)]).map(N)
        self.sqrt_w = problem.stage_weights().T

    def __call__(self, xs: np.ndarray, us: np.ndarray) -> LocalModel:
        pb, N = self.problem, self.problem.N
        nx, nu = pb.nx, pb.nu
        out = self.stage(xs[:-1].T, us.T, pb.x_ref[:-1].T, pb.u_ref.T, self.sqrt_w, pb.param_data)
        l, q, Q, r, R, P = (np.array(o) for o in out)
        phi, qN, QN, CN = (np.array(o) for o in self.terminal(xs[-1], pb.param_data, pb.q_goal_data()))
        if self.curvature:
            QN = convexify(QN, CN)
        A, B = (np.array(o) for o in self.dynamics(xs[:-1].T, us.T))
        nc = pb.nc
        rho, drho = self.clearance(xs.T, pb.lower, pb.upper, pb.obstacle_data, pb.param_data)
        ni = pb.ni
        if ni:
            rho_u, F, E = (np.array(o) for o in self.input_rows(xs[:-1].T, us.T, pb.param_data))
            rho_u, F, E = rho_u.T.reshape(N, ni), _blocks(F, N, ni, nx), _blocks(E, N, ni, nu)
        else:
            rho_u, F, E = np.zeros((N, 0)), np.zeros((N, 0, nx)), np.zeros((N, 0, nu))
        return LocalModel(
            cost=float(np.sum(l) + phi.item()),
            q=q.T, Q=_blocks(Q, N, nx, nx), r=r.T, R=_blocks(R, N, nu, nu), P=_blocks(P, N, nu, nx),
            q_terminal=qN.ravel(), Q_terminal=QN,
            A=_blocks(A, N, nx, nx), B=_blocks(B, N, nx, nu),
            rho=np.array(rho).T.reshape(N + 1, nc), drho=_blocks(np.array(drho), N + 1, nc, nx),
            input_rho=rho_u, input_F=F, input_E=E)

    def add_input_curvature(self, model, xs, us, lam) -> None:
        """Add to the stage blocks Q_i, R_i, P_i the positive semidefinite part (convexify) of the mixed
        rows' curvature with multipliers lam (N, ni) >= 0 (input_rows_curvature), at the stages where a
        multiplier is positive."""
        pb, nx, nz, N = self.problem, self.problem.nx, self.problem.nx + self.problem.nu, self.problem.N
        stages = np.flatnonzero(np.any(lam > 0, axis=1))
        if not stages.size:
            return
        H = _blocks(np.array(self.input_curvature(xs[:-1].T, us.T, pb.param_data, lam.T)), N, nz, nz)
        for i in stages:
            C = convexify(np.zeros((nz, nz)), H[i])
            model.Q[i] += C[:nx, :nx]
            model.R[i] += C[nx:, nx:]
            model.P[i] += C[nx:, :nx]


def _blocks(M: np.ndarray, N: int, rows: int, cols: int) -> np.ndarray:
    """A mapped matrix output (rows, N * cols) as stage-major (N, rows, cols)."""
    return M.reshape(rows, N, cols).transpose(1, 0, 2)
