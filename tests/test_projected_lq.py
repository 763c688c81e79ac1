"""Oracle tests of the projected (nullspace) constrained LQ solve (docs/method.md, 'Test oracles', items 1-5).

The reference is a dense KKT solve of the whole equality-constrained QP over all dx_0..dx_N and
du_0..du_{N-1}, written here independently of the solver. Multiplier convention (both sides):
L = J + nu^T (row(dx, du) - rhs), so grad J + (row Jacobian)^T nu = 0 and dJ*/d(rhs) = -nu.
"""

import numpy as np
import pytest
import scipy.linalg

from toolkit.planner.lq import LQProblem, solve_lq, solve_lq_regularised
from toolkit.planner.projection import (
    project_constraints,
    project_constraints_projector,
    project_prioritized,
)

ATOL_KKT = 1e-9  # projected solve vs dense KKT, dx and du (docs/method.md, 'Test oracles')
ATOL_RESIDUAL = 1e-12  # constraint residual of the projected solution (docs/method.md, 'Test oracles')
ATOL_MULT = 1e-9  # 'Multipliers' vs KKT multipliers (docs/method.md, 'Test oracles')
ATOL_EXACT = 1e-12  # identities that hold to rounding (closed forms, duplicates)

# --------------------------------------------------------------------------------------------
# Fixtures: random problems and the dense KKT oracle
# --------------------------------------------------------------------------------------------


def random_spd_stage(rng, n, m):
    """Q (n,n), R (m,m), P (m,n) with [[Q, P^T], [P, R]] positive definite."""
    M = rng.standard_normal((n + m, n + m))
    W = M @ M.T / (n + m) + 0.5 * np.eye(n + m)
    return W[:n, :n], W[n:, n:], W[n:, :n]


def random_problem(
    rng, n=7, m=7, N=25, max_rows=3, terminal_rows=2, state_input_rows=True, A=None, B=None
):
    """Random LTV problem with 0..max_rows pure-state rows per stage 1..N and defects."""
    As = np.array([np.eye(n) + 0.1 * rng.standard_normal((n, n)) for _ in range(N)]) if A is None else A
    Bs = (
        np.array([0.5 * np.eye(n, m) + 0.2 * rng.standard_normal((n, m)) for _ in range(N)])
        if B is None
        else B
    )
    Q, R, P = zip(*(random_spd_stage(rng, n, m) for _ in range(N)))
    QN = random_spd_stage(rng, n, 1)[0]
    C, d = [np.zeros((0, n))], [np.zeros(0)]
    for i in range(1, N + 1):
        k = terminal_rows if i == N else int(rng.integers(0, max_rows + 1))
        C.append(rng.standard_normal((k, n)))
        d.append(0.3 * rng.standard_normal(k))
    D, Eu, eu = None, None, None
    if state_input_rows:
        D, Eu, eu = [], [], []
        for _ in range(N):
            k = int(rng.random() < 0.3)
            D.append(rng.standard_normal((k, n)))
            Eu.append(rng.standard_normal((k, m)))
            eu.append(0.3 * rng.standard_normal(k))
    return LQProblem(
        A=As,
        B=Bs,
        b=0.1 * rng.standard_normal((N, n)),
        q=rng.standard_normal((N, n)),
        Q=np.array(Q),
        r=rng.standard_normal((N, m)),
        R=np.array(R),
        P=np.array(P),
        q_terminal=rng.standard_normal(n),
        Q_terminal=QN,
        C=C,
        d=d,
        D=D,
        Eu=Eu,
        eu=eu,
    )


def kinematic_problem(rng, N=20, n=7, dt=0.05, diagonal=False):
    """x+ = x + dt u (A = I, B = dt I, b = 0), random or diagonal weights, P = 0 if diagonal."""
    if diagonal:
        Q = np.array([np.diag(rng.uniform(0.5, 2.0, n)) for _ in range(N)])
        R = np.array([np.diag(rng.uniform(0.5, 2.0, n)) for _ in range(N)])
        P = np.zeros((N, n, n))
        QN = np.diag(rng.uniform(0.5, 2.0, n))
    else:
        Q, R, P = map(np.array, zip(*(random_spd_stage(rng, n, n) for _ in range(N))))
        QN = random_spd_stage(rng, n, 1)[0]
    return LQProblem(
        A=np.array([np.eye(n)] * N),
        B=np.array([dt * np.eye(n)] * N),
        b=np.zeros((N, n)),
        q=rng.standard_normal((N, n)),
        Q=Q,
        r=rng.standard_normal((N, n)),
        R=R,
        P=P,
        q_terminal=rng.standard_normal(n),
        Q_terminal=QN,
    )


