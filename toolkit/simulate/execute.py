"""Simulated execution of a plan on the arm's forward dynamics (docs/method.md, 'Execution feedback').

What is simulated
-----------------
The plant is the robot's own numeric Pinocchio model (``robot.model``) plus two effects the planner and
the controller do not model::

    tau_applied = sat(tau_cmd, +-effort_limit) - D v - tau_c tanh(v / v_eps)
    M(q) a + h(q, v) = tau_applied                  (a from pin.aba)

- ``D = robot.damping`` (the URDF ``<dynamics damping>``; Fetch 1, 1, 5, 1, 5, 1, 5 N m s/rad) and
- Coulomb friction ``tau_c`` = 2 % of the URDF effort limit per joint by default (Fetch: 0.68, 2.64, 1.54,
  1.32, 0.59, 0.51, 0.15 N m; Panda: 1.74 N m on joints 1-4, 0.24 N m on 5-7), smoothed with
  tanh(v / v_eps), v_eps = 0.01 rad/s, so that it stays integrable. See :class:`Friction`.

A joint whose URDF effort limit is 0 or missing is not saturated (and gets no default friction).

Integrator: semi-implicit Euler at ``dt_sim`` (1 ms) from ``xs_plan[0]`` at rest (or at ``v0``)::

    a_k     = aba(q_k, v_k, tau_applied)
    v_{k+1} = v_k + dt a_k            [damping and friction evaluated at v_{k+1}, see below]
    q_{k+1} = q_k + dt v_{k+1}

The dissipative terms are *implicit* (taken at v_{k+1}); the rest (Coriolis, gravity, the command) is at
step k. This is needed, not cosmetic: Fetch's wrist roll has a link inertia of 1.4e-3 kg m^2 and a URDF
damping of 5 N m s/rad, a time constant of 0.3 ms, so the explicit step at 1 ms is unstable
(factor 1 - dt D / M = -2.6); the friction's slope tau_c / v_eps near v = 0 is stiffer still. The step
solves ``(M + dt D) dv + dt tau_c tanh((v_k + dv) / v_eps) = dt (sat(tau_cmd) - h(q_k, v_k) - D v_k)``:

1. linearised at v_k, D_k = D + tau_c / v_eps sech^2(v_k / v_eps): ``(I + dt M^-1 D_k) dv = dt a_k`` with
   a_k = aba(q_k, v_k, sat(tau_cmd) - D v_k - tau_c tanh(v_k / v_eps)). It is computed by *one* pin.aba
   call on a copy of the model whose armature is increased by dt D_k (ABA adds the armature to the
   diagonal of M), so no matrix is formed. Exact for the damping; accepted when the linearised friction
   at v_{k+1} is within 1e-3 tau_c of the true one, which is every step of a smooth motion.
2. otherwise (the velocity crosses the tanh within one step: impacts of the plan, saturation transients,
   from rest under a large torque) the nonlinear equation is solved by Newton's method with backtracking
   on the strictly convex function it is the gradient of (see ``_implicit_friction_step``), to 1e-9 N m.
   Linearising alone would there apply tau_c |dv| / v_eps, many times the Coulomb level (19x on Fetch's
   shoulder lift when a step of the plan saturates the drives from rest). ``info`` counts
   these steps (``newton_steps``).

Without damping and friction the step is exactly the semi-implicit Euler above. The recorded ``tau`` is
the torque the step applied (its M dv / dt + h(q_k, v_k)). The plant has no joint-limit stops.

The controller (:class:`TrackingController`) runs at every simulation step (a 1 kHz joint controller)
on the measured state, optionally with Gaussian measurement noise (``noise``, ``seed``).

The plan
--------
``xs_plan`` (N+1, nq) at ``dt_plan`` is interpolated linearly at the simulation times; ``us_plan`` (N, nq)
is the plan's velocity, held over each plan interval (it is the derivative of the linear interpolation
when xs[i+1] = xs[i] + dt us[i], as for every plan of this toolkit). After the end of the plan
(``extra_time`` > 0), the reference is the last point, at zero velocity.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..checks import positive, vector
import pinocchio as pin

from ..planner.adapt import DEFAULT_RATE, AdaptGains

__all__ = ["Execution", "Friction", "TrackingController", "execute"]

DEFAULT_COULOMB_FRACTION = 0.02   # Coulomb friction torque / URDF effort limit
DEFAULT_V_EPS = 0.01              # tanh smoothing velocity of the Coulomb friction, rad/s
DEFAULT_E_SAT = 0.05              # tracking error at which the PD alone reaches the effort limit, rad
DEFAULT_ZETA = 1.0                # damping ratio of the PD on the apparent inertia
DEFAULT_KAPPA_D = 0.3             # cap of dt kd_j / m_j(q) (explicit velocity feedback per control step)
DEFAULT_KAPPA_P = 0.25            # cap of dt^2 kp_j / m_j(q)
DEFAULT_OMEGA_DT = 0.5            # cap of dt omega_j
DEFAULT_LAMBDA_SCALE = 1.0        # gamma of the Lambda term / gamma of the planner's default law
_NEWTON_MAX = 30                  # Newton iterations of the implicit friction step (rarely > 5)
_NEWTON_TOL = 1e-9                # torque residual of the implicit friction step, N m


# -- plant ----------------------------------------------------------------------------------------------

@dataclass
class Friction:
    """Unmodelled dissipation of the simulated plant, per joint (nq,).

    damping: viscous coefficient D (N m s/rad), the torque -D v. coulomb: Coulomb level tau_c (N m), the
    torque -tau_c tanh(v / v_eps). v_eps: smoothing velocity (rad/s), > 0.
    """

    damping: np.ndarray
    coulomb: np.ndarray
    v_eps: float = DEFAULT_V_EPS

    @classmethod
    def default(cls, robot, fraction: float = DEFAULT_COULOMB_FRACTION,
                v_eps: float = DEFAULT_V_EPS) -> "Friction":
        """URDF damping and Coulomb friction = ``fraction`` x effort limit (2 %; 0 where the limit is missing)."""
        if not fraction >= 0:
            raise ValueError(f"friction fraction must be non-negative, got {fraction!r}")
        return cls(damping=_damping(robot), coulomb=fraction * _effort(robot, missing=0.0), v_eps=v_eps)

    @classmethod
    def none(cls, robot) -> "Friction":
        """No damping and no friction: the plant is exactly the model."""
        return cls(damping=np.zeros(robot.nq), coulomb=np.zeros(robot.nq))

    def checked(self, nq: int) -> "Friction":
        damping = vector(self.damping, nq, "friction.damping", broadcast=True)
        coulomb = vector(self.coulomb, nq, "friction.coulomb", broadcast=True)
        for name, arr in (("damping", damping), ("coulomb", coulomb)):
            if np.any(arr < 0):
                j = int(np.flatnonzero(arr < 0)[0])
                raise ValueError(f"friction.{name} must be non-negative; joint {j} has {arr[j]!r}")
        v_eps = positive(self.v_eps, "friction.v_eps")
        return Friction(damping, coulomb, v_eps)


# -- controller -----------------------------------------------------------------------------------------

@dataclass
class TrackingController:
    """Low-level joint tracking controller used to execute a plan, per joint (nq,)::

        e       = x_plan(t) - q                       tracking error, rad
        tau_cmd = g(q) + kp(q) e + kd(q) (v_plan(t) - v) + gamma Lambda(e)

    * **The paper's part** ([BVJ] Sec. III-A, docs/method.md, 'The initial paths'): ``gamma Lambda(e) + g(q)``, with
      Lambda(e) = e^3 + e edot^2 + e I^2, edot the backward difference of e over one control step
      (edot_0 = 0) and I = sum e dt since the start (the current step included), exactly as in
      :mod:`toolkit.planner.adapt`; g(q) is gravity compensation with the model's own gravity
      (pin.computeGeneralizedGravity). The paper's execution feedback α is the same law.
    * **Ours**: the PD term ``kp e + kd (v_plan - v)`` (a velocity feed-forward toward the plan plus
      damping) and its per-step caps. The Lambda law alone is cubic, hence weak near e = 0: an error of
      0.01 rad gives gamma Lambda ~ gamma 1e-6 N m, far below the friction; executed alone
      (:meth:`paper`) it lags a 3 s plan by 0.28 rad on Fetch. With the PD on, the Lambda term is
      negligible at tracking errors of a few mrad (the measured errors do not change with gamma = 0).

    kp: N m/rad, kd: N m s/rad, gamma: N m / rad^3 (Lambda in rad^3 with edot in rad/s and I in rad s).
    gravity: compensate g(q) (False: tau_cmd without g).

    Caps, scheduled on the current configuration (ours): the controller runs explicitly at 1 kHz, so
    with m_j(q) = 1 / (M(q)^-1)_jj, the *apparent* inertia of joint j (the inertia it feels when the
    other joints move freely, <= M_jj), every step uses::

        kd_j(q) = min(kd_j, kappa_d m_j(q) / dt)      kp_j(q) = min(kp_j, kappa_p m_j(q) / dt^2)

    kappa_d = 0.3, kappa_p = 0.25 (None = no cap). Then the eigenvalues of dt M^-1 K_d are at most kappa_d
    times the largest eigenvalue of the correlation matrix of M^-1 (<= 2 where only pairs of joints couple
    strongly, <= nq always; the explicit limit is 2), and likewise for dt^2 M^-1 K_p. Fixed gains are
    not enough: on Panda, when joint 2 passes near 0, joints 1 and 3 become coaxial, their differential
    mode is only link 2's inertia, and gains sized at the start drove a period-2 limit cycle at the
    effort limits on the Adapt path of the paper's example.

    Defaults (:meth:`for_robot`) [ours], for a control step dt (= dt_sim, 1 ms). Each joint is a PD on
    its apparent inertia at the start, m_j = m_j(q0), with natural frequency omega_j and damping ratio
    zeta::

        omega_j = min(0.5 / dt, sqrt(effort_j / (m_j e_sat)))
        kp_j    = m_j omega_j^2
        kd_j    = 2 zeta m_j omega_j

    e_sat = 0.05 rad: the P term alone reaches the effort limit at a 0.05 rad error (a joint without an
    effort limit gets omega_j = 0.5 / dt). zeta = 1. So kp_j = effort_j / e_sat unless the bandwidth cap
    binds (not on Fetch or Panda), and the inertia sets kd. gamma = the planner's default gains,
    :meth:`AdaptGains.for_robot` (rate 5 s^-1 rad^-2 times the drive damping). At home, dt = 1 ms:
    Fetch kp = 676, 2635, 1539, 1324, 587, 514, 147 N m/rad, kd = 59, 73, 30, 37, 5.1, 8.1, 0.86 N m s/rad
    (capped at home to 3.4 on the forearm roll and 0.38 on the wrist roll);
    Panda kp = 1740 (joints 1-4), 240 (5-7) N m/rad, kd = 43, 82, 61, 53, 6.0, 5.7, 2.5 N m s/rad
    (capped at home to 2.0 on joint 7).

    Stability of the linearised 1 kHz loop on the ideal plant (no damping, no friction; gain margin =
    the factor on kp and kd together that makes it unstable): >= 3.4 at home; with the home gains and
    the caps at 30 random in-limit configurations, >= 2.6 (Fetch) and >= 2.8 (Panda); without the caps
    the home gains are unstable at 5 (Fetch) and 3 (Panda) of these configurations. Sizing the gains on
    M_jj instead of the apparent inertia is unstable at some configurations even when sized there.
    """

    kp: np.ndarray
    kd: np.ndarray
    gamma: np.ndarray
    gravity: bool = True
    kappa_d: float | None = DEFAULT_KAPPA_D
    kappa_p: float | None = DEFAULT_KAPPA_P

    @classmethod
    def for_robot(cls, robot, q0=None, *, dt: float = 1e-3, e_sat: float = DEFAULT_E_SAT,
                  zeta: float = DEFAULT_ZETA, lambda_scale: float = DEFAULT_LAMBDA_SCALE,
                  rate: float = DEFAULT_RATE) -> "TrackingController":
        """Default gains from diag M(q0)^-1, the effort limits and the control step dt (q0 default:
        robot.home); see the class doc."""
        for name, value in (("dt", dt), ("e_sat", e_sat), ("zeta", zeta)):
            positive(value, name)
        if not lambda_scale >= 0:
            raise ValueError(f"lambda_scale must be non-negative, got {lambda_scale!r}")
        q0 = robot.home if q0 is None else vector(q0, robot.nq, "q0")
        m = _apparent_inertia(robot.model, robot.model.createData(), robot.to_pinocchio(q0))
        effort = _effort(robot, missing=np.inf)
        omega = np.minimum(DEFAULT_OMEGA_DT / dt, np.sqrt(effort / (m * e_sat)))
        gamma = lambda_scale * AdaptGains.for_robot(robot, q0, rate=rate).gamma
        return cls(kp=m * omega**2, kd=2.0 * zeta * m * omega, gamma=gamma)

    @classmethod
    def paper(cls, robot, q0=None, *, rate: float = DEFAULT_RATE) -> "TrackingController":
        """The paper's law alone as feedback: tau = gamma Lambda(e) + g(q), no PD (for comparison)."""
        gamma = AdaptGains.for_robot(robot, q0, rate=rate).gamma
        return cls(kp=np.zeros(robot.nq), kd=np.zeros(robot.nq), gamma=gamma)

    def gains_at(self, robot, q, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(kp(q), kd(q)) after the caps, at planning configuration q and control step dt."""
        minv = 1.0 / _apparent_inertia(robot.model, robot.model.createData(), robot.to_pinocchio(q))
        kp, kd = np.asarray(self.kp, dtype=float), np.asarray(self.kd, dtype=float)
        if self.kappa_p is not None:
            kp = np.minimum(kp, self.kappa_p / (dt * dt * minv))
        if self.kappa_d is not None:
            kd = np.minimum(kd, self.kappa_d / (dt * minv))
        return kp, kd

    def checked(self, nq: int) -> "TrackingController":
        out = []
        for name in ("kp", "kd", "gamma"):
            arr = vector(getattr(self, name), nq, f"controller.{name}", broadcast=True)
            if np.any(arr < 0):
                j = int(np.flatnonzero(arr < 0)[0])
                raise ValueError(f"controller.{name} must be non-negative; joint {j} has {arr[j]!r}")
            out.append(arr)
        caps = []
        for name in ("kappa_d", "kappa_p"):
            value = getattr(self, name)
            caps.append(None if value is None else positive(value, f"controller.{name}"))
        return TrackingController(*out, gravity=bool(self.gravity), kappa_d=caps[0], kappa_p=caps[1])


# -- result ---------------------------------------------------------------------------------------------

@dataclass
class Execution:
    """Executed trajectory at dt_sim, K steps.

    t (K+1,) s; q, v (K+1, nq) joint positions and velocities; q_plan, v_plan (K+1, nq) the reference
    at the same times; tau (K, nq) the torque applied during step k (after saturation, damping and
    friction); tau_motor (K, nq) the saturated command sat(tau_cmd, +-effort) of step k; ee (K+1, 3)
    end-effector positions (world); saturated_steps (K,) whether any joint's command hit its effort limit
    at step k; effort_limit (nq,) the limits used (inf = none); controller, friction: what was used
    (checked copies); wall_time: seconds spent in the integration loop; info: K, N, dt_plan, extra_time,
    newton_steps / newton_iterations (steps whose friction needed the nonlinear solve).
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    q_plan: np.ndarray
    v_plan: np.ndarray
    tau: np.ndarray
    tau_motor: np.ndarray
    ee: np.ndarray
    saturated_steps: np.ndarray
    effort_limit: np.ndarray
    dt: float
    controller: TrackingController
    friction: Friction
    wall_time: float = 0.0
    info: dict = field(default_factory=dict)

    @property
    def tracking_error(self) -> np.ndarray:
        """q_plan - q, (K+1, nq), rad."""
        return self.q_plan - self.q

    @property
    def max_tracking_error(self) -> float:
        """max over time and joints of |q_plan - q|, rad."""
        return float(np.max(np.abs(self.tracking_error)))

    @property
    def final_tracking_error(self) -> float:
        """max over joints of |q_plan - q| at the last sample, rad."""
        return float(np.max(np.abs(self.tracking_error[-1])))

    @property
    def saturated(self) -> bool:
        """Whether the command hit an effort limit at any step."""
        return bool(np.any(self.saturated_steps))

    def ee_error(self, goal) -> float:
        """||ee(t_K) - goal||, m."""
        return float(np.linalg.norm(self.ee[-1] - vector(goal, 3, "goal")))

    def rmse_ee(self, goal) -> float:
        """RMS over the executed samples of ||ee(t_k) - goal||, m."""
        d = self.ee - vector(goal, 3, "goal")
        return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))

    def window_violation(self, lower, upper) -> float:
        """Largest violation of lower <= q <= upper over the executed trajectory, rad (0 = none).

        lower, upper: (nq,) or scalars; +-inf for no bound."""
        nq = self.q.shape[1]
        lo = _bound(lower, nq, "lower")
        up = _bound(upper, nq, "upper")
        with np.errstate(invalid="ignore"):
            viol = np.maximum(lo - self.q, self.q - up)
        viol = np.nan_to_num(viol, nan=0.0, neginf=0.0)
        return float(max(0.0, np.max(viol)))


