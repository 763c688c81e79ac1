"""Gauss-Newton local model of a problem along a nominal trajectory (design §3.1).

Built from the problem's own CasADi Functions, so the planner cannot drift from what Ipopt solves:

    l_i = 1/2 ||r_i||^2,  J_x = dr_i/dx, J_u = dr_i/du:
        q = J_x^T r,  Q = J_x^T J_x,  r = J_u^T r,  R = J_u^T J_u,  P = J_u^T J_x
    phi = 1/2 ||r_N||^2:  q_N = J^T r_N,  Q_N = J^T J
    x_{i+1} = f(x_i, u_i):  A = df/dx,  B = df/du
    clearances: rho(x_i) and drho/dx at i = 1..N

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


class Linearizer:
    """Mapped Gauss-Newton derivative Functions of one problem (built once)."""

    def __init__(self, problem):
        self.problem = problem
        nq, N = problem.nq, problem.N
        x, u = ca.SX.sym("x", nq), ca.SX.sym("u", nq)
        x_ref, u_ref, sqrt_w, goal = ca.SX.sym("x_ref", nq), ca.SX.sym("u_ref", nq), ca.SX.sym("sqrt_w", 2), ca.SX.sym("goal", 3)
        res = problem.stage_residual(x, u, x_ref, u_ref, sqrt_w, goal)
        Jx, Ju = ca.jacobian(res, x), ca.jacobian(res, u)
        stage = ca.Function("gn_stage", [x, u, x_ref, u_ref, sqrt_w, goal],
                            [0.5 * ca.sumsqr(res), Jx.T @ res, Jx.T @ Jx, Ju.T @ res, Ju.T @ Ju, Ju.T @ Jx])
        self.stage = stage.map(N)
        q_goal = ca.SX.sym("q_goal", nq)
        resN = problem.terminal_residual(x, goal, q_goal)
        JN = ca.jacobian(resN, x)
        self.terminal = ca.Function("gn_terminal", [x, goal, q_goal], [0.5 * ca.sumsqr(resN), JN.T @ resN, JN.T @ JN])
        f = problem.dynamics(x, u)
        self.dynamics = ca.Function("dynamics_jac", [x, u], [ca.jacobian(f, x), ca.jacobian(f, u)]).map(N)
        lo, up, obs = ca.SX.sym("lower", nq), ca.SX.sym("upper", nq), ca.SX.sym("obstacles", problem.obstacle_data.size)
        self.clearance = ca.Function("clearance_and_jacobian", [x, lo, up, obs],
                                     [problem.clearance(x, lo, up, obs), problem.clearance_jacobian(x, lo, up, obs)]
                                     ).map(N + 1)
        self.sqrt_w = problem.stage_weights().T

    def __call__(self, xs: np.ndarray, us: np.ndarray) -> LocalModel:
        pb, nq, N = self.problem, self.problem.nq, self.problem.N
        out = self.stage(xs[:-1].T, us.T, pb.x_ref[:-1].T, pb.u_ref.T, self.sqrt_w, pb.goal)
        l, q, Q, r, R, P = (np.array(o) for o in out)
        phi, qN, QN = (np.array(o) for o in self.terminal(xs[-1], pb.goal, pb.q_goal))
        A, B = (np.array(o) for o in self.dynamics(xs[:-1].T, us.T))
        nc = pb.nc
        rho, drho = self.clearance(xs.T, pb.lower, pb.upper, pb.obstacle_data)
        return LocalModel(
            cost=float(np.sum(l) + phi.item()),
            q=q.T, Q=_blocks(Q, N, nq, nq), r=r.T, R=_blocks(R, N, nq, nq), P=_blocks(P, N, nq, nq),
            q_terminal=qN.ravel(), Q_terminal=QN,
            A=_blocks(A, N, nq, nq), B=_blocks(B, N, nq, nq),
            rho=np.array(rho).T.reshape(N + 1, nc), drho=_blocks(np.array(drho), N + 1, nc, nq))


def _blocks(M: np.ndarray, N: int, rows: int, cols: int) -> np.ndarray:
    """A mapped matrix output (rows, N * cols) as stage-major (N, rows, cols)."""
    return M.reshape(rows, N, cols).transpose(1, 0, 2)