def with_rows(problem, C=None, d=None, D=None, Eu=None, eu=None, **overrides):
    """Copy of ``problem`` with other rows (and optionally other data)."""
    fields = dict(
        A=problem.A,
        B=problem.B,
        b=problem.b,
        q=problem.q,
        Q=problem.Q,
        r=problem.r,
        R=problem.R,
        P=problem.P,
        q_terminal=problem.q_terminal,
        Q_terminal=problem.Q_terminal,
        C=C,
        d=d,
        D=D,
        Eu=Eu,
        eu=eu,
    )
    fields.update(overrides)
    return LQProblem(**fields)


def rows_at(problem, rows: dict):
    """C, d lists with the given {stage: (C_i, d_i)} and no other pure-state rows."""
    C = [np.zeros((0, problem.n)) for _ in range(problem.N + 1)]
    d = [np.zeros(0) for _ in range(problem.N + 1)]
    for i, (Ci, di) in rows.items():
        C[i], d[i] = np.atleast_2d(Ci), np.atleast_1d(di)
    return C, d


def lq_cost(problem, dx, du):
    """Quadratic model cost J(dx, du) of docs/method.md, 'Local model' (without constants)."""
    J = 0.0
    for i in range(problem.N):
        J += problem.q[i] @ dx[i] + problem.r[i] @ du[i]
        J += 0.5 * dx[i] @ problem.Q[i] @ dx[i] + 0.5 * du[i] @ problem.R[i] @ du[i]
        J += du[i] @ problem.P[i] @ dx[i]
    J += problem.q_terminal @ dx[-1] + 0.5 * dx[-1] @ problem.Q_terminal @ dx[-1]
    return J


def dense_kkt(problem, use_lstsq=False):
    """Dense KKT solve of the whole LQ problem.

    Variables z = [dx_0..dx_N, du_0..du_{N-1}], equality rows G z = g, Lagrangian
    J + lambda^T (G z - g): [[H, G^T], [G, 0]] [z; lambda] = [-h; g].

    Returns dx (N+1, n), du (N, m), multipliers of C_i rows (list, i = 0..N), of Eu_i rows.
    """
    N, n, m = problem.N, problem.n, problem.m
    nz = (N + 1) * n + N * m

    def ix(i):
        return slice(i * n, (i + 1) * n)

    def iu(i):
        return slice((N + 1) * n + i * m, (N + 1) * n + (i + 1) * m)

    H = np.zeros((nz, nz))
    h = np.zeros(nz)
    for i in range(N):
        H[ix(i), ix(i)] = problem.Q[i]
        H[iu(i), iu(i)] = problem.R[i]
        H[iu(i), ix(i)] = problem.P[i]
        H[ix(i), iu(i)] = problem.P[i].T
        h[ix(i)] = problem.q[i]
        h[iu(i)] = problem.r[i]
    H[ix(N), ix(N)] = problem.Q_terminal
    h[ix(N)] = problem.q_terminal

    G_rows, g_rows = [], []
    tags = []  # ('x', stage, row) / ('u', stage, row) / other

    def add(block_list, rhs, tag):
        row = np.zeros((len(rhs), nz))
        for sl, M in block_list:
            row[:, sl] = M
        G_rows.append(row)
        g_rows.append(rhs)
        tags.extend(tag(j) for j in range(len(rhs)))

    add([(ix(0), np.eye(n))], np.zeros(n), lambda j: ("x0", 0, j))
    for i in range(N):
        add(
            [(ix(i), problem.A[i]), (iu(i), problem.B[i]), (ix(i + 1), -np.eye(n))],
            -problem.b[i],
            lambda j, i=i: ("dyn", i, j),
        )
    for i in range(1, N + 1):
        if problem.C[i].shape[0]:
            add([(ix(i), problem.C[i])], problem.d[i], lambda j, i=i: ("x", i, j))
    for i in range(N):
        if problem.Eu[i].shape[0]:
            add(
                [(ix(i), problem.D[i]), (iu(i), problem.Eu[i])],
                problem.eu[i],
                lambda j, i=i: ("u", i, j),
            )
    G = np.vstack(G_rows)
    g = np.concatenate(g_rows)
    nc = G.shape[0]
    KKT = np.block([[H, G.T], [G, np.zeros((nc, nc))]])
    rhs = np.concatenate([-h, g])
    if use_lstsq:
        sol = np.linalg.lstsq(KKT, rhs, rcond=None)[0]
    else:
        sol = np.linalg.solve(KKT, rhs)
    z, lam = sol[:nz], sol[nz:]
    dx = z[: (N + 1) * n].reshape(N + 1, n)
    du = z[(N + 1) * n :].reshape(N, m)
    nu_state = [np.zeros(C.shape[0]) for C in problem.C]
    nu_input = [np.zeros(E.shape[0]) for E in problem.Eu]
    for value, (kind, i, j) in zip(lam, tags):
        if kind == "x":
            nu_state[i][j] = value
        elif kind == "u":
            nu_input[i][j] = value
    return dx, du, nu_state, nu_input


