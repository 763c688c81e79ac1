"""Velocity-LQR baseline initial path (docs/method.md, 'The initial paths', "Optimal-LQR").

For the kinematic model x_{i+1} = x_i + dt u_i with Q_L = q_L I and R_L = r_L I the discrete
algebraic Riccati equation decouples per joint into the scalar equation

    dt^2 s^2 - q_L dt^2 s - q_L r_L = 0,

whose positive root and gain are

    s   = [q_L dt^2 + sqrt(q_L^2 dt^4 + 4 q_L r_L dt^2)] / (2 dt^2),
    K_L = dt s / (r_L + dt^2 s),           u_i = -K_L (x_i - x_goal).

As dt -> 0, K_L -> sqrt(q_L / r_L); the time constant sqrt(r_L / q_L) is the tuning knob.
"""

from __future__ import annotations

import numpy as np


def lqr_riccati_scalar(q_L: float, r_L: float, dt: float) -> float:
    """Positive root s of the scalar DARE of x+ = x + dt u (docs/method.md, 'The initial paths')."""
    if q_L <= 0 or r_L <= 0 or dt <= 0:
        raise ValueError("q_L, r_L and dt must be positive")
    dt2 = dt * dt
    return (q_L * dt2 + np.sqrt(q_L**2 * dt2**2 + 4.0 * q_L * r_L * dt2)) / (2.0 * dt2)


def lqr_gain(q_L: float, r_L: float, dt: float) -> float:
    """Scalar velocity-LQR gain K_L = dt s / (r_L + dt^2 s) ('The initial paths'), the same for every joint."""
    s = lqr_riccati_scalar(q_L, r_L, dt)
    return dt * s / (r_L + dt * dt * s)


def lqr_weights(time_constant: float = 1.0, q_L: float = 1.0) -> tuple[float, float]:
    """Weights (q_L, r_L) with sqrt(r_L / q_L) = time_constant."""
    if time_constant <= 0:
        raise ValueError("time_constant must be positive")
    return q_L, q_L * time_constant**2


def lqr_path(
    x0: np.ndarray,
    x_goal: np.ndarray,
    N: int,
    dt: float,
    time_constant: float = 1.0,
    u_max: float | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Roll out the saturated velocity LQR toward ``x_goal`` (docs/method.md, 'The initial paths').

    Parameters
    ----------
    x0, x_goal : (n,) arrays
        Start and goal joint positions.
    N : int
        Number of steps.
    dt : float
        Step.
    time_constant : float
        sqrt(r_L / q_L) in seconds (1 s by default).
    u_max : float or (n,) array, optional
        Velocity limits; u is clipped to [-u_max, u_max] per joint.

    Returns
    -------
    xs : (N+1, n) array
    us : (N, n) array
        With xs[i+1] = xs[i] + dt us[i] exactly.
    """
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    x_goal = np.asarray(x_goal, dtype=float).reshape(-1)
    if x0.shape != x_goal.shape:
        raise ValueError(f"x0 {x0.shape} and x_goal {x_goal.shape} differ")
    n = x0.shape[0]
    K_L = lqr_gain(*lqr_weights(time_constant), dt)
    if u_max is not None:
        u_max = np.broadcast_to(np.asarray(u_max, dtype=float), (n,))

    xs = np.zeros((N + 1, n))
    us = np.zeros((N, n))
    xs[0] = x0
    for i in range(N):
        u = -K_L * (xs[i] - x_goal)
        if u_max is not None:
            u = np.clip(u, -u_max, u_max)
        us[i] = u
        xs[i + 1] = xs[i] + dt * u
    return xs, us
