"""Which inequality rows enter the projection, and with which target (docs/method.md, 'Potential fields').

Every clearance row rho_c(x_i) >= 0 (stages i = 1..N) becomes, when active, the linear equality

    drho_c(x̄_i) . dx_i = delta_c,i                                      (docs/method.md, 'Potential fields')

Two target modes:

- ``"pin"`` (mode B, boundary pin): delta = rho_b - rhō, the row is pinned at the margin rho_b
  (default 0). Exact in one iteration for joint limits.
- ``"field"`` (mode F, the paper's literal reading): drive Khatib's repulsive force
  F(rho) = eta (1/rho - 1/rho_0) / rho^2 to zero by a Newton step, delta = -F/F' =
  rhō (rho_0 - rhō) / (3 rho_0 - 2 rhō), with the tangent extension below eps_rho so that a violated
  row is pushed back in; its fixed point is the band edge rho = rho_0 (limits tightened by rho_0).

Activation follows a primal-dual active-set rule on the LQ subproblem (our resolution of the slow
release of docs/method.md, 'Potential fields', which freed 1-3 stages per iteration): a row is active in the next inner
solve if it was active and its multiplier holds (lambda = -nu >= -tau_mu), or if it was inactive and
the LQ step predicts it crosses its boundary (rho_b for "pin", rho_0 for "field"). Whole arcs enter
and leave in one inner solve, and the arc junctions are placed by a secant search on the junction
multiplier (:func:`update_active`), so neither the outer iterations nor the inner solves grow with 1/dt.
"""

from __future__ import annotations

import numpy as np

from . import constants, options

MODES = options.BY_NAME["constraint_mode"].choices  # the one table of options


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


def khatib_slope(rho: np.ndarray, rho_0: np.ndarray, eta: float, eps_rho: np.ndarray) -> np.ndarray:
    """dU/drho of :func:`khatib_potential` (0 outside the band and below the floor eps_rho)."""
    r = np.maximum(rho, eps_rho)
    return np.where((rho < rho_0) & (rho >= eps_rho), -eta * (1.0 / r - 1.0 / rho_0) / r ** 2, 0.0)


def targets(mode: str, rho: np.ndarray, rho_b: np.ndarray, rho_0: np.ndarray, eps_rho: np.ndarray) -> np.ndarray:
    """delta for every row (used where the row is active)."""
    if mode == "pin":
        return rho_b - rho
    return field_target(rho, rho_0, eps_rho)


def boundary(mode: str, rho_b: np.ndarray, rho_0: np.ndarray) -> np.ndarray:
    """The clearance below which an inactive row is activated."""
    return rho_b if mode == "pin" else rho_0


(MAX_JUNCTIONS,) = constants.values("MAX_JUNCTIONS")
"""Secant samples kept between two inner solves (the C core has the same fixed capacity)."""


def _arcs(column: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs (first, last) of True in a 1-D boolean array."""
    edges = np.diff(np.concatenate(([0], column.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1).tolist(), (np.flatnonzero(edges == -1) - 1).tolist()))


def update_active(active: np.ndarray, lam: np.ndarray, predicted: np.ndarray, bound: np.ndarray,
                  tol: np.ndarray, tau_mu: float, violated: np.ndarray, samples: list = ()) -> tuple:
    """Primal-dual active-set step with a secant search for the arc junctions.

    Rows whose multiplier pulls (lam < -tau_mu) are released, rows the step would push past the
    boundary are added; rows in ``violated`` (past the boundary at the nominal) are never released:
    the step must push them back first.

    A state-constraint arc whose junction is misplaced shows it at the junction row a only: if the
    arc is too long there, lam_a < 0 (one-row releases would shorten it by one stage per solve); if
    it is too short, the rows just outside are predicted to cross. The junction multiplier lam_a is
    close to linear in the junction's position (it is the jump of the pinned joint's velocity), so
    each junction moves to the root of the secant through its last two samples (position, lam_a).
    A junction with no sample yet takes the plain primal-dual step (release its pulling rows, or add
    the whole crossing run next to it), which gives the second sample.

    ``samples``: the list returned by the previous call; entries (row, inward, position, a, lam_a):
    the junction of row ``row`` now at ``position`` was at ``a`` with multiplier ``lam_a``
    (``inward`` = +1 for an arc start, -1 for an arc end). Returns (new active rows, samples).
    """
    crossing = predicted < bound - tol
    release = active & (lam < -tau_mu) & ~violated
    new = np.where(active, ~release, crossing)
    new[0] = False
    N1, nc = active.shape
    moves = []
    for c in range(nc):
        column = active[:, c]
        for first, last in _arcs(column):
            for inward, a in ((1, first), (-1, last)):
                outside = a - inward
                late = 1 <= outside < N1 and crossing[outside, c]      # the arc should extend outward
                early = not late and lam[a, c] < -tau_mu and not violated[a, c]  # ... shrink inward
                if not (late or early):
                    continue
                g, n = lam[a, c], 0
                for row, inward_s, position, a_s, g_s in samples:
                    if (row, inward_s, position) == (c, inward, a):
                        slope = (g - g_s) / (a - a_s) if a != a_s else 0.0
                        shift = -inward * g / slope if inward * slope > 0 else 0.0  # rows to move inward
                        if (early and shift > 0) or (late and shift < 0):
                            n = max(1, int(round(min(abs(shift), N1))))  # round: half to even, as C's nearbyint
                        break
                if n and early:  # release n rows from the junction inward
                    j = a
                    for _ in range(n):
                        if not (0 <= j < N1 and column[j]) or violated[j, c]:
                            break
                        new[j, c] = False
                        j += inward
                elif n:  # late: of the crossing run outside the junction, add only the n nearest rows
                    j, k = outside, 0
                    while 1 <= j < N1 and crossing[j, c] and not column[j]:
                        new[j, c] = k < n
                        k, j = k + 1, j - inward
                moves.append((c, inward, a, g))
    out = []
    for c, inward, a, g in moves[:MAX_JUNCTIONS]:  # where each moved junction is now
        column, j = new[:, c], a
        if column[a]:
            while 0 <= j - inward < N1 and column[j - inward]:
                j -= inward
        else:
            while 0 <= j < N1 and not column[j]:
                j += inward
            if not 0 <= j < N1:
                continue  # the arc is gone
        out.append((c, inward, j, a, g))
    return new, out
