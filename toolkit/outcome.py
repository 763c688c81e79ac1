"""Whether a solve reached its frame goal, and which rows keep it away.

A solver's status says how its iteration ended: ``converged`` is a stationary point. A stationary
point of the cost can still miss the goal it was asked for, by a wide margin: a goal inside a box
ended 120-160 mm away, and a goal 3 m away (out of reach) at the closest the arm gets; both were
reported ``converged`` and ``success``. :func:`classify` reads the end of every solve (every method,
both planner backends, Ipopt) against the problem's terminal frame goals (the terminal cost terms
with a position or rotation goal of a frame: ``ee_position``, ``ee_orientation``, ``ee_pose``,
``frame_position``, the paper's ``goal``):

- the miss: the largest distance of a goal frame from its goal position (m) and the largest angle
  |log(R_goal^T R)| from its goal rotation (rad) at x_N;
- reached: miss <= ``GOAL_TOLERANCE`` and angle <= ``GOAL_ROTATION_TOLERANCE``;
- the blocking rows: clearance rows at their boundary at x_N (within ``ACTIVE_BAND`` plus their
  tolerance of the clearance at which the solver holds them: rho_b in pin mode, rho_0 in field
  mode) whose gradient points against the goal's descent direction d = -grad_x sum 1/2 w |r|^2 of
  the goal terms (cosine below ``-OPPOSING_COSINE``): moving toward the goal would push into them.
  That is the first-order reason a stationary point stops short of the goal, whatever the row
  (an obstacle, a joint window, a user's constraint).

A converged solve that misses is ``goal_not_reached`` (``Result.success`` False, ``Result.stationary``
True: the solver's stationarity is unchanged and its own status kept in ``info["goal"]``); other
statuses stay as they are and get the same ``info["goal"]``. Problems without a frame goal (costs
only, or frame goal terms of weight 0) are not classified. The numbers come from one CasADi Function of x_N (:func:`goal_check_function`,
``Problem.goal_check``) that the exported C package compiles too (``tk_planner_goal_outcome``), so
Python and C classify alike. This is a classification of the end point: no iterate changes.
"""

from __future__ import annotations

import re

import casadi as ca
import numpy as np

from .result import CONVERGED, GOAL_NOT_REACHED

GOAL_TOLERANCE = 0.05
"""m: a frame goal is reached when its frame ends within this of the goal position. The one goal
tolerance of the toolkit: the paper's experiments count an executed trajectory's goal reached by it
too (toolkit.reproduce.experiments), and the exported package compiles it in (TK_GOAL_TOLERANCE).
5 cm is loose for a plan (the paper's problem ends 1e-8 m from its goal), so that only a goal that
is really missed (a box, a window, out of reach) is reported so, never a soft weight's few mm."""

GOAL_ROTATION_TOLERANCE = 0.1
"""rad: the rotation goal's counterpart, about GOAL_TOLERANCE over a 0.5 m lever (5.7 degrees)."""

ACTIVE_BAND = 1e-3
"""m or rad: a row within this (plus its tolerance) of the clearance at which the solver holds it is
at its boundary (a pinned row sits there to its tolerance; the curvature of a distance leaves it a
little inside)."""

OPPOSING_COSINE = 1e-3
"""A row opposes the goal when cos(grad rho, d) < -this: rows that the goal direction does not move
(a velocity row, a window of a joint the goal does not need) have a cosine of 0 to rounding."""


def stated_goals(problem) -> list:
    """The terminal frame goal terms (Problem's cost terms) with a positive weight: a goal whose weight
    is 0 is not asked for (the paper's problem with w_T = 0 is a quadratic tracking problem)."""
    return [c for c in problem._frame_goals() if c.weight > 0]