# -- simulation -----------------------------------------------------------------------------------------

def execute(robot, xs_plan, us_plan, dt_plan: float, *, dt_sim: float = 1e-3,
            controller: TrackingController | None = None, friction: Friction | float | None = None,
            extra_time: float = 0.0, noise=0.0, seed=None, v0=None) -> Execution:
    """Execute a plan on the simulated arm (see the module docstring).

    Parameters
    ----------
    robot : toolkit.Robot
    xs_plan : (N+1, nq) planned joint positions at dt_plan; the simulation starts at xs_plan[0], at rest.
    us_plan : (N, nq) planned joint velocities (xs[i+1] = xs[i] + dt_plan us[i]); None = the finite
        differences of xs_plan.
    dt_plan : plan step, s. dt_sim : simulation and control step, s (default 1 ms).
    controller : :class:`TrackingController`; default
        ``TrackingController.for_robot(robot, xs_plan[0], dt=dt_sim)``.
    friction : :class:`Friction`; None = ``Friction.default(robot)`` (URDF damping + 2 % Coulomb);
        a number f = URDF damping + Coulomb f x effort limit; ``Friction.none(robot)`` for an ideal plant.
    extra_time : s of simulation after the plan, with its last point held (settling).
    noise : standard deviation of Gaussian noise on the measured q (rad) seen by the controller, or a pair
        (sigma_q rad, sigma_v rad/s). seed : seed of the noise generator.
    v0 : initial joint velocity (nq,), rad/s; None = at rest (the normal case; for tests of the plant).

    Returns an :class:`Execution`. Raises ValueError naming the field on bad input.
    """
    nq = robot.nq
    dt_plan = positive(dt_plan, "dt_plan")
    dt = positive(dt_sim, "dt_sim")
    extra_time = positive(extra_time, "extra_time", allow_zero=True)
    xs = _matrix(xs_plan, nq, "xs_plan")
    N = xs.shape[0] - 1
    if N < 1:
        raise ValueError(f"xs_plan must have at least 2 rows (N+1 with N >= 1), got shape {xs.shape}")
    if us_plan is None:
        us = np.diff(xs, axis=0) / dt_plan
    else:
        us = _matrix(us_plan, nq, "us_plan")
        if us.shape[0] != N:
            raise ValueError(f"us_plan must have shape ({N}, {nq}) for xs_plan of shape {xs.shape}, "
                             f"got {us.shape}")
    ctrl = (TrackingController.for_robot(robot, xs[0], dt=dt) if controller is None else controller).checked(nq)
    if friction is None:
        fr = Friction.default(robot)
    elif isinstance(friction, Friction):
        fr = friction
    else:
        fr = Friction.default(robot, fraction=positive(friction, "friction", allow_zero=True))
    fr = fr.checked(nq)
    sigma_q, sigma_v = _noise(noise)
    v_init = np.zeros(nq) if v0 is None else vector(v0, nq, "v0")

    # Reference at the simulation times.
    T_total = N * dt_plan + extra_time
    K = max(1, int(math.ceil(T_total / dt - 1e-9)))
    t = dt * np.arange(K + 1)
    s = t / dt_plan
    idx = np.minimum(np.floor(s + 1e-9).astype(int), N - 1)     # a node rounded down counts as the node
    w = np.clip(s - idx, 0.0, 1.0)[:, None]
    q_ref = xs[idx] + w * (xs[idx + 1] - xs[idx])
    v_ref = us[idx].copy()
    after = s + 1e-9 >= N
    q_ref[after] = xs[N]
    v_ref[after] = 0.0

    # The plant model is a copy: the linearly implicit damping is added to its armature (see below).
    model = robot.model
    ctrl_data = model.createData()
    plant = pin.Model(model)
    plant_data = plant.createData()
    armature0 = np.array(plant.armature, dtype=float).copy()
    to_pin = _PinMap(robot)
    effort = _effort(robot, missing=np.inf)
    kp, kd, gamma, use_g = ctrl.kp, ctrl.kd, ctrl.gamma, ctrl.gravity
    D, tc, v_eps = fr.damping, fr.coulomb, fr.v_eps
    coulomb = bool(np.any(tc > 0))
    tc_eps = tc / v_eps
    # (M + dt D_k) dv = dt (tau0 - h): ABA with armature + dt D_k returns dv / dt, no matrix solve.
    plant.armature = armature0 + dt * D
    if _aba_uses_armature(plant, plant_data, to_pin(xs[0])):
        def implicit_dv(qp, v, tau0, Dk):
            if Dk is not None:
                plant.armature = armature0 + dt * Dk
            return dt * pin.aba(plant, plant_data, qp, v, tau0)
    else:                                     # an ABA that ignores the armature: solve explicitly
        def implicit_dv(qp, v, tau0, Dk):
            Dk = D if Dk is None else Dk
            Minv = pin.computeMinverse(model, ctrl_data, qp)
            a = pin.aba(model, ctrl_data, qp, v, tau0)
            return np.linalg.solve(np.eye(nq) + dt * (Minv * Dk), dt * a)
    rng = np.random.default_rng(seed) if (sigma_q > 0 or sigma_v > 0) else None

    Q = np.empty((K + 1, nq))
    V = np.empty((K + 1, nq))
    TAU = np.empty((K, nq))
    TAU_CMD = np.empty((K, nq))
    q = xs[0].copy()
    v = v_init
    Q[0], V[0] = q, v
    integral = np.zeros(nq)
    e_prev = None
    lo, hi = -effort, effort
    kd_cap = np.inf if ctrl.kappa_d is None else ctrl.kappa_d / dt
    kp_cap = np.inf if ctrl.kappa_p is None else ctrl.kappa_p / dt**2
    capped = ctrl.kappa_d is not None or ctrl.kappa_p is not None
    friction_tol = 1e-3 * tc + 1e-9
    newton_steps = newton_iterations = 0

    start = time.perf_counter()
    for k in range(K):
        # controller, on the measured state
        if rng is None:
            qm, vm = q, v
        else:
            qm = q + sigma_q * rng.standard_normal(nq) if sigma_q > 0 else q
            vm = v + sigma_v * rng.standard_normal(nq) if sigma_v > 0 else v
        e = q_ref[k] - qm
        if e_prev is None:
            e_prev = e                        # edot_0 = 0
        integral += e * dt                    # I_k includes the current step
        e_dot = (e - e_prev) / dt
        e_prev = e
        qp = to_pin(q)
        qpm = qp if rng is None else to_pin(qm)
        if capped:                            # the caps on the current apparent inertia
            minv = pin.computeMinverse(model, ctrl_data, qpm).diagonal()
            kp_k = np.minimum(kp, kp_cap / minv)
            kd_k = np.minimum(kd, kd_cap / minv)
        else:
            kp_k, kd_k = kp, kd
        tau_cmd = kp_k * e + kd_k * (v_ref[k] - vm) + gamma * (e * (e * e + e_dot * e_dot + integral * integral))
        if use_g:
            tau_cmd += pin.computeGeneralizedGravity(model, ctrl_data, qpm)
        TAU_CMD[k] = tau_cmd
        tau_m = np.minimum(np.maximum(tau_cmd, lo), hi)

        # plant: semi-implicit Euler, damping and friction implicit (see the module docstring)
        if coulomb:
            th = np.tanh(v / v_eps)
            f0 = tc * th
            slope = tc_eps * (1.0 - th * th)              # tangent of the friction at v_k
            Dk = D + slope
            base = tau_m - D * v - f0
            dv = implicit_dv(qp, v, base, Dk)
            miss = np.abs(f0 + slope * dv - tc * np.tanh((v + dv) / v_eps))
            if (miss <= friction_tol).all():
                TAU[k] = base - Dk * dv
            else:                                         # v crosses the tanh within the step
                dv, TAU[k], n = _implicit_friction_step(model, ctrl_data, qp, v, dv, tau_m, D, tc, v_eps, dt)
                newton_steps += 1
                newton_iterations += n
        else:
            dv = implicit_dv(qp, v, tau_m - D * v, None)
            TAU[k] = tau_m - D * (v + dv)
        v = v + dv
        q = q + dt * v
        Q[k + 1], V[k + 1] = q, v
    wall = time.perf_counter() - start
    if not np.all(np.isfinite(Q)) or not np.all(np.isfinite(V)):
        k = int(np.argmax(~np.isfinite(V).all(axis=1) | ~np.isfinite(Q).all(axis=1)))
        raise FloatingPointError(f"simulation diverged (non-finite state at t = {t[k]:.4g} s)")
    TAU_M = np.minimum(np.maximum(TAU_CMD, lo), hi)
    SAT = np.any(TAU_M != TAU_CMD, axis=1)

    fid = robot.frame_id(None)
    EE = np.empty((K + 1, 3))
    for k, qp in enumerate(to_pin.rows(Q)):
        pin.forwardKinematics(model, ctrl_data, qp)
        EE[k] = pin.updateFramePlacement(model, ctrl_data, fid).translation
    return Execution(t=t, q=Q, v=V, q_plan=q_ref, v_plan=v_ref, tau=TAU, tau_motor=TAU_M, ee=EE,
                     saturated_steps=SAT, effort_limit=effort, dt=dt, controller=ctrl, friction=fr,
                     wall_time=wall, info={"K": K, "N": N, "dt_plan": dt_plan, "extra_time": extra_time,
                           "newton_steps": newton_steps, "newton_iterations": newton_iterations})


