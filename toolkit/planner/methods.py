"""The paper's methods by name, their initial paths (the methods themselves, over both backends, are
:func:`toolkit.methods.plan`).

- ``adapt``: the adaptive initial path alone (docs/method.md, 'The initial paths').
- ``optimal-adapt``: the projected constrained iLQR with the Adapt path as initial nominal and as
  the tracked reference (the paper's method).
- ``optimal-lqr``: the same solver and cost with the velocity-LQR path ('The initial paths'; at the acceleration
  and torque levels a double-integrator LQR per joint, executed in closed loop: _second_order_leg).
"""

from __future__ import annotations

import numpy as np

from .adapt import adapt_path
from .lqr import lqr_path

METHODS = ("optimal-adapt", "optimal-lqr", "adapt")


def initial_path(problem, method: str, loop=None, closed_loop=None):
    """(xs, us) of the initial path of ``method`` toward the problem's joint goal, through its
    waypoints (the via-points' configurations, Problem.waypoints): one leg per waypoint, each the
    method's path from the end of the one before (at rest: the law and the LQR start there).

    loop: the Adapt simulation loop; closed_loop: the rollout of a second-order leg (the arguments of
    closed_loop_rollout after the problem). Default NumPy; the C backend passes its own."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; methods are: {', '.join(METHODS)}")
    legs = [(0, problem.q0)] + problem.waypoints() + [(problem.N, problem.q_goal)]
    # the Adapt model's velocity is clipped where the problem's limits are below the model's (its
    # torque saturation caps it near the model's own: Problem(velocity_limits=...) below them)
    tight = problem.velocity_limit < problem.robot.velocity_limit
    v_max = np.where(tight, problem.velocity_limit, np.inf) if tight.any() else None
    second_order = problem.nx_dynamics != problem.nq
    # a second-order leg is rolled out through the problem's dynamics, the remembered control
    # (terms.control_change) included; a kinematic leg is a path of q alone
    xs, us = [problem.x0[None, :] if second_order else problem.x0[None, :problem.nx_dynamics]], []
    for (k0, _), (k1, target) in zip(legs, legs[1:]):
        if k1 <= k0:  # a via-point at t = 0
            continue
        start = xs[-1][-1]
        if second_order:
            leg = _second_order_leg(problem, method, start, target, k1 - k0, loop, closed_loop)
        elif method == "optimal-lqr":
            leg = lqr_path(start, target, k1 - k0, problem.dt, u_max=problem.velocity_limit)
        else:
            path = adapt_path(problem.robot, start, target, T=(k1 - k0) * problem.dt, dt=problem.dt, loop=loop,
                              velocity_limit=v_max)
            leg = path.xs, path.us
        xs.append(leg[0][1:])
        us.append(leg[1])
    xs, us = np.vstack(xs), np.vstack(us)
    if problem.n_memory and not second_order:  # the previous control (terms.control_change): u_{-1} = 0
        xs = np.hstack([xs, np.vstack([problem.x0[problem.nx_dynamics:], us])])
    return xs, us


TRACKING_FREQUENCY = 10.0
"""omega (rad/s) of the PD that rolls a second-order initial path out in closed loop: a_cmd = a_ref +
omega^2 (q_ref - q) + 2 omega (v_ref - v), critically damped (closed_loop_rollout)."""

LQR_TIME_CONSTANT = 0.5
"""T (s) of Optimal-LQR's double-integrator LQR at the acceleration and torque levels (a double
pole at -1 / T, double_integrator_lqr_gain): the error falls as (1 + t / T) e^(-t / T), 5e-4 of
the start's at 5 s (the kinematic velocity LQR's time constant of 1 s: e^-5 = 7e-3)."""


def _second_order_leg(problem, method, x_start, q_target, n, loop=None, closed_loop=None):
    """A leg of the initial path of a second-order problem, x = (q, v), rolled out through the
    problem's own dynamics in closed loop (closed_loop_rollout), so that the path is a trajectory of the
    problem that keeps the efforts and the velocity limits.

    - Optimal-Adapt: the kinematic Adapt path (positions q_i, velocities v_{i+1} = (q_{i+1} - q_i) / dt,
      accelerations a_i = (v_{i+1} - v_i) / dt) tracked by computed torque plus a PD on it,
      a_cmd = a_i + omega^2 (q_i - q) + 2 omega (v_i - v), scaled into the efforts. Where no effort
      binds the rollout is the path itself (tau = RNEA(q_i, v_i, a_i), which
      the semi-implicit step v+ = v + dt ABA(q, v, tau) returns exactly). Fetch, dt = 20 ms: the path
      asks 2.1x the shoulder pan's effort over its first stages (the Adapt path reaches the velocity
      limits in about 40 ms); executed open loop with the torques clipped it diverges to NaN.
    - Optimal-LQR: the LQR of the double integrator of each joint (v+ = v + dt a, q+ = q + dt v+)
      toward (q_goal, 0) with the time constant LQR_TIME_CONSTANT, executed the same way
      (a_cmd = -K (x - x_goal)).

    At the acceleration level the control is a_cmd itself.

    The Adapt law run as a torque law on the problem's own dynamics (tau = gamma Lambda(e) + g(q))
    overshoots there: its gains are set for the estimated model's damping, which ABA has not (panda,
    1 s: joint velocities 59 rad/s past their limits)."""
    nq, dt = problem.nq, problem.dt
    if problem.dynamics_kind not in ("acceleration", "torque"):
        raise NotImplementedError("the initial path of a problem with its own dynamics Function: pass one "
                                  "(Problem.with_reference) and solve with the planner directly")
    if method == "optimal-lqr":  # the LQR toward (q_goal, 0): a PD on a reference at rest there
        kp, kd = double_integrator_lqr_gain(dt, LQR_TIME_CONSTANT)
        q_ref, v_ref, a_ref = np.tile(q_target, (n, 1)), np.zeros((n, nq)), np.zeros((n, nq))
    else:
        path = adapt_path(problem.robot, x_start[:nq], q_target, T=n * dt, dt=dt, loop=loop)
        v = np.vstack([x_start[nq:2 * nq], path.us])
        q_ref, v_ref, a_ref = path.xs[:-1], v[:-1], np.diff(v, axis=0) / dt
        kp, kd = TRACKING_FREQUENCY ** 2, 2 * TRACKING_FREQUENCY
    if closed_loop is None:
        return closed_loop_rollout(problem, x_start, q_ref, v_ref, a_ref, float(kp), float(kd))
    return closed_loop(x_start, q_ref, v_ref, a_ref, float(kp), float(kd))


def closed_loop_rollout(problem, x_start, q_ref, v_ref, a_ref, kp: float, kd: float):
    """Roll the tracking law a_cmd = a_ref_i + kp (q_ref_i - q) + kd (v_ref_i - v) out through the
    problem's dynamics for n = len(q_ref) stages from x_start (in C: CSolver.closed_loop). The state is
    the problem's, x = (q, v) or, with a control-change term, (q, v, u_prev): the dynamics remember u.

    The commanded acceleration is clipped so that |v + dt a_cmd| <= v_max. At the acceleration level
    it is the control. At the torque level u = RNEA(q, v, s a_cmd) = h + s M a_cmd with the largest
    s in [0, 1] that keeps |u| <= the efforts (h = RNEA(q, v, 0)): the acceleration is scaled, not
    the torque clipped, so the joints keep the commanded direction (a clipped shoulder-pan torque
    alone moved the other joints through M^-1: 1.6x the upper arm roll's velocity limit on
    fetch_torque_limited) and the velocity limits hold (s a_cmd lies between 0 and a_cmd). Where h
    alone exceeds an effort the torque is clipped."""
    nq, dt, n = problem.nq, problem.dt, len(q_ref)
    vmax, umax = problem.velocity_limit, problem.control_limit
    torque = problem.dynamics_kind == "torque"
    rnea = problem.robot.rnea()
    zero = np.zeros(nq)
    xs, us = np.empty((n + 1, problem.nx)), np.empty((n, problem.nu))
    xs[0] = x = np.asarray(x_start, float)
    for i in range(n):
        q, v = x[:nq], x[nq:2 * nq]
        a_cmd = (a_ref[i] + kp * (q_ref[i] - q)) + kd * (v_ref[i] - v)
        a = np.clip(a_cmd, (-vmax - v) / dt, (vmax - v) / dt)
        if torque:
            u = np.array(rnea(q, v, a)).ravel()
            if np.any(np.abs(u) > umax):
                h = np.array(rnea(q, v, zero)).ravel()
                Ma = u - h
                with np.errstate(divide="ignore", invalid="ignore"):
                    room = np.where(Ma > 0, (umax - h) / Ma, np.where(Ma < 0, (-umax - h) / Ma, np.inf))
                scale = float(np.clip(np.min(room), 0.0, 1.0))
                u = h + scale * Ma
        else:
            u = a
        us[i] = u = np.clip(u, -umax, umax)
        xs[i + 1] = x = np.array(problem.dynamics(x, u)).ravel()
    return xs, us


def double_integrator_lqr_gain(dt: float, time_constant: float = LQR_TIME_CONSTANT) -> np.ndarray:
    """(k_q, k_v) of a = -(k_q (q - q_goal) + k_v v), the discrete LQR of one joint's double
    integrator in the semi-implicit step (v+ = v + dt a, q+ = q + dt v+) with Q = diag(1, 2 T^2) and
    R = T^4, T = time_constant (continuous limit: a = -(q - q_goal) / T^2 - 2 v / T, a double pole at
    -1 / T, critically damped: no overshoot past the joint goal, which may lie on a window's edge)."""
    import scipy.linalg

    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[dt * dt], [dt]])
    Q, R = np.diag([1.0, 2.0 * time_constant ** 2]), np.array([[time_constant ** 4]])
    S = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A).ravel()
