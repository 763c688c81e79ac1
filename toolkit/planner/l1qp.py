"""The elastic (S-l1) QP of a step, solved by a primal-dual interior point on the Riccati recursion:
the step of the projected iLQR where its primal-dual active-set rule does not settle.

Over deviations d = (dx, du) along the dynamics dx_{i+1} = A_i dx_i + B_i du_i, dx_0 = 0, with every
row of stages 1..N, h = rho - bound + drho . d >= 0 (clearances on dx_i, input rows on (dx_{i-1}, du_{i-1}):
the velocity rows on du_{i-1} alone, the mixed rows E du_{i-1} + F dx_{i-1}), made elastic with the
exact-penalty weight w:

    minimise  f(d) + w sum t    subject to  h(d) + t >= 0,  t >= 0                  (S-l1QP)

f the Gauss-Newton model of the cost with mu I added to R. Its value is min_d f(d) + w sum max(0, -h(d)),
the local model of the merit (ProjectedILQR.merit) up to the rows' tolerances: the QP is always
feasible and strictly convex, its one solution lowers the merit's model unless d = 0, and no
active-set rule has to settle on it (Fletcher's S-l1QP). Where the rule cycles (a degenerate optimum)
or finds no descent (a path through an obstacle, rows merged by the rank cut), this step goes on.

Interior point (Mehrotra's predictor-corrector). With slacks s = h + t >= 0 and multipliers lambda
(of h + t >= 0) and nu (of t >= 0), lambda + nu = w (held exactly, dnu = -dlambda), a Newton step
on s lambda = t nu = sigma gap eliminates (ds, dt, dlambda, dnu) row by row: what is left is an LQ
problem in (dx, du) in which each row adds W g g^T to its stage's Hessian (a mixed row's g = (F, E):
to Q, R and the cross term P of stage i - 1), W = S T / (S + T) with
S = lambda / s, T = nu / t, solved by one Riccati recursion (two per iteration). The weights of the
active rows grow as 1 / gap: the loop stops at GAP, or keeps its last iterate when rounding has taken
the Newton systems' accuracy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from . import constants
from .linearize import cost_change

# the interior point's constants, from the one table the C core's constants.h is written from
MAX_ITER, KAPPA, FRACTION, GAP, GAP_STEP, RESIDUAL = constants.values(
    "MAX_ITER", "KAPPA", "FRACTION", "GAP", "GAP_STEP", "RESIDUAL")


@dataclass
class L1QPSolution:
    """The QP's step and policy, in the fields the line search reads (those of lq.LQSolution)."""

    success: bool
    dx: np.ndarray      # (N+1, n)
    du: np.ndarray      # (N, m)
    K: np.ndarray       # (N, m, n) the feedback gains of the last Newton system
    k: np.ndarray       # (N, m) du_i - K_i dx_i: the rollout u = ū + alpha k + K (x - x̄) follows alpha d
    lam: np.ndarray     # (N+1, rows) multipliers (0 for rows not in the QP)
    t: np.ndarray       # (N+1, rows) elastic slacks: the linearised violation left
    iterations: int
    gap: float
    mu: float
    bound: float        # no step lowers the QP's objective by more than this (its decrease along d + the duality gap)


def riccati(A, B, Q, R, P, qx, qu, QN, qN):
    """The LQ min sum_i [1/2 dx^T Q dx + 1/2 du^T R du + du^T P dx + qx.dx + qu.du] + 1/2 dx_N^T QN dx_N
    + qN.dx_N along dx_{i+1} = A dx_i + B du_i, dx_0 = 0, by the Riccati recursion: (dx, du, K), or
    None where a Quu is not positive definite."""
    N, n, m = B.shape
    K, kff = np.empty((N, m, n)), np.empty((N, m))
    V, v = QN, qN
    for i in range(N - 1, -1, -1):
        BtV = B[i].T @ V
        Quu = R[i] + BtV @ B[i]
        Qux = P[i] + BtV @ A[i]
        try:
            L = np.linalg.cholesky(Quu)
        except np.linalg.LinAlgError:
            return None
        Kk = -scipy.linalg.cho_solve((L, True), np.column_stack([Qux, qu[i] + B[i].T @ v]))
        K[i], kff[i] = Kk[:, :n], Kk[:, n]
        V = Q[i] + A[i].T @ V @ A[i] + Qux.T @ K[i]
        V = 0.5 * (V + V.T)
        v = qx[i] + A[i].T @ v + Qux.T @ kff[i]
    dx, du = np.zeros((N + 1, n)), np.empty((N, m))
    for i in range(N):
        du[i] = K[i] @ dx[i] + kff[i]
        dx[i + 1] = A[i] @ dx[i] + B[i] @ du[i]
    return dx, du, K