# -- helpers --------------------------------------------------------------------------------------------

def _aba_uses_armature(model, data, qp) -> bool:
    """Whether pin.aba adds model.armature to the diagonal of M (it does in the Pinocchio versions
    tested); checked once per run against crba, which always does."""
    if not np.any(np.asarray(model.armature) != 0):
        return True
    v = np.zeros(model.nv)
    tau = np.linspace(-1.0, 1.0, model.nv)
    a = pin.aba(model, data, qp, v, tau)
    M = pin.crba(model, data, qp)
    M = np.triu(M) + np.triu(M, 1).T
    g = pin.computeGeneralizedGravity(model, data, qp)
    return bool(np.allclose(M @ a, tau - g, rtol=1e-8, atol=1e-10))


def _apparent_inertia(model, data, qp) -> np.ndarray:
    """1 / diag(M(q)^-1): per joint, the inertia it feels when the other joints move freely."""
    return 1.0 / np.diag(pin.computeMinverse(model, data, qp)).copy()


def _log_cosh(x: np.ndarray) -> np.ndarray:
    ax = np.abs(x)
    return ax + np.log1p(np.exp(-2.0 * ax)) - np.log(2.0)


def _implicit_friction_step(model, data, qp, v, dv, tau_m, D, tc, v_eps, dt, tol=_NEWTON_TOL):
    """Fully implicit damping and friction for one step: solve for dv = v_{k+1} - v_k

        (M + dt D) dv + dt tc tanh((v + dv) / v_eps) = dt (tau_m - h(q, v) - D v)

    It is the stationarity condition of the strictly convex
    Phi(dv) = 1/2 dv' (M + dt D) dv + dt sum tc v_eps log cosh((v + dv) / v_eps) - dt dv' (tau_m - h - D v),
    minimised by Newton's method from the linearised step dv: a full step when it reduces the residual,
    else Armijo backtracking on Phi (so it converges from anywhere), to a torque residual <= tol (N m)
    per joint. Returns dv, the applied torque
    tau_m - D (v + dv) - tc tanh((v + dv) / v_eps) and the number of iterations.
    """
    M = pin.crba(model, data, qp)
    M = np.triu(M) + np.triu(M, 1).T
    Mt = M + np.diag(dt * D)
    rhs = dt * (tau_m - pin.nonLinearEffects(model, data, qp, v) - D * v)
    tc_e = tc * v_eps

    def phi(x):
        return 0.5 * x @ Mt @ x + dt * tc_e @ _log_cosh((v + x) / v_eps) - rhs @ x

    def grad(x):
        return Mt @ x + dt * tc * np.tanh((v + x) / v_eps) - rhs

    n, g = 0, grad(dv)
    for n in range(1, _NEWTON_MAX + 1):
        if np.all(np.abs(g) <= dt * tol):
            break
        th = np.tanh((v + dv) / v_eps)
        step = -np.linalg.solve(Mt + np.diag(dt * (tc / v_eps) * (1.0 - th * th)), g)
        trial = dv + step
        g_trial = grad(trial)
        if np.max(np.abs(g_trial)) >= np.max(np.abs(g)):     # no residual decrease: Armijo on Phi
            slope, f_now, alpha = g @ step, phi(dv), 1.0
            while alpha > 1e-8 and phi(dv + alpha * step) > f_now + 1e-4 * alpha * slope:
                alpha *= 0.5
            trial = dv + alpha * step
            g_trial = grad(trial)
        dv, g = trial, g_trial
    tau = tau_m - D * (v + dv) - tc * np.tanh((v + dv) / v_eps)
    return dv, tau, n


