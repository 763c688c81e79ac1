"""Velocity LQR (docs/method.md, 'The initial paths') against scipy's DARE and the LQ solver ('Test oracles', 6)."""

import numpy as np
import pytest
import scipy.linalg

from toolkit.planner.lq import LQProblem, solve_lq
from toolkit.planner.lqr import lqr_gain, lqr_path, lqr_riccati_scalar, lqr_weights

ATOL_GAIN = 1e-10  # closed-form gain vs solve_discrete_are (docs/method.md, 'Test oracles')
N_JOINTS = 7


def dare_gain(q_L, r_L, dt, n=N_JOINTS):
    """Gain K = (R + B^T X B)^-1 B^T X A of x+ = x + dt u from scipy's DARE, and X."""
    A, B = np.eye(n), dt * np.eye(n)
    Q, R = q_L * np.eye(n), r_L * np.eye(n)
    X = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A), X


@pytest.mark.parametrize(
    ("q_L", "r_L", "dt"),
    [(1.0, 1.0, 1e-3), (1.0, 1.0, 1e-2), (2.0, 0.5, 0.05), (1.0, 4.0, 0.1), (10.0, 0.1, 0.2)],
)
def test_closed_form_gain_equals_dare(q_L, r_L, dt):
    K_dare, X = dare_gain(q_L, r_L, dt)
    K_L = lqr_gain(q_L, r_L, dt)
    s = lqr_riccati_scalar(q_L, r_L, dt)
    err = np.max(np.abs(K_dare - K_L * np.eye(N_JOINTS)))
    print(f"q={q_L} r={r_L} dt={dt}: K_L={K_L:.12f}, |K_L - K_dare| {err:.1e}, "
          f"|s - X|/s {np.max(np.abs(X - s * np.eye(N_JOINTS))) / s:.1e}")
    assert err < ATOL_GAIN
    assert np.max(np.abs(X - s * np.eye(N_JOINTS))) < 1e-9 * s
    # s solves the scalar DARE dt^2 s^2 - q dt^2 s - q r = 0.
    assert abs(dt**2 * s**2 - q_L * dt**2 * s - q_L * r_L) < 1e-12 * q_L * r_L * 1e3


def test_gain_tends_to_inverse_time_constant():
    for tau in (0.5, 1.0, 2.0):
        K_L = lqr_gain(*lqr_weights(tau), 1e-6)
        assert abs(K_L - 1.0 / tau) < 1e-5
    # Finite dt: the discrete gain is below the continuous one.
    assert lqr_gain(1.0, 1.0, 0.1) < 1.0


def test_lq_solver_reproduces_stationary_lqr_gain():
    """With S_N = s I the Riccati recursion of the LQ solver is stationary at -K_L I."""
    q_L, r_L, dt, N, n = 1.0, 0.25, 0.01, 40, N_JOINTS
    s, K_L = lqr_riccati_scalar(q_L, r_L, dt), lqr_gain(q_L, r_L, dt)
    problem = LQProblem(
        A=np.array([np.eye(n)] * N),
        B=np.array([dt * np.eye(n)] * N),
        b=np.zeros((N, n)),
        q=np.zeros((N, n)),
        Q=np.array([q_L * np.eye(n)] * N),
        r=np.zeros((N, n)),
        R=np.array([r_L * np.eye(n)] * N),
        P=np.zeros((N, n, n)),
        q_terminal=np.zeros(n),
        Q_terminal=s * np.eye(n),
    )
    sol = solve_lq(problem)
    err_K = np.max(np.abs(sol.K + K_L * np.eye(n)))
    err_S = np.max(np.abs(sol.S - s * np.eye(n))) / s
    print(f"stationary Riccati: |K + K_L I| {err_K:.1e}, |S - s I|/s {err_S:.1e}")
    assert err_K < ATOL_GAIN
    assert err_S < 1e-12


def test_lqr_path_unsaturated_is_geometric():
    rng = np.random.default_rng(0)
    x0, x_goal = rng.standard_normal(N_JOINTS), rng.standard_normal(N_JOINTS)
    N, dt, tau = 200, 0.01, 0.5
    xs, us = lqr_path(x0, x_goal, N, dt, time_constant=tau)
    assert xs.shape == (N + 1, N_JOINTS) and us.shape == (N, N_JOINTS)
    K_L = lqr_gain(*lqr_weights(tau), dt)
    decay = (1.0 - dt * K_L) ** np.arange(N + 1)
    assert np.max(np.abs(xs - x_goal - decay[:, None] * (x0 - x_goal))) < 1e-12
    assert np.max(np.abs(us + K_L * (xs[:-1] - x_goal))) < 1e-12
    assert np.max(np.abs(xs[1:] - xs[:-1] - dt * us)) < 1e-15


def test_lqr_path_saturates_at_velocity_limits():
    x0 = np.zeros(N_JOINTS)
    x_goal = np.array([2.0, -1.5, 0.1, 1.0, -0.05, 3.0, -3.0])
    u_max = np.array([1.256, 1.454, 1.571, 1.521, 1.571, 2.268, 2.268])
    N, dt = 1000, 0.01
    xs, us = lqr_path(x0, x_goal, N, dt, time_constant=1.0, u_max=u_max)
    assert np.all(np.abs(us) <= u_max)
    # Joints far from the goal start at the limit, those close to it do not.
    assert np.all(np.abs(us[0, [0, 1, 5, 6]]) == u_max[[0, 1, 5, 6]])
    assert np.all(np.abs(us[0, [2, 4]]) < u_max[[2, 4]])
    assert np.max(np.abs(xs[1:] - xs[:-1] - dt * us)) < 1e-15
    # Still converges (10 s horizon).
    assert np.max(np.abs(xs[-1] - x_goal)) < 1e-2
    # Without limits the first step is larger than the limit for joint 5.
    _, us_free = lqr_path(x0, x_goal, 1, dt)
    assert abs(us_free[0, 5]) > u_max[5]


def test_invalid_arguments():
    with pytest.raises(ValueError):
        lqr_gain(1.0, 0.0, 0.01)
    with pytest.raises(ValueError):
        lqr_weights(0.0)
    with pytest.raises(ValueError):
        lqr_path(np.zeros(3), np.zeros(4), 10, 0.01)