def goal_check_function(problem) -> ca.Function | None:
    """(x, lower, upper, obstacles, p) -> (position_miss, rotation_miss, rho, cosine) at a terminal
    state x: each terminal position goal's distance (m), each rotation goal's angle (rad), the
    clearance rows (Problem.clearance) and the cosine between each row's gradient and the goal terms'
    descent direction. None without a terminal frame goal."""
    goals = stated_goals(problem)
    if not goals:
        return None
    from .problem import terms

    robot, nq = problem.robot, problem.nq
    x = ca.SX.sym("x", problem.nx)
    lower, upper = ca.SX.sym("lower", nq), ca.SX.sym("upper", nq)
    obstacles, p_all = ca.SX.sym("obstacles", problem.obstacle_data.size), ca.SX.sym("p", problem.n_params)
    p = problem._param_symbols(p_all)
    q = x[:nq]
    stage = terms.Stage(q, None, ca.DM(problem.q0), ca.DM.zeros(nq), ca.DM(problem.q0), robot)
    position, rotation, cost = [], [], 0
    for c in goals:
        frame, position_param, rotation_param = c.spec.frame_goal
        p_frame, R_frame = robot.fk(frame)(q)
        if position_param:
            position.append(ca.norm_2(p_frame - p[position_param]))
        if rotation_param:
            rotation.append(ca.norm_2(terms.log3(ca.reshape(p[rotation_param], 3, 3) @ R_frame)))  # R_goal^T R
        cost += 0.5 * c.weight * ca.sumsqr(c.spec.residual(stage, **{k: p[k] for k in c.spec.params}))
    d = -ca.gradient(cost, x)
    rho = problem.clearance(x, lower, upper, obstacles, p_all)
    G = ca.jacobian(rho, x)
    norms = ca.sqrt(ca.sum2(G * G))
    cosine = (G @ d) / ca.fmax(norms * ca.norm_2(d), 1e-300)
    outs = [ca.densify(ca.vertcat(*v)) if v else ca.SX(0, 1) for v in (position, rotation)]
    return ca.Function("goal_check", [x, lower, upper, obstacles, p_all],
                       [*outs, ca.densify(rho), ca.densify(cosine)],
                       ["x", "lower", "upper", "obstacles", "p"], ["position_miss", "rotation_miss", "rho", "cosine"],
                       {"cse": True})


def row_bands(problem, options=None) -> np.ndarray:
    """Per clearance row, the clearance up to which it counts as at its boundary: the solver's
    activation boundary (rho_b in pin mode, rho_0 in field mode; 0 for Ipopt, options None) plus its
    tolerance plus ACTIVE_BAND."""
    from .planner import active_set
    from .planner.ilqr import ILQROptions, clearance_tolerances

    o = options or ILQROptions()
    joint = np.array(problem.constraint_kinds) == "joint"
    boundary = 0.0
    if options is not None:
        boundary = active_set.boundary(o.constraint_mode, np.full(problem.nc, o.rho_b),
                                       np.where(joint, o.rho_0_joint, o.rho_0_obstacle))
    return boundary + clearance_tolerances(problem, o) + ACTIVE_BAND


def goal_outcome(problem, xs, options=None) -> dict | None:
    """The goal report of the trajectory xs (its last state): ``reached``, ``distance_m`` (the largest
    position miss, 0 without a position goal), ``rotation_error_rad`` (0 without a rotation goal),
    the two tolerances, ``blocking_rows`` (the names of the rows that keep it away, Problem.
    constraint_names) and ``explanation`` (a sentence); None for a problem without a frame goal."""
    check = problem.goal_check
    if check is None:
        return None
    outs = check(np.asarray(xs)[-1], problem.lower, problem.upper, problem.obstacle_data, problem.param_data)
    position, rotation, rho, cosine = (np.asarray(v, dtype=float).ravel() for v in outs)
    distance = float(position.max()) if position.size else 0.0
    angle = float(rotation.max()) if rotation.size else 0.0
    blocking = np.flatnonzero((rho <= row_bands(problem, options)) & (cosine < -OPPOSING_COSINE)).tolist()
    reached = distance <= GOAL_TOLERANCE and angle <= GOAL_ROTATION_TOLERANCE
    report = {"reached": bool(reached), "distance_m": distance, "rotation_error_rad": angle,
              "tolerance_m": GOAL_TOLERANCE, "rotation_tolerance_rad": GOAL_ROTATION_TOLERANCE,
              "blocking_rows": [problem.constraint_names[k] for k in blocking]}
    report["explanation"] = explain(problem, report, blocking)
    return report


