"""The optimal control problem of the paper (eq. 1-4), stated once for every solver.

    minimise   J = phi(x_N) + sum_{i<N} l_i(x_i, u_i)
    subject to x_0 = q0,  x_{i+1} = x_i + dt u_i,  rho_c(x_i) >= 0 (i = 1..N),  |u_i| <= u_max

x are joint positions, u joint velocities. The cost is design reference §5, written as
Gauss-Newton residuals (l = 1/2 ||r||^2) so that every solver reads the same expressions:

    r_i = sqrt(dt) [ sqrt(w_x(t_i)) (x_i - x_ref_i); sqrt(w_p(t_i)) (p(x_i) - p_goal);
                     sqrt(w_du) (u_i - u_ref_i);     sqrt(w_u) u_i ]
    r_N = [ sqrt(w_T) (p(x_N) - p_goal); sqrt(w_q) (x_N - q_goal) ]
    w_x(t) = w_x0 (1 - t/T) + w_xmin,   w_p(t) = w_p0 (t/T)^4     (as data: stage_weights())

The inequalities are clearances rho(x) >= 0 (h = -rho <= 0 in the paper's notation): lower and
upper rows of every joint window (the model's limits, tightened by ``joint_limits``), and one row
per (link sphere, obstacle) pair. The parts are CasADi Functions with the runtime data (goal,
windows, obstacles, reference) as inputs, so the generated C solver can change them.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .. import checks
from ..checks import array
from .geometry import LinkSphere, Sphere, default_link_spheres


@dataclass(frozen=True)
class Weights:
    """Cost weights of design §5 (defaults tuned in the design prototype)."""

    w_x0: float = 1.0     # tracking of the reference path, early
    w_xmin: float = 1e-2  # tracking floor, late
    w_p0: float = 100.0   # running end-effector goal pull (ramped as (t/T)^4)
    w_du: float = 1e-2    # deviation of the velocity from the reference velocity
    w_u: float = 0.1      # velocity effort
    w_T: float = 1e4      # terminal end-effector goal
    w_q: float = 1e-2     # terminal joint goal (resolves the redundancy)


class Problem:
    """A reaching problem for ``robot``: end-effector ``goal`` (world, m) within horizon ``T`` (s).

    Keyword overrides of the cost weights: any field of :class:`Weights` (e.g. ``w_T=1e3``).
    ``joint_limits``: {joint name: (lower, upper)} windows that tighten the model's limits.
    ``obstacles``: world spheres kept away from ``link_spheres`` (default: along the arm's links).
    ``x_ref``/``u_ref``: the reference path tracked by the cost (default: constant at q0).
    ``q_goal``: the joint goal of the terminal cost (default: IK of the goal from q0).
    """

    def __init__(self, robot, goal, T: float, dt: float, q0=None, joint_limits=None, obstacles=(),
                 link_spheres=None, velocity_limits: bool = True, x_ref=None, u_ref=None, q_goal=None,
                 allow_infeasible_start: bool = False, **weights):
        self.robot = robot
        self.nq = robot.nq
        self.goal = array(goal, (3,), "goal")
        self.T, self.dt, self.N = _horizon(T, dt)
        self.q0 = robot.home.copy() if q0 is None else array(q0, (self.nq,), "q0")
        unknown = set(weights) - {f.name for f in dataclasses.fields(Weights)}
        if unknown:
            raise TypeError(f"unknown keyword(s) {', '.join(sorted(unknown))}; cost weights are "
                            f"{', '.join(f.name for f in dataclasses.fields(Weights))}")
        for k, v in weights.items():
            if not (math.isfinite(float(v)) and float(v) >= 0):
                raise ValueError(f"weight {k} must be a finite number >= 0, got {v}")
        self.weights = Weights(**{k: float(v) for k, v in weights.items()})
        self.joint_limits = dict(joint_limits or {})
        self.lower, self.upper = self._windows(self.joint_limits)
        self.obstacles = [o if isinstance(o, Sphere) else Sphere(**o) for o in obstacles]
        if link_spheres is None:
            link_spheres = default_link_spheres(robot) if self.obstacles else []
        self.link_spheres = [s if isinstance(s, LinkSphere) else LinkSphere(**s) for s in link_spheres]
        for s in self.link_spheres:
            robot.frame_id(s.frame)  # unknown frame -> clear error
        self.velocity_limit = robot.velocity_limit.copy() if velocity_limits else np.full(self.nq, np.inf)
        self.allow_infeasible_start = allow_infeasible_start
        self._build_functions()
        self._check_start()
        if q_goal is None:
            self.q_goal, self.joint_goal_info = self.joint_goal()
        else:
            self.q_goal, self.joint_goal_info = array(q_goal, (self.nq,), "q_goal"), {"source": "given"}
        self.x_ref = np.tile(self.q0, (self.N + 1, 1)) if x_ref is None else array(x_ref, (self.N + 1, self.nq), "x_ref")
        self.u_ref = np.zeros((self.N, self.nq)) if u_ref is None else array(u_ref, (self.N, self.nq), "u_ref")

    # -- construction helpers ------------------------------------------------------------------
    def _windows(self, joint_limits):
        lower, upper = self.robot.lower.copy(), self.robot.upper.copy()
        for name, window in joint_limits.items():
            if name not in self.robot.joint_names:
                raise ValueError(f"unknown joint {name!r} in joint_limits; planned joints are: "
                                 f"{', '.join(self.robot.joint_names)}")
            try:
                lo, hi = (float(w) for w in window)
            except (TypeError, ValueError):
                raise ValueError(f"joint_limits[{name!r}] must be a pair (lower, upper), got {window!r}") from None
            if math.isnan(lo) or math.isnan(hi):
                raise ValueError(f"joint_limits[{name!r}] = ({lo}, {hi}) contains NaN")
            if lo >= hi:
                raise ValueError(f"joint_limits[{name!r}] = ({lo}, {hi}) is inverted or empty: lower must be < upper")
            k = self.robot.joint_names.index(name)
            new_lo, new_hi = max(lo, lower[k]), min(hi, upper[k])
            if new_lo >= new_hi:
                raise ValueError(f"joint_limits[{name!r}] = ({lo}, {hi}) does not intersect the model's limits "
                                 f"[{lower[k]:g}, {upper[k]:g}]: the window is empty")
            lower[k], upper[k] = new_lo, new_hi
        return lower, upper

    def joint_goal(self) -> tuple[np.ndarray, dict]:
        """The joint goal of the terminal cost and of the initial paths, and how it was found.

        IK of the goal from q0 (:func:`toolkit.planner.ik.solve_ik`) inside the joint windows, the
        model's limits and the travel of the horizon (|q_j - q0_j| <= vmax_j T), clear of the
        obstacles (seeded restarts until a clear configuration reaches the goal), continuous joints at
        the equivalent angle nearest q0. A goal that no configuration inside the model's limits
        reaches is refused (ValueError with the miss distance); one that the windows or the travel
        keep out of reach gives the closest configuration inside them, with a warning and
        ``reached=False`` in the report. Report keys: source, reached, error_m, clear (of the
        obstacles), binding (the windows, limits and travel bounds at which q_goal sits).
        """
        from ..planner.ik import solve_ik

        robot, obstacle_rows = self.robot, np.array(self.constraint_kinds) == "obstacle"

        def clear(q):
            return not obstacle_rows.any() or bool(np.all(self.clearances(q)[obstacle_rows] >= 0.0))

        lower = np.minimum(self.lower, self.q0)  # q0 may sit outside with allow_infeasible_start
        upper = np.maximum(self.upper, self.q0)
        # no path of the horizon turns joint j farther than vmax_j T from q0: the joint goal stays
        # within that travel too (a goal 5 s away at the velocity limits, for a 1.4 s horizon, set a
        # terminal term the path could not approach)
        travel = self.velocity_limit * self.T
        windows = lower, upper
        lower, upper = np.maximum(lower, self.q0 - travel), np.minimum(upper, self.q0 + travel)
        ik = solve_ik(robot, self.goal, self.q0, respect_limits=True, lower=lower, upper=upper, strict=False,
                      restarts=8, accept=clear)
        if not ik.converged:
            # reachable at all inside the model's limits? If not, the goal is bad input: this raises,
            # naming the goal and the miss distance
            solve_ik(robot, self.goal, np.clip(self.q0, robot.lower, robot.upper), respect_limits=True, restarts=8)
        at = np.abs(ik.q - lower) < 1e-9, np.abs(ik.q - upper) < 1e-9

        def why(side, k, name):
            if (lower, upper)[side][k] != windows[side][k]:
                return " (travel in the horizon at the velocity limit)"
            return " (window)" if name in self.joint_limits else " (model limit)"

        binding = [f"{name}{'>=' if side == 0 else '<='}{(lower if side == 0 else upper)[k]:.6g}"
                   + why(side, k, name) for side in (0, 1) for k, name in enumerate(robot.joint_names) if at[side][k]]
        info = {"source": "ik", "reached": bool(ik.converged), "error_m": float(ik.error), "clear": ik.accepted,
                "binding": binding}
        if not ik.converged:
            warnings.warn(f"the goal cannot be reached within the joint windows and the travel of the horizon: "
                          f"the closest configuration inside them leaves the end effector {ik.error:.4g} m away "
                          f"(at {', '.join(binding) or 'no bound'}); planning toward it", stacklevel=3)
        elif not ik.accepted:
            warnings.warn("no configuration found that reaches the goal clear of the obstacles; the joint goal "
                          "touches an obstacle", stacklevel=3)
        return ik.q, info

    def _check_start(self):
        robot, q0 = self.robot, self.q0
        outside = [(n, q0[k], robot.lower[k], robot.upper[k]) for k, n in enumerate(robot.joint_names)
                   if not robot.lower[k] <= q0[k] <= robot.upper[k]]
        if outside:
            n, v, lo, hi = outside[0]
            raise ValueError(f"q0 is outside the joint limits: {n} = {v:g} not in [{lo:g}, {hi:g}]")
        if self.allow_infeasible_start:
            return
        rho = self.clearances(q0)
        bad = np.flatnonzero(rho < 0)
        if bad.size:
            k = bad[np.argmin(rho[bad])]
            where = ("is inside an obstacle" if self.constraint_kinds[k] == "obstacle" else "is outside a joint window")
            unit = "rad" if self.constraint_kinds[k] == "joint" else "m"
            raise ValueError(f"q0 {where}: constraint {self.constraint_names[k]} is violated by {-rho[k]:.4g} {unit}; "
                             "pass allow_infeasible_start=True to let the solver report it instead")

    # -- symbolic parts -------------------------------------------------------------------------------
    def _build_functions(self):
        nq, robot = self.nq, self.robot
        x, u = ca.SX.sym("x", nq), ca.SX.sym("u", nq)
        x_ref, u_ref = ca.SX.sym("x_ref", nq), ca.SX.sym("u_ref", nq)
        goal, q_goal = ca.SX.sym("goal", 3), ca.SX.sym("q_goal", nq)
        w = self.weights
        p = robot.fk()(x)[0]

        self.dynamics = ca.Function("dynamics", [x, u], [x + self.dt * u], ["x", "u"], ["x_next"])

        # the time-varying weights enter as data, sqrt_w = (sqrt w_x(t_i), sqrt w_p(t_i)) per stage
        # (stage_weights()): no sqrt in the graph, whose derivative at w_p(0) = 0 would be infinite
        sqrt_w = ca.SX.sym("sqrt_w", 2)
        r = math.sqrt(self.dt) * ca.vertcat(sqrt_w[0] * (x - x_ref), sqrt_w[1] * (p - goal),
                                            math.sqrt(w.w_du) * (u - u_ref), math.sqrt(w.w_u) * u)
        ins, names = [x, u, x_ref, u_ref, sqrt_w, goal], ["x", "u", "x_ref", "u_ref", "sqrt_w", "goal"]
        self.stage_residual = ca.Function("stage_residual", ins, [r], names, ["r"])
        self.stage_cost = ca.Function("stage_cost", ins, [0.5 * ca.sumsqr(r)], names, ["l"])
        rN = ca.vertcat(math.sqrt(w.w_T) * (p - goal), math.sqrt(w.w_q) * (x - q_goal))
        self.terminal_residual = ca.Function("terminal_residual", [x, goal, q_goal], [rN],
                                             ["x", "goal", "q_goal"], ["r"])
        self.terminal_cost = ca.Function("terminal_cost", [x, goal, q_goal], [0.5 * ca.sumsqr(rN)],
                                         ["x", "goal", "q_goal"], ["phi"])

        # clearance rows: rho >= 0 is safe. Joint windows first (priority level 1), then obstacles.
        lower, upper = ca.SX.sym("lower", nq), ca.SX.sym("upper", nq)
        n_obs = len(self.obstacles)
        obstacles = ca.SX.sym("obstacles", 4, n_obs)  # columns (cx, cy, cz, r)
        rows, names, kinds, joints = [], [], [], []  # joints: the joint of a window row, -1 otherwise
        for k, name in enumerate(robot.joint_names):
            if np.isfinite(self.lower[k]):
                rows.append(x[k] - lower[k]); names.append(f"{name}>=lower"); kinds.append("joint"); joints.append(k)
            if np.isfinite(self.upper[k]):
                rows.append(upper[k] - x[k]); names.append(f"{name}<=upper"); kinds.append("joint"); joints.append(k)
        for a, sphere in enumerate(self.link_spheres):
            pf, R = robot.fk(sphere.frame)(x)
            centre = pf + R @ ca.DM(sphere.offset)
            for b in range(n_obs):
                d = centre - obstacles[:3, b]
                rows.append(ca.sqrt(ca.sumsqr(d)) - sphere.radius - obstacles[3, b])
                names.append(f"sphere{a}@{sphere.frame}~obstacle{b}"); kinds.append("obstacle"); joints.append(-1)
        rho = ca.vertcat(*rows) if rows else ca.SX(0, 1)
        self.constraint_names, self.constraint_kinds, self.constraint_joints = names, kinds, joints
        self.nc = len(names)
        ins, in_names = [x, lower, upper, ca.vec(obstacles)], ["x", "lower", "upper", "obstacles"]
        self.clearance = ca.Function("clearance", ins, [rho], in_names, ["rho"])
        self.clearance_jacobian = ca.Function("clearance_jacobian", ins, [ca.jacobian(rho, x)], in_names, ["drho_dx"])

    # -- runtime data and numeric helpers --------------------------------------------------------------
    @property
    def obstacle_data(self) -> np.ndarray:
        """Obstacles as the flat (4 * n_obs) vector the clearance functions take."""
        return np.concatenate([np.r_[o.center, o.radius] for o in self.obstacles]) if self.obstacles else np.zeros(0)

    @property
    def times(self) -> np.ndarray:
        return self.dt * np.arange(self.N + 1)

    def stage_weights(self) -> np.ndarray:
        """(N, 2) sqrt of the time-varying weights (w_x(t_i), w_p(t_i)), design §5.

        t_i / T = i / N, computed as that ratio of integers, so that a coarser grid's weights are
        exactly this grid's at the coarse knots (Problem.coarsened, the exported coarse start)."""
        t, w = np.arange(self.N) / self.N, self.weights
        return np.sqrt(np.column_stack([w.w_x0 * (1 - t) + w.w_xmin, w.w_p0 * t ** 4]))

    def clearances(self, xs) -> np.ndarray:
        """rho at one state (nq,) -> (nc,), or at many (K, nq) -> (K, nc)."""
        xs = np.asarray(xs, dtype=float)
        single = xs.ndim == 1
        X = xs.reshape(-1, self.nq)
        rho = np.array(self.clearance.map(X.shape[0])(X.T, self.lower, self.upper, self.obstacle_data)).T
        return rho[0] if single else rho

    def cost(self, xs, us) -> float:
        xs, us = np.asarray(xs), np.asarray(us)
        stage = self.stage_cost.map(self.N)(xs[:-1].T, us.T, self.x_ref[:-1].T, self.u_ref.T,
                                            self.stage_weights().T, self.goal)
        return float(np.sum(np.array(stage)) + float(self.terminal_cost(xs[-1], self.goal, self.q_goal)))

    def max_violation(self, xs, us) -> float:
        """Largest violation over stages 1..N: clearances (rad or m), velocity limits (rad/s), dynamics."""
        xs, us = np.asarray(xs), np.asarray(us)
        worst = 0.0
        if self.nc:
            worst = max(worst, float(np.max(-self.clearances(xs[1:]), initial=0.0)))
        worst = max(worst, float(np.max(np.abs(us) - self.velocity_limit, initial=0.0)))
        worst = max(worst, float(np.max(np.abs(xs[1:] - xs[:-1] - self.dt * us), initial=0.0)))
        worst = max(worst, float(np.max(np.abs(xs[0] - self.q0))))
        return worst

    def ee_positions(self, xs) -> np.ndarray:
        xs = np.asarray(xs)
        return np.array(self.robot.fk().map(xs.shape[0])(xs.T)[0]).T

    def ee_error(self, xs) -> float:
        return float(np.linalg.norm(self.ee_positions(np.asarray(xs)[-1:])[0] - self.goal))

    def with_reference(self, x_ref, u_ref) -> "Problem":
        """A copy tracking another reference path (e.g. the planner's initial path)."""
        other = object.__new__(Problem)
        other.__dict__.update(self.__dict__)
        other.x_ref = array(x_ref, (self.N + 1, self.nq), "x_ref")
        other.u_ref = array(u_ref, (self.N, self.nq), "u_ref")
        return other

    def coarsened(self, factor: int) -> "Problem":
        """The same problem on the grid dt * factor (N / factor stages): same robot, goal, windows,
        obstacles, weights, limits and joint goal; the reference is sampled at the coarse knots
        (positions) and averaged over each block of ``factor`` stages (velocities)."""
        if not checks.is_integer(factor) or factor < 1:
            raise ValueError(f"factor must be a positive integer, got {factor!r}")
        if self.N % factor:
            raise ValueError(f"factor {factor} does not divide the horizon N = {self.N}")
        from ..planner.coarse import restrict

        x_ref, u_ref = restrict(self.x_ref, self.u_ref, factor)
        # dt as T / N of the coarse grid: the same double as a problem stated on that grid (and its
        # compiled C library, keyed by the generated code, dt included, is the same one)
        coarse = Problem(self.robot, self.goal, self.T, self.T / (self.N // factor), q0=self.q0,
                         joint_limits=self.joint_limits,
                         obstacles=self.obstacles, link_spheres=self.link_spheres, q_goal=self.q_goal,
                         x_ref=x_ref, u_ref=u_ref, allow_infeasible_start=self.allow_infeasible_start,
                         **dataclasses.asdict(self.weights))
        coarse.velocity_limit = self.velocity_limit.copy()
        coarse.joint_goal_info = self.joint_goal_info
        return coarse

    def describe(self) -> dict:
        return {"robot": self.robot.name, "goal": self.goal.tolist(), "T": self.T, "dt": self.dt, "N": self.N,
                "nq": self.nq, "joint_limits": {k: list(v) for k, v in self.joint_limits.items()},
                "obstacles": [{"center": o.center.tolist(), "radius": o.radius} for o in self.obstacles],
                "n_constraints_per_stage": self.nc, "weights": dataclasses.asdict(self.weights)}


def _horizon(T, dt):
    T, dt = float(T), float(dt)
    if not math.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    if not math.isfinite(T) or T <= 0:
        raise ValueError(f"T must be a positive number of seconds, got {T}")
    N = round(T / dt)
    if N < 1 or abs(N * dt - T) > 1e-9 * max(1.0, T):
        raise ValueError(f"T = {T} s is not a multiple of dt = {dt} s (T/dt = {T / dt:.6g})")
    return T, dt, N
