"""The elastic QP of a step (toolkit/planner/l1qp.py) against Ipopt on the same QP, and the step it
gives the planner, C against NumPy."""

from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest

from toolkit import Robot
from toolkit.planner import l1qp


def random_qp(seed, N=12, n=3, nc=2, dt=0.1):
    """A seeded LQ model (A = I, B = dt I) with nc clearance rows per stage, some violated at d = 0
    (one by more than a stage can restore), and velocity rows |u_bar + du| <= vmax; returns
    (model, h0, Gx, Gu)."""
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(N, n, n))
    model = SimpleNamespace(
        A=np.repeat(np.eye(n)[None], N, 0), B=np.repeat(dt * np.eye(n)[None], N, 0),
        q=rng.normal(size=(N, n)), Q=np.einsum("inm,ikm->ink", L, L) * 0.1,
        r=rng.normal(size=(N, n)) * 0.1, R=np.repeat(np.diag(rng.uniform(0.05, 0.2, n))[None], N, 0),
        P=np.zeros((N, n, n)), q_terminal=rng.normal(size=n), Q_terminal=np.eye(n) * 2.0)
    Gx = rng.normal(size=(N + 1, nc, n))
    rho_x = rng.uniform(-0.05, 0.3, size=(N + 1, nc))
    rho_x[1, 0] = -1.0  # out of reach of one stage within the velocity limits: stays elastic
    vmax, u_bar = 1.0, rng.uniform(-0.9, 0.9, size=(N, n))
    rho_u = np.full((N + 1, 2 * n), np.inf)
    rho_u[1:, 0::2], rho_u[1:, 1::2] = vmax - u_bar, vmax + u_bar
    Gu = np.zeros((2 * n, n))
    Gu[0::2], Gu[1::2] = -np.eye(n), np.eye(n)
    return model, np.hstack([rho_x, rho_u]), Gx, Gu


def ipopt_qp(model, h0, Gx, Gu, w, mu):
    """The same S-l1QP by direct transcription, solved by Ipopt to 1e-12."""
    N, n, m = model.B.shape
    nc = Gx.shape[1]
    opti = ca.Opti()
    dx, du = opti.variable(n, N + 1), opti.variable(m, N)
    opti.subject_to(dx[:, 0] == 0)
    f = 0
    for i in range(N):
        opti.subject_to(dx[:, i + 1] == ca.mtimes(ca.DM(model.A[i]), dx[:, i]) + ca.mtimes(ca.DM(model.B[i]), du[:, i]))
        f += (ca.dot(ca.DM(model.q[i]), dx[:, i]) + ca.dot(ca.DM(model.r[i]), du[:, i]) + 0.5 * ca.bilin(ca.DM(model.Q[i]), dx[:, i], dx[:, i])
              + 0.5 * ca.bilin(ca.DM(model.R[i] + mu * np.eye(m)), du[:, i], du[:, i]))
    f += ca.dot(ca.DM(model.q_terminal), dx[:, N]) + 0.5 * ca.bilin(ca.DM(model.Q_terminal), dx[:, N], dx[:, N])
    for i in range(1, N + 1):
        for c in range(h0.shape[1]):
            if not np.isfinite(h0[i, c]):
                continue
            g = ca.dot(ca.DM(Gx[i, c]), dx[:, i]) if c < nc else ca.dot(ca.DM(Gu[c - nc]), du[:, i - 1])
            t = opti.variable()
            opti.subject_to(h0[i, c] + g + t >= 0)
            opti.subject_to(t >= 0)
            f += w * t
    opti.minimize(f)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "tol": 1e-12, "sb": "yes"})
    sol = opti.solve()
    return np.array(sol.value(dx)).T, np.array(sol.value(du)).T.reshape(N, m), float(sol.value(f))


def objective(model, h0, Gx, Gu, w, mu, dx, du):
    """f(d) + w sum max(0, -h(d)) over the QP's rows."""
    nc = Gx.shape[1]
    rows = np.isfinite(h0)
    rows[0] = False
    change = np.zeros_like(h0)
    change[:, :nc] = np.einsum("icn,in->ic", Gx, dx)
    change[1:, nc:] = du @ Gu.T
    h = np.where(rows, h0 + change, 0.0)
    m = du.shape[1]
    return float(np.einsum("in,in->", model.q, dx[:-1]) + np.einsum("im,im->", model.r, du)
                 + 0.5 * np.einsum("in,inj,ij->", dx[:-1], model.Q, dx[:-1])
                 + 0.5 * np.einsum("im,imj,ij->", du, model.R + mu * np.eye(m), du)
                 + model.q_terminal @ dx[-1] + 0.5 * dx[-1] @ model.Q_terminal @ dx[-1]
                 + w * np.sum(np.maximum(0.0, -h)))


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_elastic_qp_matches_ipopt_on_the_same_qp(seed):
    """The oracle's tolerance is the interior point's own: its objective lies above the optimum
    (Ipopt's, tol 1e-12) by at most the duality gap sum (s lambda + t nu) = 2 M gap (1e-6 here), and
    its step within sqrt(2 gap_total / lambda_min(R)) of Ipopt's (strong convexity; 1e-2)."""
    model, h0, Gx, Gu = random_qp(seed)
    w, mu = 10.0, 1e-6
    sol = l1qp.solve(model, h0, Gx, Gu, w, mu)
    assert sol.success and sol.gap <= l1qp.GAP
    dx, du, _ = ipopt_qp(model, h0, Gx, Gu, w, mu)
    rows = np.isfinite(h0)
    rows[0] = False
    gap_total = 2 * rows.sum() * sol.gap
    f_ip = objective(model, h0, Gx, Gu, w, mu, sol.dx, sol.du)
    f_opt = objective(model, h0, Gx, Gu, w, mu, dx, du)
    assert -1e-8 <= f_ip - f_opt <= gap_total + 1e-8
    bound = np.sqrt(2 * gap_total / np.min(np.linalg.eigvalsh(model.R[0]))) + 1e-6
    assert np.max(np.abs(sol.du - du)) <= bound
    # the policy reproduces the step: u = k + K dx along the linear dynamics is du
    xs = np.zeros_like(sol.dx)
    for i in range(model.B.shape[0]):
        xs[i + 1] = xs[i] + 0.1 * (sol.k[i] + sol.K[i] @ xs[i])
    assert np.max(np.abs(xs - sol.dx)) < 1e-12
    # rows left violated in the linearisation are elastic, with multipliers at w; none above it
    assert np.all(sol.lam <= w * (1 + 1e-9))
    assert np.any(sol.t[rows] > 1e-3)