def constraint_residual(problem, dx, du):
    """Largest |row(dx, du) - rhs| over all pure-state (i >= 1) and state-input rows."""
    res = [0.0]
    for i in range(1, problem.N + 1):
        if problem.C[i].shape[0]:
            res.append(np.max(np.abs(problem.C[i] @ dx[i] - problem.d[i])))
    for i in range(problem.N):
        if problem.Eu[i].shape[0]:
            r = problem.D[i] @ dx[i] + problem.Eu[i] @ du[i] - problem.eu[i]
            res.append(np.max(np.abs(r)))
    return max(res)


def max_abs(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b)), initial=0.0))


def cat(vs):
    vs = [v for v in vs if v.size]
    return np.concatenate(vs) if vs else np.zeros(0)


# --------------------------------------------------------------------------------------------
# docs/method.md, 'Test oracles', 1: Projected LQ = KKT; basis form = projector form
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_projected_matches_kkt(seed):
    rng = np.random.default_rng(seed)
    problem = random_problem(rng)
    assert sum(C.shape[0] for C in problem.C) > 20  # the rows really are there
    assert problem.C[problem.N].shape[0] > 0  # terminal rows

    sol = solve_lq(problem)
    assert sol.success
    assert not sol.dropped_rows
    dx_kkt, du_kkt, _, _ = dense_kkt(problem)

    err_u = max_abs(sol.du, du_kkt)
    err_x = max_abs(sol.dx, dx_kkt)
    residual = constraint_residual(problem, sol.dx, sol.du)
    print(f"seed {seed}: |du-du_kkt| {err_u:.2e}, |dx-dx_kkt| {err_x:.2e}, residual {residual:.2e}")
    assert err_u < ATOL_KKT
    assert err_x < ATOL_KKT
    assert residual < ATOL_RESIDUAL
    assert max(sol.eps_norm) < ATOL_RESIDUAL  # consistent rows: nothing left over
    assert np.all(sol.dx[0] == 0.0)
    # The solution is not trivial (so the comparison means something).
    assert np.max(np.abs(sol.du)) > 1e-2

    # Projector form ([BVJ]/[GB], pinv of N^T R N) gives the same du.
    sol_proj = solve_lq(problem, nullspace="projector")
    err_proj = max_abs(sol_proj.du, sol.du)
    print(f"seed {seed}: |du_projector - du_basis| {err_proj:.2e}")
    assert err_proj < ATOL_KKT


