"""A torque- or acceleration-level plan executed on the arm's forward dynamics with the planner's
own feedback gains.

The planner's last LQ step gives a time-varying policy around its plan (x̄, ū),

    u_i = ū_i + K_i (x_i - x̄_i),        x = (q, v),

held over each plan interval [t_i, t_{i+1}) (a zero-order hold at the plan's dt) and evaluated on
the measured state at t_i. The plant is numeric Pinocchio (``pin.aba`` on ``robot.model``, the
model's armature as it has it), integrated by the semi-implicit step v+ = v + h a, q+ = q + h v+
at ``dt_sim`` (default: the plan's dt, where the ideal plant is the problem's own discretisation
and the policy replays the plan), with optional unmodelled damping and Coulomb friction (the
:class:`~toolkit.simulate.Friction` of :func:`~toolkit.simulate.execute`, implicit, the same step)
and the drives' saturation at the URDF efforts. At the acceleration level the command is an
acceleration, turned into a torque by inverse dynamics (``pin.rnea``) before the saturation.

A finer ``dt_sim`` makes the plant's integration differ from the plan's (the plan's semi-implicit
step at 20 ms against a 1 ms one): that mismatch, the friction and a perturbed start are what the
gains have to correct. A kinematic plan (u = joint velocities) is executed by
:func:`~toolkit.simulate.execute`, with its own tracking controller.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from ..checks import positive, vector
from .execute import Friction, _PinMap, _aba_uses_armature, _effort, _implicit_friction_step, _noise


@dataclass
class PolicyExecution:
    """The executed plan.

    t (K+1,) s and q, v (K+1, nq) at the simulation steps; xs (N+1, nx) the plant's state at the
    plan's nodes t_i = i dt; us (N, nu) the controls applied over each interval (the saturated torque;
    at the acceleration level the acceleration that torque gives at t_i); tau (N, nq) the drive torques;
    xs_plan, us_plan the plan; saturated (N,) whether a torque sat at an effort; info: K (simulation
    steps), N, dt_plan, dt_sim, newton_steps (friction steps that needed the nonlinear solve), open_loop.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    xs: np.ndarray
    us: np.ndarray
    tau: np.ndarray
    xs_plan: np.ndarray
    us_plan: np.ndarray
    saturated: np.ndarray
    effort_limit: np.ndarray
    wall_time: float = 0.0
    info: dict = field(default_factory=dict)

    @property
    def state_error(self) -> np.ndarray:
        """x_i - x̄_i at the plan's nodes, (N+1, nx)."""
        return self.xs - self.xs_plan

    @property
    def max_position_error(self) -> float:
        """max over nodes and joints of |q_i - q̄_i|, rad."""
        nq = self.q.shape[1]
        return float(np.max(np.abs(self.state_error[:, :nq])))

    @property
    def max_velocity_error(self) -> float:
        """max over nodes and joints of |v_i - v̄_i|, rad/s."""
        nq = self.q.shape[1]
        return float(np.max(np.abs(self.state_error[:, nq:2 * nq])))

    @property
    def effort_ratio(self) -> float:
        """max over the commands of |tau| / effort (1 = at the limit)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return float(np.nanmax(np.abs(self.tau) / self.effort_limit))

    def window_violation(self, lower, upper) -> float:
        """Largest violation of lower <= q <= upper over every simulation step, rad (0 = none)."""
        with np.errstate(invalid="ignore"):
            viol = np.maximum(np.asarray(lower, float) - self.q, self.q - np.asarray(upper, float))
        return float(max(0.0, np.max(np.nan_to_num(viol, nan=0.0, neginf=0.0))))


def execute_policy(problem, xs_plan, us_plan, gains=None, *, dt_sim: float | None = None,
                   friction: Friction | None = None, x0=None, saturate: bool = True, noise=0.0,
                   seed=None) -> PolicyExecution:
    """Execute the plan (xs_plan (N+1, nx), us_plan (N, nu)) of a torque- or acceleration-level
    ``problem`` with the policy u_i = ū_i + K_i (x_i - x̄_i) (module docstring).

    gains: K (N, nu, nx), e.g. ``result.gains`` of the planner; None = open loop (K = 0).
    dt_sim: the plant's step, s; a whole fraction of problem.dt (default problem.dt).
    friction: unmodelled damping and Coulomb friction of the plant (None: none, the ideal plant).
    x0: the plant's start (default the plan's x̄_0, i.e. problem.x0). saturate: clip the drive
    torques at the URDF efforts. noise: standard deviation of Gaussian noise on the measured q (rad)
    or a pair (sigma_q, sigma_v); seed: its generator's seed.
    """
    if problem.dynamics_kind not in ("torque", "acceleration"):
        raise ValueError(f"execute_policy runs torque- and acceleration-level plans; a {problem.dynamics_kind} "
                         f"plan is executed by toolkit.simulate.execute")
    robot, nq, nx, nu, N = problem.robot, problem.nq, problem.nx, problem.nu, problem.N
    xs_plan = np.asarray(xs_plan, float)
    us_plan = np.asarray(us_plan, float)
    if xs_plan.shape != (N + 1, nx) or us_plan.shape != (N, nu):
        raise ValueError(f"the plan must be xs ({N + 1}, {nx}) and us ({N}, {nu}), got {xs_plan.shape}, {us_plan.shape}")
    K = np.zeros((N, nu, nx)) if gains is None else np.asarray(gains, float)
    if K.shape != (N, nu, nx):
        raise ValueError(f"gains must have shape ({N}, {nu}, {nx}), got {K.shape}")
    for name, arr in (("xs_plan", xs_plan), ("us_plan", us_plan), ("gains", K)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} has non-finite entries")
    dt_plan = problem.dt
    h = dt_plan if dt_sim is None else positive(dt_sim, "dt_sim")
    sub = int(round(dt_plan / h))
    if sub < 1 or abs(sub * h - dt_plan) > 1e-9 * dt_plan:
        raise ValueError(f"dt_sim = {h:g} s must divide the plan's dt = {dt_plan:g} s")
    fr = (Friction.none(robot) if friction is None else friction).checked(nq)
    sigma_q, sigma_v = _noise(noise)
    rng = np.random.default_rng(seed) if (sigma_q > 0 or sigma_v > 0) else None
    x = xs_plan[0].copy() if x0 is None else vector(x0, nx, "x0")
    effort = _effort(robot, missing=np.inf)

    model = robot.model
    data = model.createData()
    plant = pin.Model(model)
    plant_data = plant.createData()
    armature0 = np.array(plant.armature, dtype=float).copy()
    to_pin = _PinMap(robot)
    D, tc, v_eps = fr.damping, fr.coulomb, fr.v_eps
    coulomb = bool(np.any(tc > 0))
    implicit = bool(np.any(D > 0)) or coulomb
    if implicit and not _aba_uses_armature(plant, plant_data, to_pin(x[:nq])):
        raise ValueError("this Pinocchio's ABA ignores the armature: the implicit damping step needs it")
    friction_tol = 1e-3 * tc + 1e-9

    steps = N * sub
    Q, V = np.empty((steps + 1, nq)), np.empty((steps + 1, nq))
    XS, US, TAU = np.empty((N + 1, nx)), np.empty((N, nu)), np.empty((N, nq))
    q, v = x[:nq].copy(), x[nq:2 * nq].copy()
    Q[0], V[0] = q, v
    newton_steps = 0
    start = time.perf_counter()
    for i in range(N):
        XS[i] = np.r_[q, v]
        xm = XS[i].copy()
        if rng is not None:
            xm[:nq] += sigma_q * rng.standard_normal(nq) if sigma_q > 0 else 0.0
            xm[nq:] += sigma_v * rng.standard_normal(nq) if sigma_v > 0 else 0.0
        u = us_plan[i] + K[i] @ (xm - xs_plan[i])
        qp = to_pin(q)
        torque = problem.dynamics_kind == "torque"
        tau = u if torque else pin.rnea(model, data, qp, v, u)
        tau = np.clip(tau, -effort, effort) if saturate else np.asarray(tau, float)
        # at the acceleration level: the acceleration the (saturated) drive gives at t_i
        US[i], TAU[i] = (tau if torque else pin.aba(model, data, qp, v, tau)), tau
        for s in range(sub):
            k = i * sub + s
            qp = to_pin(q)
            if not implicit:
                dv = h * pin.aba(plant, plant_data, qp, v, tau)
            elif coulomb:
                th = np.tanh(v / v_eps)
                f0, slope = tc * th, (tc / v_eps) * (1.0 - th * th)
                Dk = D + slope
                plant.armature = armature0 + h * Dk
                dv = h * pin.aba(plant, plant_data, qp, v, tau - D * v - f0)
                if not (np.abs(f0 + slope * dv - tc * np.tanh((v + dv) / v_eps)) <= friction_tol).all():
                    dv, _, _ = _implicit_friction_step(model, data, qp, v, dv, tau, D, tc, v_eps, h)
                    newton_steps += 1
            else:
                plant.armature = armature0 + h * D
                dv = h * pin.aba(plant, plant_data, qp, v, tau - D * v)
            v = v + dv
            q = q + h * v
            Q[k + 1], V[k + 1] = q, v
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise FloatingPointError(f"simulation diverged (non-finite state at t = {(i + 1) * dt_plan:.4g} s)")
    XS[N] = np.r_[q, v]
    wall = time.perf_counter() - start
    saturated = np.any(np.abs(TAU) >= effort * (1 - 1e-12), axis=1) if saturate else np.zeros(N, bool)
    return PolicyExecution(t=h * np.arange(steps + 1), q=Q, v=V, xs=XS, us=US, tau=TAU, xs_plan=xs_plan,
                           us_plan=us_plan, saturated=saturated, effort_limit=effort, wall_time=wall,
                           info={"K": steps, "N": N, "dt_plan": dt_plan, "dt_sim": h, "newton_steps": newton_steps,
                                 "open_loop": gains is None})
