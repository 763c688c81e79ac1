"""Inverse kinematics: the joint goal x_goal = IK(p_goal[, R_goal]) of the Adapt path (docs/method.md, 'The problem').

Damped least squares (Levenberg-Marquardt) on the robot's CasADi forward kinematics and frame
Jacobian, with a nullspace pull toward the start configuration. Each iteration, with the task error
e = p_goal - p(q) and J = dp/dq (3 x nq) at q (a pose goal: e = (p_goal - p(q), -s log(R_goal^T R(q))),
J = (dp/dq, s dlog/dq), 6 rows, s = sqrt(rotation_weight) the weight of radians against metres,
the residual of terms.ee_orientation):

    lam2  = damping^2 + 0.5 mu |e|^2                                (Sugihara's damping, see below)
    A     = J J^T + lam2 I
    dq    = J^T A^-1 e  +  pull (I - J^T A^-1 J) (q_start - q)

- Task part: the damped minimum-norm step toward the goal. The error-dependent damping
  ``0.5 mu |e|^2`` (T. Sugihara, "Solvability-unconcerned inverse kinematics by the
  Levenberg-Marquardt method", IEEE T-RO 2011) keeps the step bounded far from the goal and at the
  singular, fully stretched arm, so that an out-of-reach goal converges to the closest reachable
  point instead of oscillating. Near the goal lam2 -> damping^2 and the step becomes Gauss-Newton,
  which converges (nearly) quadratically. ``mu`` starts at 1 and is adapted as in
  Levenberg-Marquardt: a step that does not decrease |e| is rejected and ``mu`` grows 10x; an
  accepted one lets it shrink.
- Nullspace part: a gradient step on 0.5 |q - q_start|^2 projected onto the (damped) nullspace of J.
  It does not move the end effector to first order. Its fixed point is a configuration on the goal
  manifold that is locally closest to q_start, whatever the value of ``pull``; ``pull`` only sets how
  fast the redundancy drifts there. The task steps themselves are minimum-norm steps from q_start,
  so the solution is already close to that point and a small ``pull`` (1e-2) is enough to stop the
  redundant joints from wandering. Once |e| < ``polish`` the pull is switched off, so that the last
  Gauss-Newton steps reach ``tol`` in one or two iterations instead of fighting the O(|dq_null|^2)
  error each nullspace step adds.

Joint limits are **not** enforced by default (the paper lets the Adapt path break them, method.md 'The problem'). With
``respect_limits=True`` the iterate is kept inside [lower, upper], the robot's limits or the bounds
given (a problem passes its joint windows, :meth:`toolkit.Problem.joint_goal`): a joint at a bound
whose step points outward is frozen (its Jacobian column and nullspace row are removed) and the step
is recomputed; what remains is clipped. The answer for a continuous joint is the equivalent angle
nearest q_start (the same pose; the joint goal of a path must not turn the joint by whole turns),
with ``respect_limits`` the nearest inside the bounds (:func:`unwind`).

Out-of-reach goals: the iteration stops when |e| no longer decreases; with ``strict=True`` (default)
a ``ValueError`` names the goal and the miss distance, with ``strict=False`` the result comes back
with ``converged=False`` and ``error`` = the miss distance (``ValueError.result`` carries it too).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..checks import positive, rotation, vector

__all__ = ["IKResult", "solve_ik", "ik_function"]

_CACHE: "weakref.WeakKeyDictionary[object, dict[str, ca.Function]]" = weakref.WeakKeyDictionary()


@dataclass
class IKResult:
    """Outcome of :func:`solve_ik`.

    q: joint configuration found (nq,). error: |p_goal - p(q)| in metres. iterations: iterations
    used (Jacobian evaluations). converged: error < tol (and rotation_error < tol). p: end-effector
    position at q (3,). message: one line for logs (the reason for stopping). accepted: q passed
    ``accept``. rotation_error: |log(R_goal^T R(q))| in radians (0 without R_goal). residual: |e|,
    the weighted task error the iteration lowers (= error without R_goal).
    """

    q: np.ndarray
    error: float
    iterations: int
    converged: bool
    p: np.ndarray = field(default_factory=lambda: np.zeros(3))
    message: str = ""
    rotation_error: float = 0.0
    residual: float = 0.0
    accepted: bool = True


def ik_function(robot, frame: str | None = None, orientation: bool = False) -> ca.Function:
    """q -> (p (3), J (3 x nq)): FK position and position Jacobian in one CasADi call (cached per robot).
    ``orientation``: (q, R_goal (9, row-major)) -> (p, J, r, Jr), r = log(R_goal^T R(q)) (rad, the
    residual of terms.ee_orientation) and Jr = dr/dq (3 x nq)."""
    from ..problem.terms import _matrix, log3

    frames = _CACHE.setdefault(robot, {})
    key = (robot.ee_frame if frame is None else frame, orientation)
    if key not in frames:
        q = ca.SX.sym("q", robot.nq)
        p, R = robot.fk(key[0])(q)
        J = robot.jacobian(key[0])(q)
        if orientation:
            R_goal = ca.SX.sym("R_goal", 9)
            r = log3(_matrix(R_goal).T @ R)
            frames[key] = ca.Function(f"ik_pose_{key[0]}", [q, R_goal], [p, J, r, ca.jacobian(r, q)],
                                      ["q", "R_goal"], ["p", "J", "r", "Jr"])
        else:
            frames[key] = ca.Function(f"ik_pJ_{key[0]}", [q], [p, J], ["q"], ["p", "J"])
    return frames[key]


def solve_ik(robot, p_goal, q_start=None, *, pull: float = 1e-2, damping: float = 1e-3, tol: float = 1e-6,
             max_iter: int = 200, respect_limits: bool = False, strict: bool = True,
             frame: str | None = None, polish: float = 1e-3, restarts: int = 3, lower=None,
             upper=None, accept=None, R_goal=None, rotation_weight: float = 1.0, nearest: bool = False,
             rows=None) -> IKResult:
    """Joint configuration whose end-effector (or ``frame``) position is ``p_goal`` (and rotation
    ``R_goal``).

    Parameters
    ----------
    robot : toolkit.Robot
    p_goal : (3,) goal position in world coordinates, metres.
    q_start : (nq,) start of the iteration and target of the nullspace pull (default ``robot.home``).
    pull : nullspace gain toward q_start in [0, 1] (0 = pure damped least squares).
    damping : lower bound of the DLS damping lambda, metres (lambda^2 is added to J J^T).
    tol : convergence threshold on |p_goal - p(q)|, metres.
    max_iter : maximum number of iterations.
    respect_limits : keep q inside [lower, upper] (q_start must be inside, to 1e-9).
    lower, upper : (nq,) bounds for ``respect_limits`` (default the robot's limits; +-inf: none).
    strict : if True, raise ``ValueError`` when the goal is not reached; if False, return the
        result with ``converged=False``.
    frame : frame to place (default: ``robot.ee_frame``).
    polish : |e| below which the nullspace pull is switched off, metres.
    restarts : if the run from q_start fails, try up to this many seeded random starts (inside the
        limits) before giving up; the best run is returned. 0 = only q_start.
    accept : optional predicate on q (e.g. clear of the obstacles). A run whose q fails it does not
        end the search: the restarts go on, and the best accepted run (smallest error) is returned,
        or, if none is accepted, the best run (``IKResult.accepted`` says which).
    nearest : if the run from q_start fails, run every restart and return, of the accepted runs that
        reach the goal, the one nearest q_start (|q - q_start|) instead of the first: a joint goal for a
        path from q_start (the first success of a random start may be a far, folded configuration).
    rows : optional q -> (rho (m,), drho/dq (m, nq)): rows to keep >= 0 (a problem's obstacle and
        constraint rows). Each run then continues through the stages ROW_WEIGHTS, each a run from the
        last one's q with the rows' violations in the task error, weighed sqrt(weight) against the
        metres of the goal: e = (task error, -sqrt(weight) min(0, rho)). Where the goal lies inside an
        obstacle the runs end at the closest configuration the rows allow, its violation about
        |e| / (weight |drho|) (2e-11 m for a goal 20 cm away), the nullspace pull settling the
        redundancy toward q_start as in every run. ``error`` is still the position's miss.
    R_goal : optional (3, 3) rotation of the frame (world); reached when |log(R_goal^T R)| < tol too.
    rotation_weight : the weight of the squared rotation error (rad^2) against the squared position
        error (m^2) in the task error |e|^2 (a problem passes its terms' weights' ratio).

    Returns
    -------
    IKResult (q, error, iterations, converged, p, message); ``iterations`` counts all starts.

    Raises
    ------
    ValueError : bad input (wrong shape, NaN/inf, bad option), or (``strict=True``) the goal was not
        reached; the message names the goal and the distance still missing, and the exception's
        ``result`` attribute holds the :class:`IKResult`.
    """
    nq = robot.nq
    p_goal = vector(p_goal, 3, "p_goal")
    q_start = robot.home if q_start is None else q_start
    q_start = vector(q_start, nq, "q_start")
    pull = positive(pull, "pull", allow_zero=True)
    if pull > 1:
        raise ValueError(f"pull must be in [0, 1], got {pull!r}")
    damping = positive(damping, "damping")
    tol = positive(tol, "tol")
    polish = positive(polish, "polish", allow_zero=True)
    if not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
    lower = np.asarray(robot.lower if lower is None else lower, float).reshape(-1)
    upper = np.asarray(robot.upper if upper is None else upper, float).reshape(-1)
    if lower.shape != (nq,) or upper.shape != (nq,):
        raise ValueError(f"IK bounds lower and upper must have {nq} entries, got {lower.size} and {upper.size}")
    if not np.all(lower <= upper):  # NaN fails too
        j = int(np.flatnonzero(~(lower <= upper))[0])
        raise ValueError(f"IK bounds must satisfy lower <= upper: {robot.joint_names[j]} has "
                         f"[{lower[j]:.6g}, {upper[j]:.6g}]")
    if respect_limits:
        outside = np.flatnonzero((q_start < lower - 1e-9) | (q_start > upper + 1e-9))
        if outside.size:
            j = outside[0]
            raise ValueError(f"q_start is outside the joint limits with respect_limits=True: "
                             f"{robot.joint_names[j]} = {q_start[j]:.6g} not in [{lower[j]:.6g}, {upper[j]:.6g}]")
    if not isinstance(restarts, (int, np.integer)) or restarts < 0:
        raise ValueError(f"restarts must be a non-negative integer, got {restarts!r}")
    if R_goal is None:
        fun = ik_function(robot, frame)

        def evaluate(q):
            p, J = fun(q)
            p = np.asarray(p).ravel()
            return p, p_goal - p, np.asarray(J), 0.0
    else:
        R_row = rotation(R_goal, "R_goal").ravel()
        scale = np.sqrt(positive(rotation_weight, "rotation_weight"))
        fun = ik_function(robot, frame, orientation=True)

        def evaluate(q):  # e = (p_goal - p, -s r), J = (dp/dq, s dr/dq): the step lowers |e|
            p, J, r, Jr = fun(q, R_row)
            p, r = np.asarray(p).ravel(), np.asarray(r).ravel()
            return p, np.r_[p_goal - p, -scale * r], np.vstack([np.asarray(J), scale * np.asarray(Jr)]), \
                float(np.linalg.norm(r))

    q0 = np.clip(q_start, lower, upper) if respect_limits else q_start.copy()
    turn = np.asarray(robot.continuous, bool)

    def iterate(q):
        if rows is None:
            return _iterate(evaluate, q, q_start, lower, upper, pull, damping, tol, max_iter, respect_limits, polish)
        iterations = 0
        for stage, weight in enumerate(ROW_WEIGHTS):
            # the pull only in the first stage: at the boundary the damping grows until the pull's
            # step, which the damping does not shrink, is all that is left, and no step is accepted
            result = _iterate(_with_rows(evaluate, rows, np.sqrt(weight)), q, q_start, lower, upper,
                              pull if stage == 0 else 0.0, damping, tol, max_iter, respect_limits, polish)
            iterations += result.iterations
            q = result.q
        result.iterations = iterations
        return result

    def run(q):
        result = iterate(q)
        result.q = unwind(result.q, q_start, turn, lower, upper, respect_limits)
        result.accepted = accept is None or bool(accept(result.q))
        return result

    def rank(result):  # accepted first, then reached (nearest q_start first) or the smallest task error
        if nearest and result.accepted and result.converged:
            return (False, False, float(np.linalg.norm(result.q - q_start)))
        return (not result.accepted, True, result.residual)

    best = run(q0)
    total = best.iterations
    if not (best.converged and best.accepted) and restarts:
        # Local minima of |e| (folded arms) are escaped from seeded random configurations; the pull
        # still targets q_start. Seeds: uniform inside the limits (continuous joints: q_start +- pi).
        rng = np.random.default_rng(0)
        lo = np.where(np.isfinite(lower), lower, q_start - np.pi)
        up = np.where(np.isfinite(upper), upper, q_start + np.pi)
        for _ in range(restarts):
            trial = run(rng.uniform(lo, up))
            total += trial.iterations
            if rank(trial) < rank(best):
                best = trial
            if best.converged and best.accepted and not nearest:
                break
    best.iterations = total
    if strict and not best.converged:
        goal = ", ".join(f"{x:.4g}" for x in p_goal)
        reached = ", ".join(f"{x:.4g}" for x in best.p)
        name = getattr(robot, "name", "the robot")
        where = "" if frame is None else f" (frame {frame!r})"
        limits = " within its joint limits" if respect_limits else ""
        starts = f"{1 + restarts} starts" if restarts else "1 start"
        if best.message.startswith("stopped after max_iter"):
            head = f"goal ({goal}) m was not reached by {name}{where}{limits} within max_iter = {max_iter}"
        else:
            head = f"goal ({goal}) m is out of reach of {name}{where}{limits}"
        turned = "" if R_goal is None else f", its rotation {best.rotation_error:.4g} rad away,"
        exc = ValueError(f"{head}: the closest end-effector position found is {best.error:.4g} m away{turned} "
                         f"at ({reached}) m (tol {tol:g} m, {starts}, {total} iterations)")
        exc.result = best
        raise exc
    return best


ROW_WEIGHTS = (1e2, 1e4, 1e6, 1e8, 1e10)
"""The weights of the rows' violations (1/m^2 against the goal's metres) in solve_ik's stages with
``rows``: raised 100-fold per stage from a violation the first run can cross (centimetres) to one
that leaves the closest clear configuration 1e-11 m inside the rows; each stage starts where the last
one ended. The exported package holds the same stages (planner.c)."""


def _with_rows(evaluate, rows, scale):
    """evaluate with the rows' violations appended to the task error: (e, scale max(0, -rho)) and
    their Jacobian (J, scale drho/dq) on the violated rows (0 elsewhere): the step lowers both."""
    def evaluate_rows(q):
        p, e, J, rot = evaluate(q)
        rho, drho = rows(q)
        violated = rho < 0
        return p, np.r_[e, -scale * np.where(violated, rho, 0.0)], \
            np.vstack([J, scale * np.where(violated[:, None], drho, 0.0)]), rot
    return evaluate_rows


def unwind(q, q_start, turn, lower, upper, respect_limits: bool = True) -> np.ndarray:
    """q with each continuous joint (``turn``) at the equivalent angle (the same pose) nearest
    q_start; with ``respect_limits``, nearest inside [lower, upper]: one turn less if the nearest is
    outside (that one lies between q_start and q, so inside when both are). The bounds of a problem's
    joint goal are finite for every joint (the travel vmax T of the horizon), so this cannot wait
    for infinite bounds: a forearm roll 6.6 rad from q_start inside a travel of 7.9 rad is 0.29 rad
    from it."""
    k = np.where(turn, np.round((q - q_start) / (2 * np.pi)), 0.0)
    if respect_limits:
        wrapped = q - 2 * np.pi * k
        k = np.where((wrapped >= lower) & (wrapped <= upper), k, k - np.sign(k))
    return q - 2 * np.pi * k


def _iterate(evaluate, q, q_start, lower, upper, pull, damping, tol, max_iter, respect_limits,
             polish) -> IKResult:
    """One Levenberg-Marquardt run from q (see the module docstring); evaluate(q) -> (p, e, J, the
    rotation error in rad)."""
    nq = q.size
    p, e, J, rot = evaluate(q)
    err = float(np.linalg.norm(e))
    mu, iterations, message, stalled = 1.0, 0, "", 0
    eye = np.eye(e.size)

    def reached(e, rot):
        return float(np.linalg.norm(e[:3])) < tol and rot < tol

    while True:
        if reached(e, rot):
            message = f"converged: error {err:.3g} < tol {tol:g} (m, rad)"
            break
        if iterations >= max_iter:
            message = f"stopped after max_iter = {max_iter} iterations"
            break
        iterations += 1
        lam2 = damping**2 + 0.5 * mu * err**2
        k_pull = pull if err >= polish else 0.0
        free = np.ones(nq, dtype=bool)
        for _ in range(nq + 1 if respect_limits else 1):
            Jf = J * free
            A = Jf @ Jf.T + lam2 * eye
            AinvJ = np.linalg.solve(A, Jf)              # rows x nq
            dq = AinvJ.T @ e
            if k_pull:
                r = (q_start - q) * free
                dq += k_pull * (r - Jf.T @ (AinvJ @ r))
            if not respect_limits:
                break
            push_out = free & (((q <= lower) & (dq < 0)) | ((q >= upper) & (dq > 0)))
            if not push_out.any():
                break
            free &= ~push_out
        q_new = q + dq
        if respect_limits:
            q_new = np.clip(q_new, lower, upper)
        p_new, e_new, J_new, rot_new = evaluate(q_new)
        err_new = float(np.linalg.norm(e_new))
        if err_new < err:
            # accepted: count stalls (negligible decrease), then relax the damping
            stalled = stalled + 1 if err - err_new <= 1e-10 + 1e-9 * err else 0
            q, p, e, J, err, rot = q_new, p_new, e_new, J_new, err_new, rot_new
            mu = max(mu / 3.0, 1e-3)
            if stalled >= 3:
                message = "stopped: the error no longer decreases"
                break
        else:
            mu *= 10.0
            if mu > 1e8:
                message = "stopped: no step decreases the error"
                break
    return IKResult(q=q, error=float(np.linalg.norm(e[:3])), iterations=iterations, converged=reached(e, rot), p=p,
                    message=message, rotation_error=rot, residual=err)