def test_projection_basis_and_projector_families_agree():
    rng = np.random.default_rng(10)
    m, n = 7, 7
    for k in range(0, m + 1):
        E, F, e = rng.standard_normal((k, m)), rng.standard_normal((k, n)), rng.standard_normal(k)
        basis = project_constraints(E, F, e)
        proj = project_constraints_projector(E, F, e)
        Z = basis.Z
        assert Z.shape == (m, m - k)
        assert max_abs(Z.T @ Z, np.eye(m - k)) < ATOL_EXACT
        if k and Z.size:
            assert np.max(np.abs(E @ Z)) < ATOL_EXACT
        assert max_abs(Z @ Z.T, proj.Z) < 1e-10  # N = Z Z^T
        assert max_abs(basis.Theta, proj.Theta) < 1e-10
        assert max_abs(basis.Gamma, proj.Gamma) < 1e-10
        # Theta is the minimum-norm solution; Gamma = -E^+ F.
        assert max_abs(basis.Theta, np.linalg.lstsq(E, e, rcond=None)[0] if k else 0) < 1e-10
        if k:
            assert max_abs(basis.Gamma, -np.linalg.pinv(E) @ F) < 1e-10
            assert max_abs(E @ basis.Theta, e) < ATOL_EXACT  # full row rank: met exactly


# --------------------------------------------------------------------------------------------
# docs/method.md, 'Test oracles', 2: Multipliers
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_multipliers_match_kkt(seed):
    rng = np.random.default_rng(seed)
    problem = random_problem(rng)
    sol = solve_lq(problem)
    _, _, nu_x_kkt, nu_u_kkt = dense_kkt(problem)

    nu_x = cat(sol.nu_state[1:])
    nu_x_ref = cat(nu_x_kkt[1:])
    nu_u = cat(sol.nu_input)
    nu_u_ref = cat(nu_u_kkt)
    assert nu_x.size > 20 and nu_u.size > 0
    err_x = max_abs(nu_x, nu_x_ref)
    err_u = max_abs(nu_u, nu_u_ref)
    print(
        f"seed {seed}: |nu_x - kkt| {err_x:.2e} (scale {np.max(np.abs(nu_x_ref)):.1e}), "
        f"|nu_u - kkt| {err_u:.2e}"
    )
    assert np.max(np.abs(nu_x_ref)) > 1e-2  # non-trivial multipliers
    assert err_x < ATOL_MULT
    assert err_u < ATOL_MULT


def test_multiplier_sign_convention_is_sensitivity():
    """dJ*/d(d_c) = -nu_c: the multiplier of L = J + nu^T (C dx - d)."""
    rng = np.random.default_rng(5)
    problem = random_problem(rng, N=10, state_input_rows=False)
    sol = solve_lq(problem)
    stage = next(i for i in range(1, problem.N + 1) if problem.C[i].shape[0])
    delta = 1e-3

    def optimal_cost(shift):
        d = [v.copy() for v in problem.d]
        d[stage][0] += shift
        s = solve_lq(with_rows(problem, C=problem.C, d=d))
        return lq_cost(problem, s.dx, s.du)

    # J* is quadratic in d, so the central difference is exact up to rounding.
    dJ = (optimal_cost(delta) - optimal_cost(-delta)) / (2 * delta)
    print(f"dJ/dd {dJ:.6e}, -nu {-sol.nu_state[stage][0]:.6e}")
    assert abs(dJ + sol.nu_state[stage][0]) < 1e-7 * max(1.0, abs(dJ))


# --------------------------------------------------------------------------------------------
# docs/method.md, 'Test oracles', 3: Unconstrained limit
# --------------------------------------------------------------------------------------------


def plain_riccati(problem):
    """Textbook unconstrained iLQR backward pass (Q-function form), independent of the solver."""
    N, n, m = problem.N, problem.n, problem.m
    V_xx, V_x = problem.Q_terminal.copy(), problem.q_terminal.copy()
    K, k = np.zeros((N, m, n)), np.zeros((N, m))
    S, s = np.zeros((N + 1, n, n)), np.zeros((N + 1, n))
    S[N], s[N] = V_xx, V_x
    d1 = d2 = 0.0
    for i in range(N - 1, -1, -1):
        A, B, b = problem.A[i], problem.B[i], problem.b[i]
        lam = V_x + V_xx @ b
        Q_x = problem.q[i] + A.T @ lam
        Q_u = problem.r[i] + B.T @ lam
        Q_xx = problem.Q[i] + A.T @ V_xx @ A
        Q_uu = problem.R[i] + B.T @ V_xx @ B
        Q_ux = problem.P[i] + B.T @ V_xx @ A
        K[i] = -np.linalg.solve(Q_uu, Q_ux)
        k[i] = -np.linalg.solve(Q_uu, Q_u)
        V_xx = Q_xx - Q_ux.T @ np.linalg.solve(Q_uu, Q_ux)
        V_xx = 0.5 * (V_xx + V_xx.T)
        V_x = Q_x - Q_ux.T @ np.linalg.solve(Q_uu, Q_u)
        S[i], s[i] = V_xx, V_x
        d1 += k[i] @ Q_u
        d2 += 0.5 * k[i] @ Q_uu @ k[i]
    return K, k, S, s, d1, d2