class _PinMap:
    """robot.to_pinocchio without the per-call Python loop (continuous joints stored as cos, sin)."""

    def __init__(self, robot):
        model = robot.model
        lin_j, lin_q, cont_j, cos_q = [], [], [], []
        for j in range(1, model.njoints):
            jm = model.joints[j]
            (cont_j if jm.nq == 2 else lin_j).append(j - 1)
            (cos_q if jm.nq == 2 else lin_q).append(jm.idx_q)
        self.nq_pin = model.nq
        self.lin_j, self.lin_q = np.array(lin_j, dtype=int), np.array(lin_q, dtype=int)
        self.cont_j, self.cos_q = np.array(cont_j, dtype=int), np.array(cos_q, dtype=int)
        self.sin_q = self.cos_q + 1
        self.identity = not cont_j and lin_q == list(range(model.nq))

    def __call__(self, q: np.ndarray) -> np.ndarray:
        if self.identity:
            return q
        out = np.empty(self.nq_pin)
        out[self.lin_q] = q[self.lin_j]
        c = q[self.cont_j]
        out[self.cos_q] = np.cos(c)
        out[self.sin_q] = np.sin(c)
        return out

    def rows(self, Q: np.ndarray) -> np.ndarray:
        if self.identity:
            return Q
        out = np.empty((Q.shape[0], self.nq_pin))
        out[:, self.lin_q] = Q[:, self.lin_j]
        c = Q[:, self.cont_j]
        out[:, self.cos_q] = np.cos(c)
        out[:, self.sin_q] = np.sin(c)
        return out