def test_the_bound_certifies_what_is_left():
    """No step lowers the QP's objective by more than sol.bound (its decrease along d plus the
    duality gap): at d = 0 the objective lies at most that above the optimum, and not by much less."""
    model, h0, Gx, Gu = random_qp(4)
    w, mu = 10.0, 1e-6
    sol = l1qp.solve(model, h0, Gx, Gu, w, mu)
    dx, du, _ = ipopt_qp(model, h0, Gx, Gu, w, mu)
    f0 = objective(model, h0, Gx, Gu, w, mu, np.zeros_like(dx), np.zeros_like(du))
    left = f0 - objective(model, h0, Gx, Gu, w, mu, dx, du)
    rows = np.isfinite(h0)
    rows[0] = False
    assert left <= sol.bound + 1e-8
    assert sol.bound - left <= 2 * 2 * rows.sum() * sol.gap + 1e-8


def test_at_zero_weight_no_row_constrains_the_step():
    """w = 0: a slack costs nothing, so the QP is the unconstrained LQ (its Riccati solution), not d = 0."""
    model, h0, Gx, Gu = random_qp(0)
    sol = l1qp.solve(model, h0, Gx, Gu, 0.0, 1e-6)
    R = model.R + 1e-6 * np.eye(3)
    dx, du, _ = l1qp.riccati(model.A, model.B, model.Q, R, model.P, model.q, model.r, model.Q_terminal,
                             model.q_terminal)
    assert sol.success
    assert np.max(np.abs(du)) > 0.1
    assert np.max(np.abs(sol.du - du)) < 1e-12 and np.max(np.abs(sol.dx - dx)) < 1e-12


def test_an_initial_path_through_an_obstacle_takes_the_elastic_step_in_c_as_in_numpy():
    """Fuzz case 19 (kinova, a sphere on the Adapt path, two windows): the active-set rule does not
    settle in the first iteration (41 solves: 40 + the elastic QP), and the elastic step restores
    the rows; C and NumPy agree iteration by iteration (cost to 1e-9). Both converge 9 cm from the
    goal, which the windows keep out of reach (the joint goal's warning): goal_not_reached."""
    import toolkit
    from validation import fuzz

    problem = fuzz.make_case(0, 19).problem()
    c = toolkit.solve(problem)
    p = toolkit.solve(problem, backend="python")
    assert c.status == p.status == "goal_not_reached" and c.stationary
    assert c.info["goal"]["distance_m"] > 0.05
    assert c.history[0]["inner_solves"] == p.history[0]["inner_solves"] == 41
    assert c.history[1]["violation"] == 0.0
    assert len(c.history) == len(p.history)
    for a, b in zip(c.history, p.history):
        assert a["cost"] == pytest.approx(b["cost"], rel=1e-9)
    assert abs(c.cost - p.cost) <= 1e-9 * abs(p.cost)
    r = fuzz.run_case(0, 19, numpy_every=0)
    assert r["ipopt"]["status"] == "goal_not_reached" and r["cost_gap"] <= fuzz.GAP_TOL  # Ipopt too


def test_the_interior_point_gets_the_step_from_a_path_deep_in_a_board():
    """An Adapt path 7 cm inside the shelf's left wall (a goal of the shelf experiment in its lower
    compartment, the link spheres padded by 1 cm, the shoulder pan and lift at 0.31 and 0.94 rad/s):
    the elastic QP of the third step needs 68 interior-point iterations (stopped at the former cap
    of 50 with a gap of 3e-3, the step failed and the solve ended line_search_failed after 3
    iterations); with MAX_ITER = 100 the solve goes on, feasible."""
    from pathlib import Path

    from toolkit import scene
    from toolkit.methods import plan
    from toolkit.reproduce.experiments import padded_link_spheres

    c = (Path(l1qp.__file__).parents[1] / "codegen" / "csrc" / "constants.h").read_text()
    assert f"#define TK_QP_MAX_ITER {l1qp.MAX_ITER}\n" in c  # the C core has the same cap
    fetch = Robot.load("fetch")
    problem = scene.make_problem(
        [0.8735117220190133, -0.32211409998921703, 0.5876138445246752], 0.01, "shelf",
        q_goal=[-0.7256231364413782, -0.4287821374016218, 0.6149864693020951, 1.0572646778195387,
                -0.21825079708176523, 0.29596135133753537, 0.0],
        velocity_limits=[0.31044214, 0.94271473, 1.571, 1.521, 1.571, 2.268, 2.268],
        link_spheres=padded_link_spheres(fetch, 0.01))
    result = plan(problem, "optimal-adapt", coarse_dt=None, max_iter=5, constraint_mode="field", rho_0_obstacle=0.01)
    assert (result.status, result.iterations) == ("max_iterations", 5)
    assert result.max_violation < 1e-4 and "restart" not in result.info