def test_unconstrained_equals_plain_riccati():
    rng = np.random.default_rng(3)
    problem = random_problem(rng, max_rows=0, terminal_rows=0, state_input_rows=False)
    sol = solve_lq(problem)
    assert np.all(sol.p == problem.m) and np.all(sol.rank == 0)
    assert all(np.array_equal(Z, np.eye(problem.m)) for Z in sol.Z)
    assert np.all(sol.Theta == 0) and np.all(sol.Gamma == 0)

    K, k, S, s, d1, d2 = plain_riccati(problem)
    errs = {
        "K": max_abs(sol.K, K) / np.max(np.abs(K)),
        "k": max_abs(sol.k, k) / np.max(np.abs(k)),
        "S": max_abs(sol.S, S) / np.max(np.abs(S)),
        "s": max_abs(sol.s, s) / np.max(np.abs(s)),
        "d1": abs(sol.d1 - d1) / abs(d1),
        "d2": abs(sol.d2 - d2) / abs(d2),
    }
    print("relative errors vs plain Riccati:", {k_: f"{v:.1e}" for k_, v in errs.items()})
    assert all(v < 1e-10 for v in errs.values())
    # And the plain LQ optimum is the KKT optimum.
    dx_kkt, du_kkt, _, _ = dense_kkt(problem)
    assert max_abs(sol.du, du_kkt) < ATOL_KKT


def test_kinematic_diagonal_equals_per_joint_scalar_riccati():
    rng = np.random.default_rng(4)
    dt = 0.05
    problem = kinematic_problem(rng, N=30, dt=dt, diagonal=True)
    sol = solve_lq(problem)
    N, n = problem.N, problem.n

    # Per joint j: S+ = S_{i+1}, H = r + dt^2 S+, K = -dt S+ / H,
    # S = q + S+ - (dt S+)^2 / H; linear part g = r_lin + dt (s+), l = -g / H, s = q_lin + s+ - dt S+ g / H.
    for j in range(n):
        S_next, s_next = problem.Q_terminal[j, j], problem.q_terminal[j]
        for i in range(N - 1, -1, -1):
            Hj = problem.R[i][j, j] + dt**2 * S_next
            Kj = -dt * S_next / Hj
            g = problem.r[i][j] + dt * s_next
            lj = -g / Hj
            assert abs(sol.K[i][j, j] - Kj) < 1e-12 * max(1, abs(Kj))
            assert abs(sol.k[i][j] - lj) < 1e-12 * max(1, abs(lj))
            S_i = problem.Q[i][j, j] + S_next - (dt * S_next) ** 2 / Hj
            s_i = problem.q[i][j] + s_next - dt * S_next * g / Hj
            assert abs(sol.S[i][j, j] - S_i) < 1e-12 * max(1, abs(S_i))
            assert abs(sol.s[i][j] - s_i) < 1e-12 * max(1, abs(s_i))
            S_next, s_next = S_i, s_i
    # Decoupled: no cross-joint coupling in K and S.
    off = ~np.eye(n, dtype=bool)
    assert np.max(np.abs(sol.K[:, off])) < ATOL_EXACT
    assert np.max(np.abs(sol.S[:, off])) < ATOL_EXACT