def classify(problem, result, options=None):
    """``result`` with its goal report in ``info["goal"]`` and, if it converged but missed the goal,
    status ``goal_not_reached`` (the solver's own status kept as ``info["goal"]["solver_status"]``).
    ``options``: the planner's ILQROptions (None for Ipopt). Returns the same object."""
    report = goal_outcome(problem, result.xs, options)
    if report is None:
        return result
    report["solver_status"] = result.status
    result.info["goal"] = report
    if result.status == CONVERGED and not report["reached"]:
        result.status = GOAL_NOT_REACHED
    return result


_OBSTACLE_ROW = re.compile(r"sphere(\d+)@.*~obstacle(\d+)$")


def explain(problem, report: dict, blocking: list[int]) -> str:
    """One sentence: how far the goal is missed and, per obstacle, window or constraint, what keeps it
    away (e.g. "the box at (0.75, 0.05, 0.65) keeps link spheres 3 and 4 away")."""
    miss = [f"{1000 * report['distance_m']:.1f} mm from its goal (tolerance {1000 * GOAL_TOLERANCE:g} mm)"]
    if report["rotation_error_rad"] or any(c.spec.frame_goal[2] for c in stated_goals(problem)):
        miss.append(f"{report['rotation_error_rad']:.3g} rad from its goal rotation "
                    f"(tolerance {GOAL_ROTATION_TOLERANCE:g} rad)")
    frames = {c.spec.frame_goal[0] for c in stated_goals(problem)}
    who = "the end effector" if frames == {None} else "the goal frame"
    head = f"{who} ends " + " and ".join(miss)
    if report["reached"]:
        return f"{head}: reached"
    spheres: dict[int, list[int]] = {}
    others = []
    for k in blocking:
        name, kind = problem.constraint_names[k], problem.constraint_kinds[k]
        found = _OBSTACLE_ROW.match(name) if kind == "obstacle" else None
        if found:
            spheres.setdefault(int(found.group(2)), []).append(int(found.group(1)))
        elif kind == "joint":
            j = problem.constraint_joints[k]
            side, bound = ("upper", problem.upper[j]) if name.endswith("<=upper") else ("lower", problem.lower[j])
            model = problem.robot.upper[j] if side == "upper" else problem.robot.lower[j]
            what = "joint limit" if bound == model else "window"
            others.append(f"the {what} of {problem.robot.joint_names[j]} holds it at its {side} bound ({bound:.4g} rad)")
        else:
            others.append(f"the constraint row {name} holds it at its bound")
    causes = [f"{_where(problem.obstacles[b])} keeps link sphere{'s' if len(a) > 1 else ''} {_and(a)} away"
              for b, a in spheres.items()] + others
    if not blocking:
        causes = ["no row at its boundary opposes the goal at the end (the goal is beyond the arm's reach, or the "
                  "horizon, the velocity limits or the cost's weights keep it away)"]
        info = problem.joint_goal_info or {}
        if info.get("source") == "ik" and not info.get("reached", True):
            binding = ", ".join(info.get("binding", [])) or "no bound"
            causes = [f"no row at its boundary opposes the goal at the end; the joint goal it heads for (IK) leaves "
                      f"it {1000 * info['error_m']:.1f} mm away, at {binding}"]
    return f"{head}: {'; '.join(causes)}"


def _and(items) -> str:
    items = [str(i) for i in items]
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} and {items[-1]}"


def _where(shape) -> str:
    d = shape.describe()

    def at(v):
        return "(" + ", ".join(f"{c:.3g}" for c in v) + ")"

    if "center" in d:
        return f"the {d['kind']} at {at(d['center'])}"
    if "a" in d:
        return f"the {d['kind']} from {at(d['a'])} to {at(d['b'])}"
    return f"the {d['kind']} n = {at(d['normal'])}, offset {d['offset']:.3g}"
