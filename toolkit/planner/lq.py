"""Projected (nullspace) equality-constrained LQ solve: the inner step of the constrained iLQR.

NumPy reference implementation of docs/method.md, 'Local model' to 'Multipliers', robot-free. It is written to
be read and to serve as the oracle of the generated C solver.

Problem (docs/method.md, 'Local model'), deviations about a nominal, stages i = 0..N-1::

    minimise   sum_i [ q_i^T dx_i + r_i^T du_i + 1/2 dx_i^T Q_i dx_i + 1/2 du_i^T R_i du_i
                       + du_i^T P_i dx_i ]  +  q_N^T dx_N + 1/2 dx_N^T Q_N dx_N
    subject to dx_0 = 0,   dx_{i+1} = A_i dx_i + B_i du_i + b_i,
               C_i dx_i = d_i                 (pure-state rows, i = 1..N, k_i >= 0 rows)
               D_i dx_i + Eu_i du_i = eu_i    (state-input rows, i = 0..N-1, optional)

Steps:

1. :func:`stack_stage_constraints` moves the rows of stage i+1 onto u_i ('Moving rows'), with F built from
   **A_i**, and drops rows that fail the relative-degree test.
2. :func:`project_stages` projects every stage (docs/method.md, 'Projection', :mod:`toolkit.planner.projection`).
3. :func:`backward_pass` runs the Riccati recursion on the reparametrised stages (docs/method.md, 'Riccati recursion').
4. :func:`forward_pass_linear` rolls the LQ policy out from dx_0 = 0.
5. :func:`row_multipliers` recovers the row multipliers (docs/method.md, 'Multipliers').

:func:`solve_lq` chains them and returns an :class:`LQSolution`; :func:`solve_lq_regularised`
raises mu on a failed Cholesky (the schedule of docs/method.md, 'Riccati recursion').

Sign convention of the multipliers: L = J + sum nu^T (row(dx, du) - rhs), i.e. stationarity
reads grad J + (row Jacobian)^T nu = 0. For a pure-state row moved onto u_{i-1} the multiplier is
the same as for the original row C_i dx_i = d_i (the dynamics multiplier absorbs the change).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
import scipy.linalg

from toolkit.planner import options
from toolkit.planner.projection import (
    SIGMA_FLOOR,
    TAU_RANK,
    Projection,
    project_constraints,
    project_constraints_projector,
)

TAU_RD = options.BY_NAME["tau_rd"].default
"""Relative-degree test: a row c of C_{i+1} is dropped when ||c B_i|| <= TAU_RD ||C_{i+1}|| ||B_i||
(docs/method.md, 'Moving rows'; the paper gives no value, this is ours)."""

TOL_INFEASIBLE_START = 1e-12
"""A stage-0 row with |d_0| above this is reported as an infeasible start (docs/method.md, 'Moving rows')."""


# --------------------------------------------------------------------------------------------
# Problem container
# --------------------------------------------------------------------------------------------


def _rows(mat_list, N_entries, width, name):
    """Normalise an optional list of per-stage row blocks to a list of (k_i, width) arrays."""
    if mat_list is None:
        return [np.zeros((0, width)) for _ in range(N_entries)]
    if len(mat_list) != N_entries:
        raise ValueError(f"{name} must have {N_entries} entries, got {len(mat_list)}")
    out = []
    for i, M in enumerate(mat_list):
        if M is None:
            M = np.zeros((0, width))
        M = np.asarray(M, dtype=float)
        if M.ndim == 1:
            M = M.reshape(-1, width)  # a single row given as a vector
        if M.shape[1] != width:
            raise ValueError(f"{name}[{i}] must have {width} columns, got shape {M.shape}")
        out.append(M)
    return out


def _rhs(vec_list, blocks, name):
    """Normalise an optional list of right-hand sides to match the row blocks."""
    if vec_list is None:
        return [np.zeros(M.shape[0]) for M in blocks]
    if len(vec_list) != len(blocks):
        raise ValueError(f"{name} must have {len(blocks)} entries, got {len(vec_list)}")
    out = []
    for i, (v, M) in enumerate(zip(vec_list, blocks)):
        v = np.zeros(0) if v is None else np.asarray(v, dtype=float).reshape(-1)
        if v.shape[0] != M.shape[0]:
            raise ValueError(f"{name}[{i}] has {v.shape[0]} entries for {M.shape[0]} rows")
        out.append(v)
    return out


@dataclass
class LQProblem:
    """Data of the equality-constrained LQ problem of docs/method.md, 'Local model' (time-first arrays).

    Per-stage arrays have a leading axis of length N (stages 0..N-1). Row lists may hold
    ``None`` or empty blocks; every stage can have a different number of rows.
    """

    A: np.ndarray
    """(N, n, n) dynamics Jacobian wrt x."""
    B: np.ndarray
    """(N, n, m) dynamics Jacobian wrt u."""
    b: np.ndarray
    """(N, n) defects f(x̄_i, ū_i) - x̄_{i+1}."""
    q: np.ndarray
    """(N, n) cost gradient wrt x."""
    Q: np.ndarray
    """(N, n, n) cost Hessian wrt x."""
    r: np.ndarray
    """(N, m) cost gradient wrt u."""
    R: np.ndarray
    """(N, m, m) cost Hessian wrt u."""
    P: np.ndarray
    """(N, m, n) cross Hessian (the term du^T P dx)."""
    q_terminal: np.ndarray
    """(n,) terminal gradient q_N."""
    Q_terminal: np.ndarray
    """(n, n) terminal Hessian Q_N."""
    C: list | None = None
    """N+1 blocks (k_i, n): pure-state rows C_i dx_i = d_i. C[0] cannot be enforced (dx_0 = 0)."""
    d: list | None = None
    """N+1 vectors (k_i,)."""
    D: list | None = None
    """N blocks (k_i^u, n): state part of the state-input rows."""
    Eu: list | None = None
    """N blocks (k_i^u, m): input part of the state-input rows."""
    eu: list | None = None
    """N vectors (k_i^u,)."""

    def __post_init__(self):
        self.A = np.asarray(self.A, dtype=float)
        self.B = np.asarray(self.B, dtype=float)
        N, n, m = self.B.shape
        self.b = np.asarray(self.b, dtype=float).reshape(N, n)
        self.q = np.asarray(self.q, dtype=float).reshape(N, n)
        self.Q = np.asarray(self.Q, dtype=float).reshape(N, n, n)
        self.r = np.asarray(self.r, dtype=float).reshape(N, m)
        self.R = np.asarray(self.R, dtype=float).reshape(N, m, m)
        self.P = np.asarray(self.P, dtype=float).reshape(N, m, n)
        self.q_terminal = np.asarray(self.q_terminal, dtype=float).reshape(n)
        self.Q_terminal = np.asarray(self.Q_terminal, dtype=float).reshape(n, n)
        if self.A.shape != (N, n, n):
            raise ValueError(f"A must have shape {(N, n, n)}, got {self.A.shape}")
        self.C = _rows(self.C, N + 1, n, "C")
        self.d = _rhs(self.d, self.C, "d")
        self.D = _rows(self.D, N, n, "D")
        self.Eu = _rows(self.Eu, N, m, "Eu")
        self.eu = _rhs(self.eu, self.Eu, "eu")
        for i in range(N):
            if self.D[i].shape[0] != self.Eu[i].shape[0]:
                raise ValueError(f"D[{i}] and Eu[{i}] have different row counts")

    @property
    def N(self) -> int:
        """Horizon (number of stages)."""
        return self.B.shape[0]

    @property
    def n(self) -> int:
        """State dimension."""
        return self.B.shape[1]

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.B.shape[2]


# --------------------------------------------------------------------------------------------
# Moving pure-state rows onto the previous input (docs/method.md, 'Moving rows')
# --------------------------------------------------------------------------------------------


class DroppedRow(NamedTuple):
    """A pure-state row that is not enforced."""

    stage: int
    """Stage of the row (i for a row C_i dx_i = d_i)."""
    row: int
    """Index of the row inside C_i."""
    reason: str
    """'relative_degree' (c B_{i-1} ~ 0) or 'stage0' (dx_0 is fixed)."""


class RowOrigin(NamedTuple):
    """Where a row of the stacked E_i comes from."""

    kind: Literal["u", "x"]
    """'u': state-input row Eu_i; 'x': pure-state row of C_{i+1}."""
    stage: int
    """i for 'u', i+1 for 'x'."""
    row: int
    """Index inside Eu_i or C_{i+1}."""


@dataclass
class StageRows:
    """Rows moved onto stage i: E_i du_i + F_i dx_i = e_i (docs/method.md, 'Moving rows')."""

    E: np.ndarray
    F: np.ndarray
    e: np.ndarray
    origin: list[RowOrigin]


def stack_stage_constraints(
    problem: LQProblem, *, tau_rd: float = TAU_RD
) -> tuple[list[StageRows], list[DroppedRow], bool]:
    """Build E_i, F_i, e_i for i = 0..N-1 (docs/method.md, 'Moving rows').

    E_i = [Eu_i ; C_{i+1} B_i],  F_i = [D_i ; C_{i+1} A_i],  e_i = [eu_i ; d_{i+1} - C_{i+1} b_i].

    Returns
    -------
    stages : list of StageRows
    dropped : list of DroppedRow
        Rows of C_{i+1} with ||c B_i|| <= tau_rd ||C_{i+1}||_2 ||B_i||_2 (not enforceable one step
        ahead), and all rows of C_0 (x_0 is fixed).
    infeasible_start : bool
        True if a stage-0 row is violated (|d_0| > TOL_INFEASIBLE_START); it is dropped anyway.
    """
    N = problem.N
    dropped = [DroppedRow(0, j, "stage0") for j in range(problem.C[0].shape[0])]
    infeasible_start = bool(np.any(np.abs(problem.d[0]) > TOL_INFEASIBLE_START))

    stages = []
    for i in range(N):
        A, B, b = problem.A[i], problem.B[i], problem.b[i]
        C_next, d_next = problem.C[i + 1], problem.d[i + 1]

        # Relative-degree test, row by row.
        CB = C_next @ B
        keep = np.ones(C_next.shape[0], dtype=bool)
        if C_next.shape[0] > 0:
            ref = tau_rd * np.linalg.norm(C_next, 2) * np.linalg.norm(B, 2)
            keep = np.linalg.norm(CB, axis=1) > ref
            dropped += [DroppedRow(i + 1, j, "relative_degree") for j in np.flatnonzero(~keep)]

        E = np.vstack([problem.Eu[i], CB[keep]])
        F = np.vstack([problem.D[i], C_next[keep] @ A])  # A_i, not B_i (A9)
        e = np.concatenate([problem.eu[i], d_next[keep] - C_next[keep] @ b])
        origin = [RowOrigin("u", i, j) for j in range(problem.Eu[i].shape[0])]
        origin += [RowOrigin("x", i + 1, int(j)) for j in np.flatnonzero(keep)]
        stages.append(StageRows(E, F, e, origin))
    return stages, dropped, infeasible_start


def project_stages(
    stages: list[StageRows],
    *,
    nullspace: Literal["basis", "projector"] = "basis",
    scale_rows: bool = True,
    tau_rank: float = TAU_RANK,
    sigma_floor: float = SIGMA_FLOOR,
) -> list[Projection]:
    """Project every stage (docs/method.md, 'Projection')."""
    project = project_constraints if nullspace == "basis" else project_constraints_projector
    return [
        project(st.E, st.F, st.e, scale_rows=scale_rows, tau_rank=tau_rank, sigma_floor=sigma_floor)
        for st in stages
    ]


# --------------------------------------------------------------------------------------------
# Reparametrised stage and backward Riccati recursion (docs/method.md, 'Riccati recursion')
# --------------------------------------------------------------------------------------------


@dataclass
class BackwardResult:
    """Output of :func:`backward_pass`. When ``success`` is False only ``failed_stage`` is set."""

    success: bool
    mu: float
    failed_stage: int | None = None
    K: np.ndarray | None = None
    """(N, m, n) feedback K_i = Gamma_i + Z_i L_i."""
    k: np.ndarray | None = None
    """(N, m) feedforward k_i = Theta_i + Z_i l_i."""
    Zl: np.ndarray | None = None
    """(N, m) nullspace part Z_i l_i of the feedforward (scaled by alpha in the line search, 'Line search')."""
    l: list = field(default_factory=list)
    """(p_i,) free feedforward in nullspace coordinates."""
    L: list = field(default_factory=list)
    """(p_i, n) free feedback in nullspace coordinates."""
    H: list = field(default_factory=list)
    """(p_i, p_i) reduced Hessians (without mu)."""
    S: np.ndarray | None = None
    """(N+1, n, n) value-function Hessians."""
    s: np.ndarray | None = None
    """(N+1, n) value-function gradients."""
    d1: float = 0.0
    """sum l_i^T g_i (expected first-order change, nullspace part)."""
    d2: float = 0.0
    """sum 1/2 l_i^T H_i l_i (expected second-order change, nullspace part)."""


def backward_pass(
    problem: LQProblem,
    projections: list[Projection],
    mu: float = 0.0,
    *,
    nullspace: Literal["basis", "projector"] = "basis",
    projector_rcond: float = 1e-10,
) -> BackwardResult:
    """Riccati recursion on the reparametrised stages (docs/method.md, 'Riccati recursion').

    Parameters
    ----------
    problem : LQProblem
    projections : list of Projection
        One per stage, from :func:`project_stages`.
    mu : float
        Regularisation added to the reduced Hessian H_i before the Cholesky factorisation. The
        S/s updates use H_i without mu, so the value function matches the gains actually used.
    nullspace : {'basis', 'projector'}
        'basis': Z_i is an orthonormal basis, H_i is p x p, Cholesky. 'projector': Z_i is the
        projector N_i (m x m), H_i is singular and is pseudo-inverted ([BVJ] form).
    projector_rcond : float
        Relative cut-off of the Hermitian pseudo-inverse in the projector form.

    Returns
    -------
    BackwardResult
        ``success`` is False if the Cholesky factorisation of H_i + mu I failed at
        ``failed_stage``; the caller should raise mu and call again (see
        :func:`solve_lq_regularised`).
    """
    N, n, m = problem.N, problem.n, problem.m
    S = np.zeros((N + 1, n, n))
    s = np.zeros((N + 1, n))
    K = np.zeros((N, m, n))
    k = np.zeros((N, m))
    Zl = np.zeros((N, m))
    ls, Ls, Hs = [None] * N, [None] * N, [None] * N

    S[N] = 0.5 * (problem.Q_terminal + problem.Q_terminal.T)  # S_N = Q_N
    s[N] = problem.q_terminal  # s_N = q_N
    d1 = d2 = 0.0

    for i in range(N - 1, -1, -1):
        A, B, b = problem.A[i], problem.B[i], problem.b[i]
        q, Q, r, R, P = problem.q[i], problem.Q[i], problem.r[i], problem.R[i], problem.P[i]
        proj = projections[i]
        Theta, Gamma, Z = proj.Theta, proj.Gamma, proj.Z
        p = Z.shape[1]

        # docs/method.md, 'Riccati recursion': substitute du = Theta + Gamma dx + Z v.
        A_t = A + B @ Gamma
        B_t = B @ Z
        b_t = b + B @ Theta
        r_theta = r + R @ Theta
        q_t = q + Gamma.T @ r_theta + P.T @ Theta
        GtP = Gamma.T @ P
        Q_t = Q + Gamma.T @ R @ Gamma + GtP + GtP.T
        r_tt = Z.T @ r_theta
        R_tt = Z.T @ R @ Z
        P_tt = Z.T @ (P + R @ Gamma)

        # docs/method.md, 'Riccati recursion': stage quantities of the Riccati recursion.
        S_next, s_next = S[i + 1], s[i + 1]
        s_plus = s_next + S_next @ b_t
        g = r_tt + B_t.T @ s_plus  # (p,)
        G = P_tt + B_t.T @ S_next @ A_t  # (p, n)
        H = R_tt + B_t.T @ S_next @ B_t  # (p, p)
        H = 0.5 * (H + H.T)

        if p == 0:
            # k_i >= m with full rank: u_i is fixed by the rows, no factorisation (docs/method.md, 'Projection').
            l, L = np.zeros(0), np.zeros((0, n))
        elif nullspace == "basis":
            try:
                chol = scipy.linalg.cho_factor(H + mu * np.eye(p), lower=True)
            except np.linalg.LinAlgError:
                return BackwardResult(success=False, mu=mu, failed_stage=i)
            l = -scipy.linalg.cho_solve(chol, g)
            L = -scipy.linalg.cho_solve(chol, G)
        else:
            # Projector form: H is singular (rank p_i); mu acts inside range(N) only, which gives
            # the same gains as the basis form (Z (H_z + mu I)^-1 Z^T).
            H_pinv = np.linalg.pinv(H + mu * Z, rtol=projector_rcond, hermitian=True)
            l = -H_pinv @ g
            L = -H_pinv @ G

        # Value function, regularised form (docs/method.md, 'Riccati recursion').
        LtG = L.T @ G
        S_i = Q_t + A_t.T @ S_next @ A_t + L.T @ H @ L + LtG + LtG.T
        S[i] = 0.5 * (S_i + S_i.T)
        s[i] = q_t + A_t.T @ s_plus + L.T @ (H @ l) + L.T @ g + G.T @ l
        d1 += float(l @ g)
        d2 += 0.5 * float(l @ H @ l)

        # Policy in original coordinates.
        Zl[i] = Z @ l
        k[i] = Theta + Zl[i]
        K[i] = Gamma + Z @ L
        ls[i], Ls[i], Hs[i] = l, L, H

    return BackwardResult(
        success=True, mu=mu, K=K, k=k, Zl=Zl, l=ls, L=Ls, H=Hs, S=S, s=s, d1=d1, d2=d2
    )


# --------------------------------------------------------------------------------------------
# Linear forward pass and multipliers (docs/method.md, 'Multipliers')
# --------------------------------------------------------------------------------------------


def forward_pass_linear(problem: LQProblem, K: np.ndarray, k: np.ndarray):
    """Roll the LQ policy du_i = k_i + K_i dx_i out through the linear dynamics from dx_0 = 0.

    Returns
    -------
    dx : (N+1, n) array
    du : (N, m) array
    """
    N, n, m = problem.N, problem.n, problem.m
    dx = np.zeros((N + 1, n))
    du = np.zeros((N, m))
    for i in range(N):
        du[i] = k[i] + K[i] @ dx[i]
        dx[i + 1] = problem.A[i] @ dx[i] + problem.B[i] @ du[i] + problem.b[i]
    return dx, du


def row_multipliers(
    problem: LQProblem,
    projections: list[Projection],
    S: np.ndarray,
    s: np.ndarray,
    dx: np.ndarray,
    du: np.ndarray,
) -> list[np.ndarray]:
    """Multipliers of the stacked rows of every stage (docs/method.md, 'Multipliers').

        nu_i = -(E_i^+)^T [ r_i + R_i du_i + P_i dx_i + B_i^T (s_{i+1} + S_{i+1} dx_{i+1}) ]

    s_{i+1} + S_{i+1} dx_{i+1} is the costate (the gradient of the value function of stage i+1,
    which does not contain the rows moved onto stage i). Exact for mu = 0 and rows of full rank;
    for dependent rows it is the minimum-norm choice.
    """
    nus = []
    for i, proj in enumerate(projections):
        costate = s[i + 1] + S[i + 1] @ dx[i + 1]
        grad_u = (
            problem.r[i] + problem.R[i] @ du[i] + problem.P[i] @ dx[i] + problem.B[i].T @ costate
        )
        nus.append(proj.multipliers(grad_u))
    return nus


# --------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------


@dataclass
class LQSolution:
    """Result of :func:`solve_lq`. When ``success`` is False the policy fields are None."""

    success: bool
    """False if a Cholesky factorisation failed (raise mu and retry)."""
    mu: float
    """Regularisation used."""
    failed_stage: int | None
    """Stage of the failed factorisation, else None."""
    dropped_rows: list[DroppedRow]
    """Pure-state rows not enforced (docs/method.md, 'Moving rows')."""
    infeasible_start: bool
    """A stage-0 row is violated by x_0."""
    row_origin: list[list[RowOrigin]]
    """Per stage i, where each row of E_i comes from."""
    Theta: np.ndarray
    """(N, m) particular solutions."""
    Gamma: np.ndarray
    """(N, m, n) constraint feedback."""
    Z: list[np.ndarray]
    """(m, p_i) nullspace bases (projector form: (m, m) projectors)."""
    eps: list[np.ndarray]
    """(k_i,) residuals e_i - E_i Theta_i (non-zero for conflicting rows)."""
    eps_norm: np.ndarray
    """(N,) norms of eps."""
    rank: np.ndarray
    """(N,) numerical ranks of E_i."""
    p: np.ndarray
    """(N,) free input dimensions m - rank."""
    K: np.ndarray | None = None
    """(N, m, n) feedback gains K_i = Gamma_i + Z_i L_i."""
    k: np.ndarray | None = None
    """(N, m) feedforward k_i = Theta_i + Z_i l_i."""
    Zl: np.ndarray | None = None
    """(N, m) nullspace part of the feedforward."""
    l: list | None = None
    L: list | None = None
    S: np.ndarray | None = None
    """(N+1, n, n) value-function Hessians S_i."""
    s: np.ndarray | None = None
    """(N+1, n) value-function gradients s_i."""
    d1: float | None = None
    d2: float | None = None
    dx: np.ndarray | None = None
    """(N+1, n) state deviations of the linear forward pass (dx_0 = 0)."""
    du: np.ndarray | None = None
    """(N, m) input deviations."""
    nu: list | None = None
    """Per stage i, multipliers of the rows of E_i (order of ``row_origin[i]``)."""
    nu_state: list | None = None
    """Per stage i = 0..N, multipliers of the rows of C_i (NaN for dropped rows)."""
    nu_input: list | None = None
    """Per stage i = 0..N-1, multipliers of the state-input rows Eu_i."""


def assemble_solution(problem, stages, dropped, infeasible_start, projections, bw: BackwardResult):
    N = problem.N
    sol = LQSolution(
        success=bw.success,
        mu=bw.mu,
        failed_stage=bw.failed_stage,
        dropped_rows=dropped,
        infeasible_start=infeasible_start,
        row_origin=[st.origin for st in stages],
        Theta=np.array([pr.Theta for pr in projections]).reshape(N, problem.m),
        Gamma=np.array([pr.Gamma for pr in projections]).reshape(N, problem.m, problem.n),
        Z=[pr.Z for pr in projections],
        eps=[pr.eps for pr in projections],
        eps_norm=np.array([pr.eps_norm for pr in projections]),
        rank=np.array([pr.rank for pr in projections], dtype=int),
        p=np.array([pr.p for pr in projections], dtype=int),
    )
    if not bw.success:
        return sol

    dx, du = forward_pass_linear(problem, bw.K, bw.k)
    nu = row_multipliers(problem, projections, bw.S, bw.s, dx, du)

    # Map the stacked multipliers back to the rows as the user gave them.
    nu_state = [np.full(C.shape[0], np.nan) for C in problem.C]
    nu_input = [np.full(Eu.shape[0], np.nan) for Eu in problem.Eu]
    for i, st in enumerate(stages):
        for value, org in zip(nu[i], st.origin):
            target = nu_input if org.kind == "u" else nu_state
            target[org.stage][org.row] = value

    sol.K, sol.k, sol.Zl, sol.l, sol.L = bw.K, bw.k, bw.Zl, bw.l, bw.L
    sol.S, sol.s, sol.d1, sol.d2 = bw.S, bw.s, bw.d1, bw.d2
    sol.dx, sol.du = dx, du
    sol.nu, sol.nu_state, sol.nu_input = nu, nu_state, nu_input
    return sol


def solve_lq(
    problem: LQProblem,
    mu: float = 0.0,
    *,
    nullspace: Literal["basis", "projector"] = "basis",
    scale_rows: bool = True,
    tau_rank: float = TAU_RANK,
    sigma_floor: float = SIGMA_FLOOR,
    tau_rd: float = TAU_RD,
) -> LQSolution:
    """Solve the equality-constrained LQ problem by projection and Riccati ('Riccati recursion').

    Parameters
    ----------
    problem : LQProblem
    mu : float
        Regularisation of the reduced Hessians (0 gives the exact LQ solution).
    nullspace : {'basis', 'projector'}
        Orthonormal basis with Cholesky (default) or the [BVJ] projector with pseudo-inverse.
    scale_rows, tau_rank, sigma_floor : see :func:`toolkit.planner.projection.project_constraints`.
    tau_rd : float
        Relative-degree threshold of :func:`stack_stage_constraints`.

    Returns
    -------
    LQSolution
        Check ``success``; on a failed Cholesky only the projection fields are filled.
    """
    stages, dropped, infeasible_start = stack_stage_constraints(problem, tau_rd=tau_rd)
    projections = project_stages(
        stages, nullspace=nullspace, scale_rows=scale_rows, tau_rank=tau_rank, sigma_floor=sigma_floor
    )
    bw = backward_pass(problem, projections, mu, nullspace=nullspace)
    return assemble_solution(problem, stages, dropped, infeasible_start, projections, bw)


def solve_lq_regularised(
    problem: LQProblem,
    mu: float = 1e-6,
    *,
    mu_min: float = 1e-8,
    mu_max: float = 1e6,
    timings: dict | None = None,
    **kwargs,
) -> LQSolution:
    """:func:`solve_lq` with the mu schedule ('Riccati recursion'): on failure mu <- max(10 mu, mu_min), retry.

    The projection is computed once. Returns the last (failed) solution if mu exceeds mu_max
    (``solution.mu`` is the mu of the last backward pass). ``timings``: a dict whose "project",
    "backward" and "forward" entries are increased by the seconds spent in each phase.
    """
    tau_rd = kwargs.pop("tau_rd", TAU_RD)
    nullspace = kwargs.get("nullspace", "basis")
    clock = _PhaseClock(timings)
    stages, dropped, infeasible_start = stack_stage_constraints(problem, tau_rd=tau_rd)
    projections = project_stages(stages, **kwargs)
    clock.lap("project")
    while True:
        bw = backward_pass(problem, projections, mu, nullspace=nullspace)
        if bw.success or mu >= mu_max:
            break
        mu = min(max(10.0 * mu, mu_min), mu_max)
    clock.lap("backward")
    solution = assemble_solution(problem, stages, dropped, infeasible_start, projections, bw)
    clock.lap("forward")
    return solution


class _PhaseClock:
    """Adds the time since the last lap to ``timings[phase]`` (nothing when timings is None)."""

    def __init__(self, timings: dict | None):
        self.timings, self.t = timings, time.perf_counter()

    def lap(self, phase: str) -> None:
        now = time.perf_counter()
        if self.timings is not None:
            self.timings[phase] = self.timings.get(phase, 0.0) + now - self.t
        self.t = now