# --------------------------------------------------------------------------------------------
# docs/method.md, 'Test oracles', 4: Joint-limit closed form ('Potential fields')
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("sigma", [1.0, -1.0])
def test_joint_limit_row_closed_form(sigma):
    rng = np.random.default_rng(7)
    dt = 0.01
    problem = kinematic_problem(rng, N=20, dt=dt)
    n = problem.n
    # An active arc: joint j pinned at stages 8..12 (rows on dx_{i+1}, so stages i = 7..11 change).
    j = 2
    arc = range(8, 13)
    deltas = {i: 0.05 * (1 + 0.1 * (i - 8)) for i in arc}
    C, d = rows_at(problem, {i: (sigma * np.eye(n)[j], deltas[i]) for i in arc})
    problem = with_rows(problem, C=C, d=d)
    sol = solve_lq(problem)
    assert sol.success

    e_j = np.eye(n)[j]
    for i1 in arc:
        i = i1 - 1  # the row at stage i+1 sets u_i
        expected_du = (sigma * deltas[i1] - sol.dx[i, j]) / dt
        assert abs(sol.du[i, j] - expected_du) < ATOL_EXACT * max(1, abs(expected_du))
        assert abs(sol.dx[i1, j] - sigma * deltas[i1]) < ATOL_EXACT
        assert max_abs(sol.K[i][j], -e_j / dt) < ATOL_EXACT / dt
        assert abs(sol.k[i][j] - sigma * deltas[i1] / dt) < ATOL_EXACT / dt
        Z = sol.Z[i]
        assert Z.shape == (n, n - 1)
        assert np.max(np.abs(Z[j])) < ATOL_EXACT  # joint j removed from the free inputs
        assert max_abs(Z @ Z.T, np.eye(n) - np.outer(e_j, e_j)) < ATOL_EXACT  # spans the rest
        assert sol.rank[i] == 1
    # Stages without rows are unconstrained.
    assert sol.p[0] == n and sol.p[-1] == n
    dx_kkt, du_kkt, _, _ = dense_kkt(problem)
    assert max_abs(sol.du, du_kkt) < ATOL_KKT


# --------------------------------------------------------------------------------------------
# docs/method.md, 'Test oracles', 5: Rank handling: duplicates, conflicts, k >= m; dropped rows; regularisation
# --------------------------------------------------------------------------------------------


def test_duplicate_rows_equal_single_row():
    rng = np.random.default_rng(11)
    base = random_problem(rng, N=12, max_rows=0, terminal_rows=0, state_input_rows=False)
    n, stage = base.n, 6
    c, dv = rng.standard_normal(n), 0.4
    single = with_rows(base, *rows_at(base, {stage: (c, dv)}))
    # Same row three times, once scaled by 2 (with a consistent right-hand side).
    dup = with_rows(base, *rows_at(base, {stage: (np.vstack([c, c, 2 * c]), [dv, dv, 2 * dv])}))
    s1, s3 = solve_lq(single), solve_lq(dup)
    print(f"duplicates: |du| diff {max_abs(s1.du, s3.du):.2e}, |dx| diff {max_abs(s1.dx, s3.dx):.2e}")
    assert s3.rank[stage - 1] == 1 and s3.p[stage - 1] == n - 1
    assert max_abs(s1.du, s3.du) < 1e-10
    assert max_abs(s1.dx, s3.dx) < 1e-10
    assert s3.eps_norm[stage - 1] < ATOL_EXACT
    assert abs(c @ s3.dx[stage] - dv) < ATOL_EXACT
    # Multipliers are not unique; their combination along the row is: nu = nu1 + nu2 + 2 nu3.
    nu1 = s1.nu_state[stage][0]
    nu3 = s3.nu_state[stage]
    assert abs(nu3 @ [1, 1, 2] - nu1) < ATOL_MULT
    _, du_kkt, _, _ = dense_kkt(dup, use_lstsq=True)
    assert max_abs(s3.du, du_kkt) < ATOL_KKT