def _effort(robot, missing: float) -> np.ndarray:
    effort = np.asarray(robot.effort_limit, dtype=float).copy()
    bad = ~np.isfinite(effort) | (effort <= 0)
    effort[bad] = missing
    return effort


def _damping(robot) -> np.ndarray:
    return np.nan_to_num(np.asarray(robot.damping, dtype=float), nan=0.0).clip(min=0.0)


def _noise(noise) -> tuple[float, float]:
    arr = np.atleast_1d(np.asarray(noise, dtype=float))
    if arr.shape not in ((1,), (2,)) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"noise must be sigma_q >= 0 or a pair (sigma_q, sigma_v), got {noise!r}")
    return float(arr[0]), float(arr[1]) if arr.size == 2 else 0.0


def _matrix(value, ncol: int, name: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array of shape (rows, {ncol}), "
                         f"got {type(value).__name__}") from None
    if arr.ndim != 2 or arr.shape[1] != ncol:
        raise ValueError(f"{name} must have shape (rows, {ncol}), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        i, j = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name} has a non-finite entry at row {i}, column {j}: {arr[i, j]!r}")
    return arr


def _bound(value, size: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape != (size,) or np.any(np.isnan(arr)):
        raise ValueError(f"{name} must be a scalar or shape ({size},) without NaN, got {value!r}")
    return arr
