"""Adaptive initial path ("Adapt", [BVJ] Sec. III-A; docs/method.md, 'The initial paths').

Low-level law (per joint j, element-wise; docs/method.md, 'The initial paths')::

    e_i     = x_goal - x_i
    edot_i  = (e_i - e_{i-1}) / dt,        e_{-1} := e_0, so edot_0 = 0
    I_i     = sum_{k=0..i} e_k dt          (the current step is included)
    Lam_i   = e_i^3 + e_i edot_i^2 + e_i I_i^2
    tau_i   = sat_{tau_max}(gamma * Lam_i) + g_c(x_i)

Every term of Lam has the sign of e (Lam is odd in e for fixed edot and I). Near the goal
Lam = e (e^2 + edot^2 + I^2) ~ e (e^2 + I_inf^2): the stiffness left at the end is gamma I_inf^2, so a
joint that starts close to its goal (small I_inf) converges slowly -- the steady offset of [BVJ]'s
joint 5.

Estimated model and path (docs/method.md, 'The initial paths'): per joint, M_hat qdd + D_hat qd = tau - g_c(q) with
M_hat = diag(m_hat), D_hat = diag(d_hat); gravity is compensated exactly and cancels. Semi-implicit
Euler, starting at rest::

    qd_{i+1} = (1 - dt d/m) qd_i + (dt/m) sat(gamma Lam_i)      [then clipped to +-v_max, if asked]
    q_{i+1}  = q_i + dt qd_{i+1}

Outputs xs[i] = q_i (i = 0..N) and us[i] = qd_{i+1} (i = 0..N-1). ``xs[i+1]`` is *computed* as
``xs[i] + dt * us[i]``, so the kinematic model x+ = x + dt u of the optimiser reproduces the path
exactly, and us[i] = (xs[i+1] - xs[i]) / dt up to rounding.

Default gains (:meth:`AdaptGains.for_robot`) [ours; the paper leaves them to tuning]
-----------------------------------------------------------------------------------------
With the physical values (m = diag M(q0), d = URDF damping) the law cannot converge in 5 s: on
Fetch's shoulder lift d/m = 1/1.88 s^-1, so any oscillation decays at d/(2m) = 0.27 s^-1 at best, and
panda's URDF damping (0.003) is practically zero. The estimated model is read as the joint *with its
drive*, whose velocity loop dominates the friction:

- ``d_hat_j = max(damping_j, effort_limit_j / velocity_limit_j)``: the damping at which the maximum
  torque holds the joint at its velocity limit. The torque saturation sat_{tau_max} then caps the
  model's speed near the URDF velocity limit (this is how "the estimated path takes into account the
  torque limitations"). If a limit is missing (0, inf), ``max(damping_j, M_jj / 0.1 s)``.
- ``m_hat_j = max(M_jj(q0), tau_min d_hat_j)`` with tau_min = 0.02 s: the diagonal of the inertia at the
  start, floored so that the velocity time constant m/d is at least 20 ms. The explicit damping factor
  1 - dt d/m then stays in [0, 1) for every dt <= 20 ms (no sign flip; it is unstable for
  dt >= 2 m/d, which :func:`adapt_path` refuses). Fetch's wrist roll (M = 1.4e-3) needs the floor.
- ``gamma_j = rate * d_hat_j`` with rate = 5 s^-1 rad^-2: since m/d is short the model is
  quasi-static, qd ~ (gamma / d) Lam = rate * Lam, so one number sets the same joint-space speed law
  for every joint ([BVJ]'s "single parameter"); per joint the gain scales with the drive damping.
  rate = 5 was chosen on 30 seeded random reachable goals (FK of random in-limit configurations)
  per robot, from home, T = 5 s, dt = 1e-2: the largest final joint error was < 0.031 rad on every
  goal for Fetch and Panda (median 0.027 and 0.023 rad); rate = 3 leaves up to 0.040 rad, rate = 8
  overshoots more (up to 0.047 rad). What is left at T is the cubic regime of joints that start
  close to their goal. On the paper's example (Fetch, (0.81, -0.05, 0.80) m) the largest final error
  is 0.030 rad (forearm roll, which starts 0.066 rad away) and the end effector is 0.010 m from the
  goal, at dt = 1e-2 and 1e-3 alike.

The ``e edot^2`` term accelerates a joint while it approaches its goal and brakes it when it moves
away; with large gamma e the model's velocity runs away until the torque saturation stops it, hence
the overshoot [BVJ] reports for Adapt. ``velocity_limit=True`` additionally clips qd at the URDF limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import positive, vector

__all__ = ["AdaptGains", "AdaptPath", "AdaptiveLaw", "adapt_path", "lam", "law"]

DEFAULT_RATE = 5.0        # gamma_j / d_hat_j, s^-1 rad^-2
DEFAULT_TAU_MIN = 0.02    # floor of m_hat_j / d_hat_j, s
_FALLBACK_TAU_V = 0.1     # m/d when the URDF has no effort or velocity limit, s


def lam(e, e_dot, integral):
    """Lambda(e) = e^3 + e edot^2 + e I^2, element-wise (docs/method.md, 'The initial paths')."""
    e = np.asarray(e, dtype=float)
    return e * (e * e + np.square(e_dot) + np.square(integral))


def law(e, e_prev, integral, dt, gamma, tau_max=None):
    """Feedback torque sat_{tau_max}(gamma * Lambda(e)) of the adaptive law, without gravity compensation.

    e: current error x_goal - x (n,). e_prev: previous error; pass ``e`` itself at the first step
    (edot_0 = 0). integral: I_i = sum_{k<=i} e_k dt, **including the current e** (update it before the
    call: ``integral += e * dt``). dt: step, s. gamma: gain (n,) or scalar. tau_max: symmetric
    saturation (n,) or scalar; None = no saturation. Add g_c(x) on a robot with gravity.
    For the bookkeeping, :class:`AdaptiveLaw` does it.
    """
    e = np.asarray(e, dtype=float)
    e_dot = (e - np.asarray(e_prev, dtype=float)) / dt
    tau = np.asarray(gamma, dtype=float) * lam(e, e_dot, integral)
    if tau_max is not None:
        tau_max = np.asarray(tau_max, dtype=float)
        tau = np.clip(tau, -tau_max, tau_max)
    return tau


class AdaptiveLaw:
    """The law with its state (previous error, integral), usable as feedback in a simulator.

    ``ctrl = AdaptiveLaw(gamma, dt, tau_max)``; then at every step ``tau = ctrl(x_goal - x) + g_c(x)``.
    The first call after construction or :meth:`reset` uses edot = 0; every call adds e dt to the
    integral before evaluating the law.
    """

    def __init__(self, gamma, dt: float, tau_max=None):
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt!r}")
        self.gamma = np.asarray(gamma, dtype=float)
        self.dt = float(dt)
        self.tau_max = None if tau_max is None else np.asarray(tau_max, dtype=float)
        self.reset()

    def reset(self):
        self.e_prev = None
        self.integral = None

    def __call__(self, e) -> np.ndarray:
        e = np.asarray(e, dtype=float)
        if self.e_prev is None:
            self.e_prev, self.integral = e.copy(), np.zeros_like(e)
        self.integral = self.integral + e * self.dt
        tau = law(e, self.e_prev, self.integral, self.dt, self.gamma, self.tau_max)
        self.e_prev = e.copy()
        return tau


@dataclass
class AdaptGains:
    """Per-joint parameters of the adaptive path: gain gamma, estimated inertia m_hat (kg m^2 or kg)
    and damping d_hat (N m s/rad or N s/m), each of shape (nq,). See the module docstring for the
    defaults of :meth:`for_robot`."""

    gamma: np.ndarray
    m_hat: np.ndarray
    d_hat: np.ndarray

    @classmethod
    def for_robot(cls, robot, q0=None, *, rate: float = DEFAULT_RATE, tau_min: float = DEFAULT_TAU_MIN) -> "AdaptGains":
        """Defaults from the model: d_hat = max(damping, effort/velocity limit), m_hat = max(diag M(q0),
        tau_min d_hat), gamma = rate d_hat (q0 default: robot.home)."""
        if not rate > 0 or not tau_min > 0:
            raise ValueError(f"rate and tau_min must be positive, got rate={rate!r}, tau_min={tau_min!r}")
        q0 = robot.home if q0 is None else vector(q0, robot.nq, "q0")
        M = np.diag(np.asarray(robot.mass_matrix()(q0), dtype=float)).copy()
        damping = np.nan_to_num(np.asarray(robot.damping, dtype=float), nan=0.0)
        effort = np.asarray(robot.effort_limit, dtype=float)
        vel = np.asarray(robot.velocity_limit, dtype=float)
        usable = np.isfinite(effort) & np.isfinite(vel) & (effort > 0) & (vel > 0)
        drive = np.where(usable, effort / np.where(usable, vel, 1.0), M / _FALLBACK_TAU_V)
        d_hat = np.maximum(damping, drive)
        m_hat = np.maximum(M, tau_min * d_hat)
        return cls(gamma=rate * d_hat, m_hat=m_hat, d_hat=d_hat)

    def checked(self, nq: int) -> "AdaptGains":
        gamma = vector(self.gamma, nq, "gains.gamma", broadcast=True)
        m_hat = vector(self.m_hat, nq, "gains.m_hat", broadcast=True)
        d_hat = vector(self.d_hat, nq, "gains.d_hat", broadcast=True)
        for name, arr, strict in (("gamma", gamma, False), ("m_hat", m_hat, True), ("d_hat", d_hat, False)):
            bad = np.flatnonzero(arr <= 0 if strict else arr < 0)
            if bad.size:
                raise ValueError(f"gains.{name} must be {'positive' if strict else 'non-negative'}; "
                                 f"joint {bad[0]} has {arr[bad[0]]!r}")
        return AdaptGains(gamma, m_hat, d_hat)


@dataclass
class AdaptPath:
    """Adapt path: xs (N+1, nq) joint positions, us (N, nq) joint velocities with
    xs[i+1] = xs[i] + dt us[i], tau (N, nq) the saturated feedback torque sat(gamma Lam_i) that drove
    the model (add g_c(xs[i]) for the full torque), the goal, step and gains used."""

    xs: np.ndarray
    us: np.ndarray
    tau: np.ndarray
    x_goal: np.ndarray
    dt: float
    gains: AdaptGains

    @property
    def t(self) -> np.ndarray:
        return self.dt * np.arange(self.xs.shape[0])

    @property
    def final_error(self) -> np.ndarray:
        """x_goal - xs[-1], per joint."""
        return self.x_goal - self.xs[-1]


def adapt_path(robot, x0, x_goal, *, T: float = 5.0, dt: float = 1e-3, gains: AdaptGains | None = None,
               tau_max=None, velocity_limit=None, loop=None) -> AdaptPath:
    """Simulate the adaptive law in closed loop on the estimated model (docs/method.md, 'The initial paths').

    Parameters
    ----------
    robot : toolkit.Robot (for nq and the defaults)
    x0, x_goal : (nq,) start (at rest) and joint goal, e.g. ``solve_ik(robot, p_goal, x0).q``.
    T, dt : horizon and step, s; N = T / dt steps (T must be a multiple of dt).
    gains : AdaptGains; default ``AdaptGains.for_robot(robot, x0)``.
    tau_max : torque saturation (nq,) or scalar; default ``robot.effort_limit``; ``np.inf`` = none.
    velocity_limit : None/False = no velocity clipping (as the paper); True = ``robot.velocity_limit``;
        or an array/scalar: the model velocity qd (= us) is clipped to +-velocity_limit.
    loop : the simulation loop, :func:`adapt_loop` (default) or the C one of the generated backend
        (``CSolver.adapt_loop``), which has the same arguments.
    """
    nq = robot.nq
    x0 = vector(x0, nq, "x0")
    x_goal = vector(x_goal, nq, "x_goal")
    dt, T = positive(dt, "dt"), positive(T, "T")
    N = int(round(T / dt))
    if N < 1 or abs(N * dt - T) > 1e-9 * max(1.0, T):
        raise ValueError(f"T = {T:g} s is not a positive multiple of dt = {dt:g} s")
    gains = (AdaptGains.for_robot(robot, x0) if gains is None else gains).checked(nq)
    tau_max = robot.effort_limit if tau_max is None else tau_max
    tau_max = np.broadcast_to(np.asarray(tau_max, dtype=float), (nq,)).copy()
    if np.any(np.isnan(tau_max)) or np.any(tau_max < 0):
        raise ValueError(f"tau_max must be non-negative, got {tau_max}")
    if velocity_limit is None or velocity_limit is False:
        v_max = None
    else:
        v_max = robot.velocity_limit if velocity_limit is True else velocity_limit
        v_max = np.broadcast_to(np.asarray(v_max, dtype=float), (nq,)).copy()
        if np.any(np.isnan(v_max)) or np.any(v_max <= 0):
            raise ValueError(f"velocity_limit must be positive, got {v_max}")
    decay = 1.0 - dt * gains.d_hat / gains.m_hat
    if np.any(decay <= -1.0):
        j = int(np.argmin(decay))
        raise ValueError(f"estimated model unstable at dt = {dt:g} s: dt d_hat/m_hat = {1 - decay[j]:.3g} >= 2 "
                         f"for {robot.joint_names[j]}; use dt < {2 * gains.m_hat[j] / gains.d_hat[j]:.3g} s "
                         "or a larger m_hat")
    gain_in = dt / gains.m_hat
    xs, us, taus = (loop or adapt_loop)(N, dt, x0, x_goal, gains.gamma, decay, gain_in, tau_max, v_max)
    return AdaptPath(xs=xs, us=us, tau=taus, x_goal=x_goal, dt=dt, gains=gains)


def adapt_loop(N, dt, x0, x_goal, gamma, decay, gain_in, tau_max, v_max):
    """The closed loop of the law on the estimated model (docs/method.md, 'The initial paths'): xs, us, taus."""
    nq = x0.size
    xs = np.empty((N + 1, nq))
    us = np.empty((N, nq))
    taus = np.empty((N, nq))
    xs[0] = x0
    v = np.zeros(nq)
    integral = np.zeros(nq)
    e_prev = x_goal - x0                      # e_{-1} := e_0, so edot_0 = 0
    for i in range(N):
        e = x_goal - xs[i]
        integral = integral + e * dt          # I_i includes the current step
        e_dot = (e - e_prev) / dt
        tau = gamma * (e * (e * e + e_dot * e_dot + integral * integral))
        tau = np.minimum(np.maximum(tau, -tau_max), tau_max)
        v = decay * v + gain_in * tau
        if v_max is not None:
            v = np.minimum(np.maximum(v, -v_max), v_max)
        taus[i] = tau
        us[i] = v
        xs[i + 1] = xs[i] + dt * v
        e_prev = e
    return xs, us, taus