def test_contradictory_rows_give_least_squares_and_report_eps():
    rng = np.random.default_rng(12)
    base = random_problem(rng, N=12, max_rows=0, terminal_rows=0, state_input_rows=False)
    n, stage = base.n, 5
    c = rng.standard_normal(n)
    d1, d2 = 0.2, 0.6

    # Equal rows, different targets: the compromise is the mean, eps = +-(d1-d2)/2.
    conflict = with_rows(base, *rows_at(base, {stage: (np.vstack([c, c]), [d1, d2])}))
    sol = solve_lq(conflict)
    assert sol.success
    assert abs(c @ sol.dx[stage] - 0.5 * (d1 + d2)) < ATOL_EXACT
    eps = sol.eps[stage - 1]
    assert max_abs(eps, [0.5 * (d1 - d2), 0.5 * (d2 - d1)]) < ATOL_EXACT
    assert abs(sol.eps_norm[stage - 1] - abs(d1 - d2) / np.sqrt(2)) < ATOL_EXACT
    assert sol.p[stage - 1] == n - 1  # Z still spans the free directions
    # Same result as the single row with the averaged target.
    mean = with_rows(base, *rows_at(base, {stage: (c, 0.5 * (d1 + d2))}))
    assert max_abs(solve_lq(mean).du, sol.du) < 1e-10

    # Theta is the minimum-norm least-squares solution of the stacked rows.
    E = np.vstack([c, c]) @ base.B[stage - 1]
    F = np.vstack([c, c]) @ base.A[stage - 1]
    e = np.array([d1, d2]) - np.vstack([c, c]) @ base.b[stage - 1]
    proj = project_constraints(E, F, e)
    assert max_abs(proj.Theta, np.linalg.lstsq(E, e, rcond=None)[0]) < ATOL_EXACT
    assert max_abs(sol.Theta[stage - 1], proj.Theta) < ATOL_EXACT
    # Row scaling is on by default in the projection: [c; 3c] = [d1; 3 d2] -> mean target.
    E3, e3 = np.array([[1.0, 0.0], [3.0, 0.0]]), np.array([d1, 3 * d2])
    assert abs(project_constraints(E3, np.zeros((2, 1)), e3).Theta[0] - 0.5 * (d1 + d2)) < ATOL_EXACT

    # Row scaling makes the compromise unit-consistent: [c; 3c] = [d1; 3 d2] still gives the mean,
    # while the unscaled least squares weights the second row 9:1.
    scaled = with_rows(base, *rows_at(base, {stage: (np.vstack([c, 3 * c]), [d1, 3 * d2])}))
    x_on = c @ solve_lq(scaled).dx[stage]
    x_off = c @ solve_lq(scaled, scale_rows=False).dx[stage]
    assert abs(x_on - 0.5 * (d1 + d2)) < ATOL_EXACT
    assert abs(x_off - (d1 + 9 * d2) / 10) < ATOL_EXACT


