"""Which inequality rows enter the projection, and with which target (design §4).

Every clearance row rho_c(x_i) >= 0 (stages i = 1..N) becomes, when active, the linear equality

    drho_c(x̄_i) . dx_i = delta_c,i                                      (design §4.3)

Two target modes:

- ``"pin"`` (mode B, boundary pin): delta = rho_b - rhō, the row is pinned at the margin rho_b
  (default 0). Exact in one iteration for joint limits.
- ``"field"`` (mode F, the paper's literal reading): drive Khatib's repulsive force
  F(rho) = eta (1/rho - 1/rho_0) / rho^2 to zero by a Newton step, delta = -F/F' =
  rhō (rho_0 - rhō) / (3 rho_0 - 2 rhō), with the tangent extension below eps_rho so that a violated
  row is pushed back in; its fixed point is the band edge rho = rho_0 (limits tightened by rho_0).

Activation follows a primal-dual active-set rule on the LQ subproblem (our resolution of the slow
release of design §4.5, which freed 1-3 stages per iteration): a row is active in the next inner
solve if it was active and its multiplier holds (lambda = -nu >= -tau_mu), or if it was inactive and
the LQ step predicts it crosses its boundary (rho_b for "pin", rho_0 for "field"). Whole arcs enter
and leave in one inner solve, so the outer iteration count does not grow with 1/dt.
"""

from __future__ import annotations

import numpy as np

MODES = ("pin", "field")


def field_target(rho: np.ndarray, rho_0: np.ndarray, eps_rho: np.ndarray) -> np.ndarray:
    """Mode F target delta(rho): Newton step on the Khatib force, tangent-extended below eps_rho.

    For rho >= rho_0 the force is zero; the target holds the row at the band edge (rho_0 - rho).
    """
    r = np.maximum(rho, eps_rho)
    newton = r * (rho_0 - r) / (3 * rho_0 - 2 * r)
    delta = np.where(rho < eps_rho, (eps_rho - rho) + newton, newton)
    return np.where(rho >= rho_0, rho_0 - rho, delta)


def khatib_potential(rho: np.ndarray, rho_0: np.ndarray, eta: float, eps_rho: np.ndarray) -> np.ndarray:
    """U(rho) = eta/2 (1/rho - 1/rho_0)^2 inside the band, 0 outside; rho floored at eps_rho."""
    r = np.maximum(rho, eps_rho)
    return np.where(rho < rho_0, 0.5 * eta * (1.0 / r - 1.0 / rho_0) ** 2, 0.0)


def targets(mode: str, rho: np.ndarray, rho_b: np.ndarray, rho_0: np.ndarray, eps_rho: np.ndarray) -> np.ndarray:
    """delta for every row (used where the row is active)."""
    if mode == "pin":
        return rho_b - rho
    return field_target(rho, rho_0, eps_rho)


def boundary(mode: str, rho_b: np.ndarray, rho_0: np.ndarray) -> np.ndarray:
    """The clearance below which an inactive row is activated."""
    return rho_b if mode == "pin" else rho_0


def initial_active(mode: str, rho: np.ndarray, rho_b: np.ndarray, rho_0: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """Rows active before any multiplier is known: those at or past their boundary."""
    active = rho < boundary(mode, rho_b, rho_0) + tol
    active[0] = False  # x_0 is fixed: its rows cannot be influenced (design §3.2)
    return active


def update_active(active: np.ndarray, lam: np.ndarray, predicted: np.ndarray, bound: np.ndarray,
                  tol: np.ndarray, tau_mu: float, block: int = 1, violated: np.ndarray | None = None) -> np.ndarray:
    """Primal-dual active-set step with block release at arc ends.

    Rows whose multiplier pulls (lam < -tau_mu) are released, rows the step would push past the
    boundary are added. A state-constraint arc that starts (or ends) too early shows a negative
    multiplier only at its junction row, so one-row releases shorten it by one stage per solve;
    a junction release therefore takes ``block`` rows of the arc with it (the caller grows the block
    while releases stick and shrinks it when released rows come back). Rows in ``violated`` (past
    the boundary at the nominal) are never released: the step must push them back first.
    """
    release = active & (lam < -tau_mu)
    if violated is not None:  # a row violated at the nominal is being pushed back: its sign says nothing
        release &= ~violated
    new = np.where(active, ~release, predicted < bound - tol)
    if block > 1:
        N1 = active.shape[0]
        for i, c in np.argwhere(release):
            forward = i + 1 < N1 and active[i + 1, c] and not (i > 0 and active[i - 1, c])
            backward = i > 0 and active[i - 1, c] and not (i + 1 < N1 and active[i + 1, c])
            step = 1 if forward else -1 if backward else 0
            j = i + step
            for _ in range(block - 1):
                if step == 0 or not (0 <= j < N1) or not active[j, c] or (violated is not None and violated[j, c]):
                    break
                new[j, c] = False
                j += step
    new[0] = False
    return new
