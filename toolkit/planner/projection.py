"""Per-stage projection of equality rows onto the input (docs/method.md, 'Projection').

At one stage the active rows read ``E du + F dx = e`` (k rows, m inputs, n states).
Every input that meets them (in the least-squares sense when they conflict) is

    du = Theta + Gamma dx + Z v,        v free in R^p,  p = m - rank(E)

with Theta = E^+ e, Gamma = -E^+ F and Z an orthonormal basis of null(E) (docs/method.md, 'Projection').
E^+ is the truncated-SVD Moore-Penrose pseudo-inverse, so dependent rows are dropped and
conflicting rows give the minimum-norm least-squares compromise, whose residual
``eps = e - E Theta`` is reported (docs/method.md, 'Projection').

Typical use::

    proj = project_constraints(E, F, e)
    du = proj.Theta + proj.Gamma @ dx + proj.Z @ v

Functions
---------
project_constraints            basis form, the default used by the LQ solver
project_constraints_projector  projector form N = I - E^+ E of [BVJ]/[GB] (reference for tests)
project_prioritized            task-priority levels (docs/method.md, 'Projection')
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import options

TAU_RANK = 1e-9
"""Relative singular-value threshold of the rank test (docs/method.md, 'Projection')."""

SIGMA_FLOOR = options.BY_NAME["sigma_floor"].default
"""Absolute floor of the largest singular value in the rank test (docs/method.md, 'Projection')."""


@dataclass
class Projection:
    """Constraint-satisfying input family of one stage, du = Theta + Gamma dx + Z v."""

    Theta: np.ndarray
    """(m,) feedforward part, E^+ e."""
    Gamma: np.ndarray
    """(m, n) feedback part, -E^+ F."""
    Z: np.ndarray
    """(m, p) orthonormal nullspace basis of E (projector form: the (m, m) projector N)."""
    eps: np.ndarray
    """(k,) residual e - E Theta, in the units of the rows as given (non-zero only if they conflict)."""
    rank: int
    """Numerical rank of E (number of rows actually enforced)."""
    E_pinv: np.ndarray | None = None
    """(m, k) pseudo-inverse of the *scaled* rows, used for the multipliers (None for priority levels)."""
    row_scale: np.ndarray | None = None
    """(k,) divisor applied to each row (1 where scaling is off or the E-row is ~zero)."""

    @property
    def k(self) -> int:
        """Number of rows."""
        return self.eps.shape[0]

    @property
    def p(self) -> int:
        """Dimension of the free input v (m - rank)."""
        return self.Theta.shape[0] - self.rank

    @property
    def eps_norm(self) -> float:
        """Euclidean norm of the residual."""
        return float(np.linalg.norm(self.eps))

    def multipliers(self, grad_u: np.ndarray) -> np.ndarray:
        """Row multipliers nu with E^T nu = -grad_u in the least-squares sense (docs/method.md, 'Multipliers').

        ``grad_u`` is the gradient of the Lagrangian without the rows with respect to du, i.e.
        ``r + R du + P dx + B^T lambda_next``. The convention is L = J + nu^T (E du + F dx - e).
        Rows were divided by ``row_scale`` before the factorisation, so the multipliers of the
        rows as given are nu_scaled / row_scale.
        """
        if self.E_pinv is None:
            raise ValueError("multipliers are not defined for a prioritised projection")
        nu_scaled = -self.E_pinv.T @ grad_u
        return nu_scaled / self.row_scale


def _empty_projection(m: int, n: int) -> Projection:
    # k = 0: Z = I, Theta = 0, Gamma = 0, the unconstrained stage (docs/method.md, 'Riccati recursion').
    return Projection(
        Theta=np.zeros(m),
        Gamma=np.zeros((m, n)),
        Z=np.eye(m),
        eps=np.zeros(0),
        rank=0,
        E_pinv=np.zeros((m, 0)),
        row_scale=np.ones(0),
    )


def _check_shapes(E, F, e):
    E = np.asarray(E, dtype=float)
    F = np.asarray(F, dtype=float)
    e = np.asarray(e, dtype=float).reshape(-1)
    if E.ndim != 2 or F.ndim != 2:
        raise ValueError(f"E and F must be 2-D, got shapes {E.shape} and {F.shape}")
    if not (E.shape[0] == F.shape[0] == e.shape[0]):
        raise ValueError(f"row counts differ: E {E.shape}, F {F.shape}, e {e.shape}")
    return E, F, e


def row_scaling(E: np.ndarray, scale_rows: bool = True, sigma_floor: float = SIGMA_FLOOR) -> np.ndarray:
    """Divisor of each row: the norm of the E-row (docs/method.md, 'Projection'), 1 if off or the row is ~zero."""
    scale = np.ones(E.shape[0])
    if scale_rows and E.shape[0] > 0:
        norms = np.linalg.norm(E, axis=1)
        big = norms > sigma_floor
        scale[big] = norms[big]
    return scale


def _truncated_svd_pinv(M: np.ndarray, reference_sigma: float, tau_rank: float, sigma_floor: float):
    """Rank, pseudo-inverse and nullspace basis of M (rows x cols) from the full SVD.

    Rank r = #{sigma_j > tau_rank * max(reference_sigma, sigma_floor)} (docs/method.md, 'Projection').
    """
    rows, cols = M.shape
    if rows == 0 or cols == 0:
        return 0, np.zeros((cols, rows)), np.eye(cols)
    U, sv, Vt = np.linalg.svd(M, full_matrices=True)
    threshold = tau_rank * max(reference_sigma, sigma_floor)
    r = int(np.count_nonzero(sv > threshold))
    V = Vt.T
    # E^+ = V_r Sigma_r^{-1} U_r^T, Z = V[:, r:]  (docs/method.md, 'Projection')
    pinv = V[:, :r] @ (U[:, :r].T / sv[:r, None])
    return r, pinv, V[:, r:]


def project_constraints(
    E: np.ndarray,
    F: np.ndarray,
    e: np.ndarray,
    *,
    scale_rows: bool = True,
    tau_rank: float = TAU_RANK,
    sigma_floor: float = SIGMA_FLOOR,
) -> Projection:
    """Project the rows ``E du + F dx = e`` of one stage (docs/method.md, 'Projection', basis form).

    Parameters
    ----------
    E : (k, m) array
        Input part of the rows.
    F : (k, n) array
        State part of the rows.
    e : (k,) array
        Right-hand side.
    scale_rows : bool
        Divide each row of [E F e] by the norm of its E-row first (docs/method.md, 'Projection').
    tau_rank, sigma_floor : float
        Rank test of the thin SVD (docs/method.md, 'Projection').

    Returns
    -------
    Projection
        Theta (m,), Gamma (m, n), Z (m, p) with Z^T Z = I and E Z = 0, residual eps (k,), rank.
        For k = 0: Z = I, Theta = 0, Gamma = 0.
    """
    E, F, e = _check_shapes(E, F, e)
    k, m = E.shape
    n = F.shape[1]
    if k == 0:
        return _empty_projection(m, n)

    scale = row_scaling(E, scale_rows, sigma_floor)
    Es, Fs, es = E / scale[:, None], F / scale[:, None], e / scale

    sigma_max = np.linalg.norm(Es, 2)
    rank, E_pinv, Z = _truncated_svd_pinv(Es, sigma_max, tau_rank, sigma_floor)

    Theta = E_pinv @ es  # docs/method.md, 'Projection': feedforward
    Gamma = -E_pinv @ Fs  # docs/method.md, 'Projection': feedback
    eps = e - E @ Theta  # docs/method.md, 'Projection': what cannot be met
    return Projection(Theta, Gamma, Z, eps, rank, E_pinv, scale)


def project_constraints_projector(
    E: np.ndarray,
    F: np.ndarray,
    e: np.ndarray,
    *,
    scale_rows: bool = True,
    tau_rank: float = TAU_RANK,
    sigma_floor: float = SIGMA_FLOOR,
) -> Projection:
    """Projector form of [BVJ]/[GB]: same Theta, Gamma, but ``Z`` is N = I - E^+ E (m, m).

    E^+ comes from :func:`numpy.linalg.pinv` (independent of the SVD code above). The reduced
    Hessian N^T R N is then singular and the Riccati gain needs a pseudo-inverse (docs/method.md, 'Projection',
    "Projector form"). Kept as a reference for the tests; the basis form is the one to use.
    """
    E, F, e = _check_shapes(E, F, e)
    k, m = E.shape
    n = F.shape[1]
    if k == 0:
        return _empty_projection(m, n)
    scale = row_scaling(E, scale_rows, sigma_floor)
    Es, Fs, es = E / scale[:, None], F / scale[:, None], e / scale
    E_pinv = np.linalg.pinv(Es, rtol=tau_rank)
    N_proj = np.eye(m) - E_pinv @ Es
    N_proj = 0.5 * (N_proj + N_proj.T)
    rank = round(float(np.trace(E_pinv @ Es)))
    Theta = E_pinv @ es
    Gamma = -E_pinv @ Fs
    eps = e - E @ Theta
    return Projection(Theta, Gamma, N_proj, eps, rank, E_pinv, scale)


def project_prioritized(
    levels: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
    m: int,
    n: int,
    *,
    scale_rows: bool = True,
    tau_rank: float = TAU_RANK,
    sigma_floor: float = SIGMA_FLOOR,
) -> Projection:
    """Task-priority projection: level 0 first, each next level inside the remaining nullspace.

    The priority levels of docs/method.md, 'Projection': with the basis Z of the levels above,

        Ebar = E^l Z;  Theta += Z Ebar^+ (e^l - E^l Theta);  Gamma -= Z Ebar^+ (F^l + E^l Gamma);
        Z <- Z null(Ebar).

    A lower-priority row is met only as far as the higher ones allow. With one level the result
    equals :func:`project_constraints`.

    Parameters
    ----------
    levels : list of (E, F, e)
        Rows of each priority level, highest priority first; a level may have 0 rows.
    m, n : int
        Input and state dimensions.

    Returns
    -------
    Projection
        ``eps`` stacks the residual of every level (in level order) at the final Theta; ``rank`` is
        the total number of directions fixed; ``E_pinv`` is None (no single multiplier formula).

    Notes
    -----
    The rank test of level l uses the largest singular value of the *unprojected* scaled E^l as
    its reference (not that of Ebar). A row that is fully dependent on higher levels then has a
    projected singular value ~1e-16, which is correctly treated as zero; with Z = I (one level)
    this is exactly the test of docs/method.md, 'Projection'.
    """
    Theta = np.zeros(m)
    Gamma = np.zeros((m, n))
    Z = np.eye(m)
    rank = 0
    checked = []
    for E, F, e in levels:
        E, F, e = _check_shapes(E, F, e)
        checked.append((E, F, e))
        if E.shape[0] == 0:
            continue
        scale = row_scaling(E, scale_rows, sigma_floor)
        Es, Fs, es = E / scale[:, None], F / scale[:, None], e / scale
        Ebar = Es @ Z
        r, Ebar_pinv, Zbar = _truncated_svd_pinv(Ebar, np.linalg.norm(Es, 2), tau_rank, sigma_floor)
        Theta = Theta + Z @ (Ebar_pinv @ (es - Es @ Theta))
        Gamma = Gamma - Z @ (Ebar_pinv @ (Fs + Es @ Gamma))
        Z = Z @ Zbar
        rank += r
    eps_parts = [e - E @ Theta for E, F, e in checked]
    eps = np.concatenate(eps_parts) if eps_parts else np.zeros(0)
    return Projection(Theta, Gamma, Z, eps, rank, None, None)