@pytest.mark.parametrize("k_rows", [7, 9])
def test_k_at_least_m_gives_p_zero(monkeypatch, k_rows):
    rng = np.random.default_rng(13)
    base = random_problem(rng, N=10, max_rows=0, terminal_rows=0, state_input_rows=False)
    n, stage = base.n, 4
    Cs = rng.standard_normal((k_rows, n))
    y = rng.standard_normal(n)
    problem = with_rows(base, *rows_at(base, {stage: (Cs, Cs @ y), 8: (Cs[:2], [0.1, -0.2])}))

    calls = []
    real = scipy.linalg.cho_factor
    monkeypatch.setattr(scipy.linalg, "cho_factor", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    sol = solve_lq(problem)
    assert sol.success
    assert sol.p[stage - 1] == 0 and sol.rank[stage - 1] == n
    assert sol.Z[stage - 1].shape == (n, 0)
    assert len(calls) == problem.N - 1  # no Cholesky at the fully constrained stage
    assert max_abs(sol.dx[stage], y) < 1e-11
    assert sol.eps_norm[stage - 1] < 1e-11
    _, du_kkt, _, _ = dense_kkt(problem, use_lstsq=k_rows > n)
    err = max_abs(sol.du, du_kkt)
    print(f"k = {k_rows}: |du - du_kkt| {err:.2e}")
    assert err < ATOL_KKT


def test_relative_degree_row_is_dropped_and_reported():
    rng = np.random.default_rng(14)
    base = random_problem(rng, N=10, max_rows=0, terminal_rows=0, state_input_rows=False)
    n, stage, j = base.n, 6, 3
    B = base.B.copy()
    B[stage - 1][:, j] = 0.0  # input j cannot move anything at stage 5 ...
    B[stage - 1][j, :] = 0.0  # ... and nothing moves x_j: the row e_j has c B = 0
    other = rng.standard_normal(n)
    C, d = rows_at(base, {stage: (np.vstack([np.eye(n)[j], other]), [0.3, 0.1])})
    C[0], d[0] = np.eye(n)[:1], np.array([0.5])  # a violated stage-0 row
    problem = with_rows(base, C=C, d=d, B=B)
    sol = solve_lq(problem)
    reasons = {(r.stage, r.row): r.reason for r in sol.dropped_rows}
    assert reasons == {(stage, 0): "relative_degree", (0, 0): "stage0"}
    assert sol.infeasible_start
    assert np.isnan(sol.nu_state[stage][0]) and np.isfinite(sol.nu_state[stage][1])
    # Same as the problem without the dropped rows.
    ref = with_rows(base, *rows_at(base, {stage: (other, 0.1)}), B=B)
    assert max_abs(solve_lq(ref).du, sol.du) < ATOL_EXACT


def test_failed_cholesky_is_reported_and_mu_raised():
    rng = np.random.default_rng(15)
    problem = random_problem(rng, N=6, max_rows=1, terminal_rows=0, state_input_rows=False)
    R = problem.R.copy()
    R[-1] = -np.eye(problem.m)  # H_{N-1} = R + B^T Q_N B can be indefinite
    Q_terminal = 1e-3 * np.eye(problem.n)
    bad = with_rows(problem, C=problem.C, d=problem.d, R=R, Q_terminal=Q_terminal)
    sol = solve_lq(bad)
    assert not sol.success and sol.failed_stage == problem.N - 1 and sol.K is None
    reg = solve_lq_regularised(bad, mu=1e-6)
    assert reg.success and reg.mu > 0.5  # H_{N-1} has eigenvalues near -1
    assert not solve_lq(bad, mu=reg.mu / 10).success  # the schedule stopped at the first good mu
    assert np.isfinite(reg.du).all()


# --------------------------------------------------------------------------------------------
# Priorities (docs/method.md, 'Projection')
# --------------------------------------------------------------------------------------------


def test_priorities_single_level_equals_plain_projection():
    rng = np.random.default_rng(16)
    E, F, e = rng.standard_normal((3, 7)), rng.standard_normal((3, 5)), rng.standard_normal(3)
    a = project_constraints(E, F, e)
    b = project_prioritized([(E, F, e)], 7, 5)
    assert a.rank == b.rank == 3
    assert max_abs(a.Theta, b.Theta) < ATOL_EXACT
    assert max_abs(a.Gamma, b.Gamma) < ATOL_EXACT
    assert max_abs(a.Z @ a.Z.T, b.Z @ b.Z.T) < ATOL_EXACT


def test_priorities_higher_level_wins_conflict():
    rng = np.random.default_rng(17)
    m, n = 7, 4
    # Level 0: u_0 + F0 dx = 1. Level 1: u_0 = 2 (conflicts), u_0 + u_1 = 3, 2 u_0 = 4 (dependent).
    E0, F0, e0 = np.eye(m)[:1], rng.standard_normal((1, n)), np.array([1.0])
    E1 = np.vstack([np.eye(m)[0], np.eye(m)[0] + np.eye(m)[1], 2 * np.eye(m)[0]])
    F1, e1 = np.zeros((3, n)), np.array([2.0, 3.0, 4.0])
    pr = project_prioritized([(E0, F0, e0), (np.zeros((0, m)), np.zeros((0, n)), []), (E1, F1, e1)], m, n)
    assert pr.rank == 2 and pr.Z.shape == (m, m - 2)
    assert max_abs(pr.Z.T @ pr.Z, np.eye(m - 2)) < ATOL_EXACT
    assert np.max(np.abs(pr.Z[:2])) < ATOL_EXACT
    # Level 0 holds exactly for every dx and v; level 1 only in the direction level 0 leaves free.
    for _ in range(3):
        dx, v = rng.standard_normal(n), rng.standard_normal(m - 2)
        du = pr.Theta + pr.Gamma @ dx + pr.Z @ v
        assert abs(E0 @ du + F0 @ dx - e0)[0] < ATOL_EXACT
        assert abs(du[0] + du[1] - 3.0) < ATOL_EXACT  # met inside the freedom level 0 leaves
    assert max_abs(pr.eps[0], 0.0) < ATOL_EXACT
    assert max_abs(pr.eps[1:], [1.0, 0.0, 2.0]) < ATOL_EXACT
    # A flat stack would instead compromise on u_0.
    flat = project_constraints(np.vstack([E0, E1]), np.vstack([F0, F1]), np.concatenate([e0, e1]))
    assert abs(flat.eps[0]) > 0.1