def solve(model, h0, Gx, Gu, w: float, mu: float, Hx=None, Hu=None) -> L1QPSolution:
    """Solve the S-l1QP of a step.

    model: the local model (fields A, B, q, Q, r, R, P, q_terminal, Q_terminal of linearize.LocalModel);
    h0 (N+1, nc + nv + ni): every row minus its boundary at the nominal (+inf rows and stage 0 are left
    out); Gx (N+1, nc, n): the clearance rows' gradients on dx_i; Gu (nv, m): the velocity rows'
    gradients on du_{i-1}; Hx, Hu (N, ni, n), (N, ni, m): the mixed rows' gradients F on dx_{i-1} and
    E on du_{i-1} (None: no mixed rows); w >= 0: the penalty weight; mu: added to R."""
    A, B = model.A, model.B
    N, n, m = B.shape
    nc, nv = Gx.shape[1], Gu.shape[0]
    ni = 0 if Hx is None else Hx.shape[1]
    R = model.R + mu * np.eye(m)
    # at w = 0 a row's slack costs nothing, so no row constrains the step: the QP is the unconstrained
    # LQ (the interior point, with lambda + nu = 0, would have no complementarity to follow and stop at d = 0)
    rows = np.isfinite(h0) & (w > 0)
    rows[0] = False
    M = int(rows.sum())
    h0 = np.where(rows, h0, 0.0)

    def change(dx, du):
        """drho . d of every row (0 at stage 0)."""
        out = np.zeros_like(h0)
        out[:, :nc] = np.einsum("icn,in->ic", Gx, dx)
        out[1:, nc:nc + nv] = du @ Gu.T
        if ni:
            out[1:, nc + nv:] = np.einsum("ikm,im->ik", Hu, du) + np.einsum("ikn,in->ik", Hx, dx[:-1])
        return out

    def newton(dx, du, s, t, lam, nu, target, corr_s, corr_t):
        """The Newton step of the perturbed KKT conditions s lambda = t nu = target (with Mehrotra's
        second-order terms corr): (ddx, ddu, K, ds, dt, dlam, dnu) or None."""
        r_p = np.where(rows, h0 + change(dx, du) + t - s, 0.0)  # s = h + t
        one = np.where(rows, 1.0, 0.0)
        s_, t_ = np.where(rows, s, 1.0), np.where(rows, t, 1.0)
        a = one * (target - s * lam - corr_s) / s_              # dlambda = a - S ds
        b = one * (target - t * nu - corr_t) / t_               # dnu = b - T dt
        S, T = lam / s_, nu / t_
        ST = np.where(rows, S + T, 1.0)
        W = np.where(rows, S * T / ST, 0.0)
        # lambda + dlambda = coef - W g.dd
        coef = np.where(rows, lam + a - S * (a + b + T * r_p) / ST, 0.0)
        Q = np.concatenate([model.Q, model.Q_terminal[None]])
        q = np.concatenate([model.q + np.einsum("inm,im->in", model.Q, dx[:-1]) + np.einsum("imn,im->in", model.P, du),
                            (model.q_terminal + model.Q_terminal @ dx[-1])[None]])
        Q = Q + np.einsum("ic,icn,icm->inm", W[:, :nc], Gx, Gx)
        q = q - np.einsum("ic,icn->in", coef[:, :nc], Gx)
        Ru = R + np.einsum("ic,cm,ck->imk", W[1:, nc:nc + nv], Gu, Gu)
        qu = (model.r + np.einsum("imn,in->im", R, du) + np.einsum("imn,in->im", model.P, dx[:-1])
              - coef[1:, nc:nc + nv] @ Gu)
        P = model.P
        if ni:  # the mixed rows of row stage i on stage i - 1: W (F, E)^T (F, E) and -coef (F, E)
            Wi, ci = W[1:, nc + nv:], coef[1:, nc + nv:]
            Q[:-1] += np.einsum("ik,ikn,ikj->inj", Wi, Hx, Hx)
            q[:-1] -= np.einsum("ik,ikn->in", ci, Hx)
            Ru = Ru + np.einsum("ik,ikm,ikj->imj", Wi, Hu, Hu)
            qu = qu - np.einsum("ik,ikm->im", ci, Hu)
            P = P + np.einsum("ik,ikm,ikn->imn", Wi, Hu, Hx)
        out = riccati(A, B, Q[:-1], Ru, P, q[:-1], qu, Q[-1], q[-1])
        if out is None:
            return None
        ddx, ddu, K = out
        dg = change(ddx, ddu)
        ds = np.where(rows, (T * dg + a + b + T * r_p) / ST, 0.0)
        dt = ds - dg - r_p
        dt[~rows] = 0.0
        dlam = a - S * ds
        # nu = w - lambda holds exactly (dnu = -dlambda, not b - T dt, equal in exact arithmetic): at
        # rows near their boundary S and T grow as 1 / gap, and the two updates' rounding no longer
        # cancels in lambda + nu (its residual grew to 1e-3 w by a mean gap of 1e-9)
        return ddx, ddu, K, ds, dt, dlam, -dlam

    def fraction(v, dv):
        neg = rows & (dv < 0)
        return min(1.0, float(np.min(-FRACTION * v[neg] / dv[neg], initial=np.inf)))

    def gap_of(s, t, lam, nu):
        return float(np.sum(np.where(rows, s * lam + t * nu, 0.0))) / (2 * M) if M else 0.0

    dx, du = np.zeros((N + 1, n)), np.zeros((N, m))
    t = np.where(rows, np.maximum(-h0, 0.0) + KAPPA, 0.0)
    s = np.where(rows, h0 + t, 0.0)
    lam = np.where(rows, np.minimum(KAPPA * w / np.where(rows, s, 1.0), 0.5 * w), 0.0)
    nu = np.where(rows, w - lam, 0.0)
    K = np.zeros((N, m, n))
    gap, it = gap_of(s, t, lam, nu), 0
    if M == 0:
        out = newton(dx, du, s, t, lam, nu, 0.0, 0.0, 0.0)
        if out is not None:
            dx, du, K = out[:3]
    while M and gap > GAP and it < MAX_ITER:
        it += 1
        aff = newton(dx, du, s, t, lam, nu, 0.0, 0.0, 0.0)
        if aff is None:
            break
        ds, dt, dlam, dnu = aff[3:]
        ap, ad = min(fraction(s, ds), fraction(t, dt)), min(fraction(lam, dlam), fraction(nu, dnu))
        sigma = (gap_of(s + ap * ds, t + ap * dt, lam + ad * dlam, nu + ad * dnu) / gap) ** 3
        out = newton(dx, du, s, t, lam, nu, sigma * gap, ds * dlam, dt * dnu)
        if out is None:
            break
        ddx, ddu, K_new, ds, dt, dlam, dnu = out
        ap, ad = min(fraction(s, ds), fraction(t, dt)), min(fraction(lam, dlam), fraction(nu, dnu))
        trial = (dx + ap * ddx, du + ap * ddu, s + ap * ds, t + ap * dt, lam + ad * dlam, nu + ad * dnu)
        residual = float(np.max(np.abs(np.where(rows, h0 + change(trial[0], trial[1]) + trial[3] - trial[2], 0.0))))
        if not residual <= RESIDUAL:
            break  # rounding in the Newton systems has grown with the weights: keep the last iterate
        dx, du, s, t, lam, nu = trial
        K = K_new
        gap = gap_of(s, t, lam, nu)
    k = du - np.einsum("imn,in->im", K, dx[:-1])
    # no step lowers the QP's objective by more than its decrease along d plus the duality gap
    # sum (s lambda + t nu): the certificate of a stationary nominal (ProjectedILQR.solve)
    linear, quadratic = cost_change(model, dx, du)
    f = (linear + quadratic) + 0.5 * mu * float(np.sum(du * du))  # R + mu I
    h = np.where(rows, h0 + change(dx, du), 0.0)
    decrease = -f + w * float(np.sum(np.maximum(0.0, -h0)) - np.sum(np.maximum(0.0, -h)))
    return L1QPSolution(success=gap <= GAP_STEP and bool(np.all(np.isfinite(du))), dx=dx, du=du, K=K, k=k,
                        lam=lam, t=t, iterations=it, gap=gap, mu=mu, bound=float(decrease + 2 * M * gap))
