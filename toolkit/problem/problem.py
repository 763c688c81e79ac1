"""The optimal control problem, stated once for every solver: a robot, a horizon, a start, and terms.

    minimise   J = sum_terminal 1/2 w ||r(x_N)||^2 + sum_{i<N} sum_running 1/2 dt w(t_i) ||r(x_i, u_i)||^2
    subject to x_0 = q0,  x_{i+1} = x_i + dt u_i,  rho_c(x_i) >= 0 (i = 1..N),  |u_i| <= u_max,
               rho_k(x_i, u_i) >= 0 (i = 0..N-1)

x are joint positions, u joint velocities. The cost is a list of terms (:mod:`.terms`), each a
Gauss-Newton residual with a weight, a stage and optionally a time profile; the inequalities are
clearances rho(x) >= 0 (h = -rho <= 0 in the paper's notation): the lower and upper rows of every
joint window (the model's limits, tightened by ``joint_limits``), one row per (link sphere,
obstacle) pair (:mod:`.shapes`), and the rows of the user's own constraints (lower <= h(x) <= upper);
the user's mixed constraints, lower <= h(x, u) <= upper, give the input rows rho_k(x_i, u_i).

The paper's reaching problem (docs/method.md, 'The problem') is ``Problem(robot, goal=..., T=..., dt=...)``,
built from the same terms:

    running  reference()        weight 1, profile w_x(t) = w_x0 (1 - t/T) + w_xmin
             ee_position(goal)  weight 1, profile w_p(t) = w_p0 (t/T)^4
             control_tracking() w_du,     control() w_u (gravity_compensation(), tau - g(q), at the torque level)
    terminal ee_position(goal)  w_T,      posture() (toward the joint goal q_goal) w_q

The parts are CasADi Functions of the runtime data (the parameters p of the terms: goals,
rotations; the windows; the obstacles' numbers; the reference path; the profiled weights), so one
compiled solver serves every value:

    stage_residual / stage_cost     (x, u, x_ref, u_ref, sqrt_w, p)
    terminal_residual / terminal_cost (x, p, q_goal)
    clearance / clearance_jacobian  (x, lower, upper, obstacles, p)
    input_rows / input_rows_jacobian (x, u, p)

sqrt_w holds sqrt(w profile(t_i)) of the profiled running terms, one column each
(stage_weights()); a term without a profile has sqrt(weight) at the end of p, with the finite bounds
of the user's constraints (statement_numbers()): no number of the statement is a constant of the
graph, so a problem that differs from another in numbers alone reuses its compiled C solver.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .. import checks
from ..checks import array
from . import terms
from .geometry import LinkSphere, default_link_spheres
from .shapes import shape

STAGES = ("running", "terminal")

JOINT_GOAL_RESTARTS = 32
"""Seeded restarts of the joint goal's and the via-points' IK (solve_ik's restarts; the exported package
holds their draws). They run where the IK from q0 does not reach the goal clear of the rows, and the
reaching, clear configuration nearest q0 is kept: with 8, goals in the shelf scene's lower compartment
got joint goals 3.4-4.0 rad from q0 (norm; the upper arm rolled over by 2.2-2.7 rad), where 32
restarts find clear ones 1.9-2.4 rad away (four lower-compartment goals of seed 0), at 0.13 s instead of 0.11 s
per joint goal."""

KEPT_ROWS_MARGIN = 1e-4
"""Where no IK run reaches the goal clear of the rows, the joint goal is the IK run that keeps the rows
(Problem._ik_clear, which the exported package runs too) unless Ipopt's closest clear configuration
has a goal cost lower by more than this relative margin. The IK stops about 2e-7 m short of the
boundary it slides on (its stall test), 2e-6 of the cost at 0.2 m: the margin keeps its configuration
where both find the same face (a goal inside a box), Ipopt's where it is clearly closer (statement
fuzz case 26, seed 0: 55.0 against 67.5)."""


@dataclass(frozen=True)
class Weights:
    """Cost weights of the paper's problem, docs/method.md, 'The problem' (defaults tuned on a prototype)."""

    w_x0: float = 1.0     # tracking of the reference path, early
    w_xmin: float = 1e-2  # tracking floor, late
    w_p0: float = 100.0   # running end-effector goal pull (ramped as (t/T)^4)
    w_du: float = 1e-2    # deviation of the velocity from the reference velocity
    w_u: float = 0.1      # velocity effort
    w_T: float = 1e4      # terminal end-effector goal
    w_q: float = 1e-2     # terminal joint goal (resolves the redundancy)


@dataclass
class CostTerm:
    """A term of the statement: its residual (``spec``), weight, stage and profile."""

    name: str
    spec: terms.TermSpec
    weight: float
    stage: str
    profile: object = None  # None (constant weight), a callable of t/T, an array (N,), ("at", t)

    @property
    def profiled(self) -> bool:
        return self.stage == "running" and self.profile is not None

    def describe(self) -> dict:
        profile = None if self.profile is None else ("at t = %g s" % self.profile[1] if isinstance(self.profile, tuple)
                                                     else "time profile")
        return {"name": self.name, "term": self.spec.name, "weight": self.weight, "stage": self.stage,
                "profile": profile, "params": sorted(self.spec.params)}


@dataclass
class Constraint:
    """lower <= h <= upper, a user's constraint: on the state, h = fn(x, **params) at stages 1..N, or
    on the state and the control (``mixed``), h = fn(x, u, **params) at stages 0..N-1."""

    name: str
    fn: object
    lower: np.ndarray
    upper: np.ndarray
    params: dict
    mixed: bool = False

    def describe(self) -> dict:
        return {"name": self.name, "on": "state and control" if self.mixed else "state", "lower": self.lower.tolist(),
                "upper": self.upper.tolist(), "params": sorted(self.params)}


def _dynamics_sizes(dynamics, nq):
    """(kind, nx, nu) of Problem(dynamics=...)."""
    if isinstance(dynamics, ca.Function):
        if dynamics.n_in() != 2 or dynamics.n_out() != 1 or dynamics.size2_in(0) != 1 or dynamics.size2_in(1) != 1:
            raise ValueError(f"dynamics must be a CasADi Function f(x, u) -> x_next of column vectors, got {dynamics}")
        nx, nu = dynamics.size1_in(0), dynamics.size1_in(1)
        if nx < nq or dynamics.size1_out(0) != nx:
            raise ValueError(f"dynamics: x must start with the {nq} joint positions and x_next have its size, "
                             f"got x of {nx}, x_next of {dynamics.size1_out(0)}")
        return "function", nx, nu
    kinds = {"kinematic": nq, "acceleration": 2 * nq, "torque": 2 * nq}
    if dynamics not in kinds:
        raise ValueError(f"dynamics must be one of {', '.join(kinds)} or a CasADi Function f(x, u), got {dynamics!r}")
    return dynamics, kinds[dynamics], nq


class Problem:
    """A problem for ``robot`` over horizon ``T`` (s) in steps ``dt`` (s), from ``q0`` (default home).

    With ``goal`` (world, m): the paper's reaching problem (module docstring), whose weights are
    keyword overrides (any field of :class:`Weights`, e.g. ``w_T=1e3``). Without: the dynamics and
    the limits only; state the cost with :meth:`add_cost`, constraints with :meth:`add_constraint`
    and obstacles with :meth:`add_obstacle`.
    ``joint_limits``: {joint name: (lower, upper)} windows that tighten the model's limits.
    ``obstacles``: Sphere, Box, Plane, Capsule (world) kept away from ``link_spheres`` (default:
    along the arm's links).
    ``x_ref``/``u_ref``: the reference path (default: constant at q0), read by terms.reference().
    ``q_goal``: the joint goal of the initial paths and of terms.posture() (default: IK of the
    terminal frame goals, solved when first needed).
    ``velocity_limits``: True (the model's), False (none) or per joint (nq,) rad/s (m/s), > 0, inf
    for none: the limits |u| <= v the plans keep (e.g. :func:`toolkit.simulate.drive_velocity_limit`,
    what the drives can follow).
    """

    def __init__(self, robot, goal=None, T=None, dt=None, q0=None, joint_limits=None, obstacles=(),
                 link_spheres=None, velocity_limits=True, x_ref=None, u_ref=None, q_goal=None,
                 allow_infeasible_start: bool = False, dynamics="kinematic", v0=None,
                 effort_limits: bool = True, model_limits: bool = True, **weights):
        self.robot = robot
        self.nq = robot.nq
        if T is None or dt is None:
            raise ValueError(f"Problem needs the horizon T and the step dt (seconds), got T={T!r}, dt={dt!r}")
        self.T, self.dt, self.N = checks.horizon(T, dt)
        self.q0 = robot.home.copy() if q0 is None else array(q0, (self.nq,), "q0")
        self.dynamics_kind, self.nx, self.nu = _dynamics_sizes(dynamics, self.nq)
        # the dynamics' own state; a control-change term appends the previous control (n_memory)
        self.nx_dynamics, self.n_memory = self.nx, 0
        self._dynamics_function = dynamics if self.dynamics_kind == "function" else None
        if self.nx == self.nq:
            if v0 is not None:
                raise ValueError("v0 is the start velocity of a second-order problem (dynamics='acceleration', "
                                 "'torque', or a function of x = (q, v)); a kinematic problem starts at q0")
            self.x0 = self.q0
        else:
            self.v0 = np.zeros(self.nx - self.nq) if v0 is None else array(v0, (self.nx - self.nq,), "v0")
            self.x0 = np.r_[self.q0, self.v0]
        unknown = set(weights) - {f.name for f in dataclasses.fields(Weights)}
        if unknown:
            raise TypeError(f"unknown keyword(s) {', '.join(sorted(unknown))}; cost weights are "
                            f"{', '.join(f.name for f in dataclasses.fields(Weights))}")
        if weights and goal is None:
            raise ValueError(f"the weights {', '.join(sorted(weights))} are those of the paper's reaching problem, "
                             "which needs goal=; state other costs with add_cost")
        self.weights = Weights(**{k: checks.positive(v, f"weight {k}", allow_zero=True) for k, v in weights.items()})
        self.joint_limits = dict(joint_limits or {})
        self.lower, self.upper = checks.joint_windows(robot, self.joint_limits)
        if not model_limits:  # the windows of joint_limits alone (a statement such as Crocoddyl's, which has none)
            free = [robot.joint_names.index(n) for n in robot.joint_names if n not in self.joint_limits]
            self.lower[free], self.upper[free] = -np.inf, np.inf
        self.obstacles = [shape(o) for o in obstacles]
        self._default_link_spheres = link_spheres is None
        self.link_spheres = [] if link_spheres is None else [s if isinstance(s, LinkSphere) else LinkSphere(**s)
                                                              for s in link_spheres]
        if self._default_link_spheres and self.obstacles:
            self.link_spheres = default_link_spheres(robot)
        for s in self.link_spheres:
            robot.frame_id(s.frame)  # unknown frame -> clear error
        self.velocity_limit = _velocity_limits(robot, velocity_limits)
        # |u_i| <= control_limit: rows on the control with constant gradients (the solvers' bound rows):
        # the joint velocities of a kinematic problem, the URDF's efforts at the torque level
        if self.dynamics_kind == "kinematic":
            self.control_limit = self.velocity_limit
        elif self.dynamics_kind == "torque" and effort_limits:
            self.control_limit = np.where(robot.effort_limit > 0, robot.effort_limit, np.inf)
        else:
            self.control_limit = np.full(self.nu, np.inf)
        self.allow_infeasible_start = allow_infeasible_start
        self.x_ref = np.tile(self.x0, (self.N + 1, 1)) if x_ref is None else array(x_ref, (self.N + 1, self.nx), "x_ref")
        self.u_ref = np.zeros((self.N, self.nu)) if u_ref is None else array(u_ref, (self.N, self.nu), "u_ref")
        self.costs: list[CostTerm] = []
        self.constraints: list[Constraint] = []
        self.params: dict[str, np.ndarray] = {}
        self._q_goal, self.joint_goal_info = None, None
        self._waypoints = None
        if q_goal is not None:
            self._q_goal, self.joint_goal_info = array(q_goal, (self.nq,), "q_goal"), {"source": "given"}
        self._building = True
        if goal is not None:
            self._add_paper_terms(array(goal, (3,), "goal"))
        if self.nx > self.nq and np.isfinite(self.velocity_limit).any():
            # a second-order state holds the velocity: its limits are state rows
            vmax = self.velocity_limit
            self.add_constraint(lambda x: x[self.nq:2 * self.nq], lower=-vmax, upper=vmax, name="joint_velocity")
        self._building = False
        self._build_functions()
        self._check_start()
        if goal is not None and self._q_goal is None:
            self.q_goal  # the paper's problem: its joint goal (and its report) at once

    def _add_paper_terms(self, goal):
        """The paper's cost (docs/method.md, 'The problem') as terms: module docstring."""
        w = self.weights
        self.add_cost(terms.reference(), weight=1.0, profile=lambda s: w.w_x0 * (1 - s) + w.w_xmin, name="reference")
        self.add_cost(terms.ee_position(goal), weight=1.0, profile=lambda s: w.w_p0 * s ** 4, name="goal_pull")
        self.add_cost(terms.control_tracking(), weight=w.w_du, name="control_tracking")
        # at the torque level the paper's control term is the torque beyond gravity's, tau - g(q): |tau|^2
        # would charge holding the arm up (Fetch at home: g = 32 N m on the shoulder lift)
        control = terms.gravity_compensation() if self.dynamics_kind == "torque" else terms.control()
        self.add_cost(control, weight=w.w_u, name="control")
        self.add_cost(terms.ee_position(goal), weight=w.w_T, stage="terminal", name="goal")
        self.add_cost(terms.posture(), weight=w.w_q, stage="terminal", name="joint_goal")

    # -- the statement ---------------------------------------------------------------------------------
    def add_cost(self, term, weight: float = 1.0, stage: str = "running", profile=None, name: str | None = None,
                 params: dict | None = None) -> "Problem":
        """Add 1/2 w ||r||^2 (terminal) or sum_i 1/2 dt w profile(t_i / T) ||r_i||^2 (running).

        ``term``: a :mod:`toolkit.terms` term, or a callable fn(x[, u], **params) returning a CasADi
        residual (``params``: its runtime parameters' defaults). ``profile``: a callable of the
        stages' normalised times s = t_i / T (a NumPy array) returning one factor >= 0 per stage,
        or N factors. Returns the problem (calls chain)."""
        if not isinstance(term, terms.TermSpec):
            term = terms.custom(term, name=name or "custom", params=params)
        elif params:
            raise ValueError(f"params= is for a custom callable; the term {term.name!r} names its own")
        if stage not in STAGES:
            raise ValueError(f"stage must be one of {', '.join(STAGES)}, got {stage!r}")
        if stage == "terminal" and term.running_only:
            raise ValueError(f"the term {term.name!r} reads the control u, which the terminal stage has not")
        weight = checks.positive(weight, f"weight of cost term {name or term.name!r}", allow_zero=True)
        taken = {c.name for c in self.costs}
        if name in taken:
            raise ValueError(f"a cost term named {name!r} exists already; give this one another name=")
        if name is None:  # the term's own name, then with its stage, then numbered
            candidates = [term.name, f"{term.name}_{stage}"] + [f"{term.name}_{stage}{k}" for k in range(2, 99)]
            name = next(n for n in candidates if n not in taken)
        if term.profile is not None:
            if profile is not None:
                raise ValueError(f"the term {name!r} brings its own profile (a via-point's time)")
            if stage != "running":
                raise ValueError(f"the term {name!r} is a running term (it acts at one time)")
            profile = term.profile
        cost = CostTerm(name, term, weight, stage, profile)

        def add():
            self._merge_params(term.params, f"cost term {name!r}")
            self.costs.append(cost)
            if cost.profiled:
                self._profile(cost)  # checked now: a bad profile is named at once

        return self._amend(add)

    def add_constraint(self, fn, lower=-np.inf, upper=np.inf, name: str | None = None,
                       params: dict | None = None) -> "Problem":
        """Add lower <= h <= upper: h = fn(x, **params), a CasADi expression of the state, at every
        stage i >= 1; or h = fn(x, u, **params), of the state and the control, at every stage
        i = 0..N-1 (a mixed row: the planner holds it on u_i, docs/method.md). Scalar or vector; bounds
        broadcast; one side may be infinite."""
        if not callable(fn):
            raise ValueError(f"a constraint must be a callable fn(x, **params) or fn(x, u, **params), got {fn!r}")
        name = name or f"constraint{len(self.constraints)}"
        if name in {c.name for c in self.constraints}:
            raise ValueError(f"a constraint named {name!r} exists already; give this one another name=")
        params = checks.param_defaults(params)
        positional = terms._positional(fn, set(params), f"constraint {name!r}")
        if positional not in (1, 2):
            raise ValueError(f"constraint {name!r}: fn must take the state, fn(x, **params), or the state and the "
                             f"control, fn(x, u, **params); it takes {positional} positional arguments")
        mixed = positional == 2
        h = self._constraint_expression(fn, params, name, mixed)
        lo = np.broadcast_to(np.asarray(lower, float), (h.numel(),)).copy()
        up = np.broadcast_to(np.asarray(upper, float), (h.numel(),)).copy()
        if np.any(np.isnan(lo)) or np.any(np.isnan(up)) or np.any(lo == np.inf) or np.any(up == -np.inf):
            raise ValueError(f"constraint {name!r}: bounds must be numbers (lower < inf, upper > -inf), "
                             f"got lower={lower!r}, upper={upper!r}")
        if np.any(lo > up):
            raise ValueError(f"constraint {name!r}: lower {lo.tolist()} exceeds upper {up.tolist()}")
        if not np.any(np.isfinite(lo) | np.isfinite(up)):
            raise ValueError(f"constraint {name!r} has no finite bound")

        def add():
            self._merge_params(params, f"constraint {name!r}")
            self.constraints.append(Constraint(name, fn, lo, up, params, mixed))

        return self._amend(add)

    def add_obstacle(self, obstacle) -> "Problem":
        """Keep every link sphere out of a Sphere, Box, Plane or Capsule (world coordinates)."""
        obstacle = shape(obstacle)

        def add():
            self.obstacles.append(obstacle)
            if self._default_link_spheres and not self.link_spheres:
                self.link_spheres = default_link_spheres(self.robot)

        return self._amend(add)

    def _amend(self, add) -> "Problem":
        """Run ``add`` (which extends the statement), rebuild the Functions and check the start; on an
        error the problem is left as it was (the error is raised)."""
        saved = (list(self.costs), list(self.constraints), list(self.obstacles), dict(self.params),
                 list(self.link_spheres))
        self._waypoints = None  # a via-point term added or removed
        try:
            add()
            if not self._building:
                self._build_functions()
                self._check_start()
        except Exception:
            self.costs, self.constraints, self.obstacles, self.params, self.link_spheres = saved
            if not self._building:
                self._build_functions()
            raise
        return self

    def _merge_params(self, params: dict, owner: str) -> None:
        for k, v in params.items():
            v = np.asarray(v, float).ravel()
            if not np.all(np.isfinite(v)):
                raise ValueError(f"parameter {k!r} of {owner} has non-finite entries: {v.tolist()}")
            if k in self.params and not np.array_equal(self.params[k], v):
                raise ValueError(f"parameter {k!r} of {owner} = {v.tolist()} differs from the parameter of that "
                                 f"name already stated ({self.params[k].tolist()}): name one of them otherwise")
            self.params.setdefault(k, v.copy())

    def _constraint_expression(self, fn, params, name, mixed=False):
        x, u = ca.SX.sym("x", self.nx_dynamics), ca.SX.sym("u", self.nu)
        try:
            h = fn(*((x, u) if mixed else (x,)), **{k: ca.SX.sym(k, v.size) for k, v in params.items()})
        except Exception as err:  # noqa: BLE001 - a user's expression: say whose
            raise ValueError(f"constraint {name!r}: fn({'x, u' if mixed else 'x'}) failed on CasADi symbols: "
                             f"{type(err).__name__}: {err}") from None
        return _sx(h, f"constraint {name!r}")

    # -- runtime parameters ------------------------------------------------------------------------------
    @property
    def param_data(self) -> np.ndarray:
        """The flat vector p the Functions take: the named parameters (``params`` in their order, at
        ``param_slices``), then the statement's numbers (:meth:`statement_numbers`)."""
        return np.concatenate([*self.params.values(), self.statement_numbers()])

    def _numbered(self) -> list[tuple[tuple, float]]:
        """[(key, value)] of the statement's numbers in their order in p (:meth:`statement_numbers`):
        ("weight", term name) for sqrt(weight) of each term without a profile (a profiled term's weight
        is in sqrt_w), then (side, constraint name, j) for each finite bound of the user's constraints."""
        numbers = [(("weight", c.name), math.sqrt(c.weight)) for c in self.costs if not c.profiled]
        for con in self.constraints:
            for j in range(con.lower.size):
                for side, bound in (("lower", con.lower[j]), ("upper", con.upper[j])):
                    if np.isfinite(bound):
                        numbers.append(((side, con.name, j), float(bound)))
        return numbers

    def statement_numbers(self) -> np.ndarray:
        """The statement's numbers that are no named parameter but data all the same, at the end of p:
        the square roots of the weights of the terms without a profile and the finite bounds of the
        user's constraints (the velocity rows' of a second-order problem among them). As data, not
        constants of the graph, a problem that differs from another in these numbers alone has the
        same Functions, so the same compiled C library (toolkit.codegen.build keys it by them)."""
        return np.array([value for _, value in self._numbered()], dtype=float)

    @property
    def param_slices(self) -> dict[str, tuple[int, int]]:
        """{name: (start, stop)} of each parameter in param_data."""
        out, k = {}, 0
        for name, v in self.params.items():
            out[name] = (k, k + v.size)
            k += v.size
        return out

    @property
    def n_params(self) -> int:
        """The size of param_data (the Functions' input p)."""
        return int(self.param_data.size)

    @property
    def n_profiled(self) -> int:
        """The number of profiled running terms (the columns of stage_weights(), the input sqrt_w)."""
        return sum(c.profiled for c in self.costs)

    @property
    def goal(self):
        """The end-effector position goal (the parameter "goal"), or None."""
        return self.params.get("goal")

    def with_params(self, **values) -> "Problem":
        """A copy with new values of named parameters (same Functions: the same compiled solver). The
        joint goal is solved again unless it was given."""
        other = self._copy()
        for k, v in values.items():
            if k not in self.params:
                raise ValueError(f"unknown parameter {k!r}; the problem's parameters are: "
                                 f"{', '.join(self.params) or 'none'}")
            size = self.params[k].size
            try:  # a number for a parameter of one, a 3x3 matrix for a rotation (row-major)
                v = np.asarray(v, float).ravel() if np.size(v) == size else v
            except (TypeError, ValueError):
                pass
            other.params[k] = array(v, (size,), f"parameter {k}")
        if self.joint_goal_info is None or self.joint_goal_info.get("source") != "given":
            other._q_goal, other.joint_goal_info = None, None
        other._waypoints = None
        return other

    def _copy(self) -> "Problem":
        other = object.__new__(Problem)
        other.__dict__.update(self.__dict__)
        other.params = {k: v.copy() for k, v in self.params.items()}
        other.costs, other.constraints, other.obstacles = list(self.costs), list(self.constraints), list(self.obstacles)
        return other

    # -- the joint goal ----------------------------------------------------------------------------------
    @property
    def q_goal(self) -> np.ndarray:
        """The joint goal of the initial paths and of terms.posture(): given, or solved from the terminal
        frame goals when first asked for (:meth:`joint_goal`)."""
        if self._q_goal is None:
            self._q_goal, self.joint_goal_info = self.joint_goal()
        return self._q_goal

    def q_goal_data(self) -> np.ndarray:
        """q_goal as the Functions' input: solved if a term reads it, else any value (q0)."""
        if self._q_goal is None and not any(c.spec.reads_joint_goal for c in self.costs):
            return self.q0
        return self.q_goal

    def waypoints(self) -> list:
        """[(k, q_k)]: the configurations the initial paths pass through at stage k, one per via-point
        term, in time order (:func:`toolkit.planner.methods.initial_path`). q_k is the IK of the via
        position (solve_ik, seeded restarts, clear of the rows if it can be) from the straight joint path's
        configuration at that time, q0 + (k / N) (q_goal - q0), whose nullspace pull keeps it near
        that path, inside the joint windows, the model's limits and the travel |q - q0| <= vmax t_k.
        A via position that no configuration inside the model's limits reaches is refused (ValueError
        naming the term); one that the windows or the travel keep out of reach gives the closest
        configuration inside them, with a warning."""
        if self._waypoints is None:
            from ..planner.ik import solve_ik

            points = []
            for c in self.costs:
                if c.stage != "running" or c.spec.waypoint is None or not isinstance(c.profile, tuple):
                    continue
                k = int(round(c.profile[1] / self.dt))
                frame, name = c.spec.waypoint
                lower, upper = self._reach_box(k * self.dt)
                start = np.clip(self.q0 + (k / self.N) * (self.q_goal - self.q0), lower, upper)
                ik = solve_ik(self.robot, self.params[name], start, respect_limits=True, lower=lower, upper=upper,
                              strict=False, restarts=JOINT_GOAL_RESTARTS, accept=self._clear, frame=frame)
                if not ik.converged:
                    try:  # reachable at all inside the model's limits? If not, the via-point is bad input
                        solve_ik(self.robot, self.params[name], np.clip(start, self.robot.lower, self.robot.upper),
                                 respect_limits=True, restarts=JOINT_GOAL_RESTARTS, frame=frame)
                    except ValueError as err:
                        raise ValueError(f"via-point {c.name!r} at t = {c.profile[1]:g} s: {err}") from None
                    warnings.warn(f"via-point {c.name!r} cannot be reached by t = {c.profile[1]:g} s within the joint "
                                  f"windows and the travel at the velocity limits: the initial path passes "
                                  f"{ik.error:.4g} m from it", stacklevel=2)
                points.append((k, ik.q))
            self._waypoints = sorted(points, key=lambda point: point[0])
        return self._waypoints

    def _frame_goals(self):
        return [c for c in self.costs if c.stage == "terminal" and c.spec.frame_goal is not None]

    def joint_goal(self) -> tuple[np.ndarray, dict]:
        """The joint goal of the initial paths (and of terms.posture()), and how it was found.

        From the terminal frame goals: the goals of one frame, a position and optionally a rotation
        (ee_position, ee_pose, ee_position + ee_orientation), by IK from q0
        (:func:`toolkit.planner.ik.solve_ik`, the rotation weighed against the position by the terms'
        weights) inside the joint windows, the model's limits and the travel of the horizon
        (|q_j - q0_j| <= vmax_j T), clear of the obstacles (seeded restarts until a clear
        configuration reaches the goal), continuous joints at the equivalent angle nearest q0. Where
        no clear IK run reaches the goal (out of reach, or only inside an obstacle), the closest
        clear configuration (the IK's runs ignore the rows: it may touch one) comes from the IK
        that keeps the obstacle and constraint rows (_ik_clear, which the exported package runs
        too), or from Ipopt on the goals' weighted cost inside the same bounds with those rows as
        constraints where its cost is lower by KEPT_ROWS_MARGIN. Other frame goals
        (several frames, a rotation alone) by that Ipopt problem. A position goal that no
        configuration inside the model's limits reaches is refused (ValueError with the miss
        distance); one that the windows or the travel keep out of reach gives the closest
        configuration inside them, with a warning and ``reached=False`` in the report. Report keys:
        source, reached, error_m, clear (of the obstacles), binding (the windows, limits and travel
        bounds at which q_goal sits).
        """
        goals = self._frame_goals()
        if not goals:
            raise ValueError("the problem has no joint goal: the initial paths of the paper's methods need one. "
                             "State a terminal frame goal (terms.ee_position, ee_pose, ee_orientation, with "
                             "stage='terminal') or pass q_goal=")
        windows = np.minimum(self.lower, self.q0), np.maximum(self.upper, self.q0)
        # no path of the horizon turns joint j farther than vmax_j T from q0: the joint goal stays
        # within that travel too (a goal 5 s away at the velocity limits, for a 1.4 s horizon, set a
        # terminal term the path could not approach)
        lower, upper = self._reach_box(self.T)
        task = self._ik_task(goals)
        if task is None:
            q, reached, error, clear = self._ik_frames(goals, lower, upper)
        else:
            q, reached, error, clear = self._ik_position(*task, lower, upper)
            if not (reached and clear):
                # the closest clear configuration. First, where the problem has obstacle or constraint
                # rows, the IK from q0 that keeps them (the exported package runs it too); then Ipopt with
                # the rows as constraints. Each is taken if it is the only clear one, or clearly closer:
                # the IK's runs by a relative 1e-6 (the same point found twice keeps the first), Ipopt's
                # by KEPT_ROWS_MARGIN after the IK that keeps the rows (which the package has no Ipopt for)
                candidates = [(self._ik_clear(*task, lower, upper), 1e-6)] if self._has_rows() else []
                candidates.append((self._ik_frames(goals, lower, upper), KEPT_ROWS_MARGIN if candidates else 1e-6))
                for candidate, margin in candidates:
                    closer = self._goal_cost(goals, candidate[0]) < (1 - margin) * self._goal_cost(goals, q)
                    if candidate[3] and (not clear or closer):
                        q, reached, error, clear = candidate
        at = np.abs(q - lower) < 1e-9, np.abs(q - upper) < 1e-9

        def why(side, k, name):
            if (lower, upper)[side][k] != windows[side][k]:
                return " (travel in the horizon at the velocity limit)"
            return " (window)" if name in self.joint_limits else " (model limit)"

        binding = [f"{name}{'>=' if side == 0 else '<='}{(lower if side == 0 else upper)[k]:.6g}"
                   + why(side, k, name) for side in (0, 1) for k, name in enumerate(self.robot.joint_names) if at[side][k]]
        info = {"source": "ik", "reached": bool(reached), "error_m": float(error), "clear": clear, "binding": binding}
        if not reached:
            within = "the joint windows and the travel of the horizon" + (
                ", clear of the obstacles and the constraints" if any(k != "joint" for k in self.constraint_kinds) else "")
            warnings.warn(f"the goal cannot be reached within {within}: "
                          f"the closest configuration inside them leaves the end effector {error:.4g} m away "
                          f"(at {', '.join(binding) or 'no bound'}); planning toward it", stacklevel=4)
        elif not clear:
            warnings.warn("no configuration found that reaches the goal clear of the obstacles; the joint goal "
                          "touches an obstacle", stacklevel=4)
        return q, info

    def _reach_box(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper): the joint windows, widened to q0 (which may sit outside them with
        allow_infeasible_start), within the travel |q - q0| <= vmax t of a path of duration t."""
        travel = self.velocity_limit * t
        return (np.maximum(np.minimum(self.lower, self.q0), self.q0 - travel),
                np.minimum(np.maximum(self.upper, self.q0), self.q0 + travel))

    def _clear(self, q, tol: float = 0.0) -> bool:
        """Every obstacle and constraint row >= -tol at configuration q (at rest, for a second-order state)."""
        rows = np.array(self.constraint_kinds) != "joint"
        return not rows.any() or bool(np.all(self.clearances(np.r_[q, np.zeros(self.nx - self.nq)])[rows] >= -tol))

    def _ik_task(self, goals):
        """(frame, p_goal, R_goal or None, rotation weight) of frame goals that solve_ik takes: one
        frame, one position, at most one rotation; else None."""
        frames = {c.spec.frame_goal[0] for c in goals}
        positions = [c for c in goals if c.spec.frame_goal[1]]
        rotations = [c for c in goals if c.spec.frame_goal[2]]
        if len(frames) != 1 or len(positions) != 1 or len(rotations) > 1:
            return None
        position = positions[0]
        p_goal = self.params[position.spec.frame_goal[1]]
        if not rotations:
            return position.spec.frame_goal[0], p_goal, None, 1.0
        rotation = rotations[0]  # ee_pose: one term, one weight for metres and radians
        weight = 1.0 if rotation is position else rotation.weight / position.weight
        return position.spec.frame_goal[0], p_goal, self.params[rotation.spec.frame_goal[2]].reshape(3, 3), weight

    def _ik_position(self, frame, p_goal, R_goal, rotation_weight, lower, upper):
        from ..planner.ik import solve_ik

        robot = self.robot
        ik = solve_ik(robot, p_goal, self.q0, respect_limits=True, lower=lower, upper=upper, strict=False,
                      restarts=JOINT_GOAL_RESTARTS, accept=self._clear, frame=frame, R_goal=R_goal,
                      rotation_weight=rotation_weight, nearest=True)
        if ik.error >= 1e-6:  # solve_ik's tol
            # the position reachable at all inside the model's limits? If not, the goal is bad input:
            # this raises, naming the goal and the miss distance
            solve_ik(robot, p_goal, np.clip(self.q0, robot.lower, robot.upper), respect_limits=True,
                     restarts=JOINT_GOAL_RESTARTS, frame=frame)
        return ik.q, ik.converged, ik.error, ik.accepted

    def _has_rows(self) -> bool:
        """Whether the problem has rows other than the joint windows (obstacles, constraints)."""
        return any(k != "joint" for k in self.constraint_kinds)

    def _ik_clear(self, frame, p_goal, R_goal, rotation_weight, lower, upper):
        """The IK run from q0 that keeps the obstacle and constraint rows (solve_ik's ``rows``): where
        every run that reaches the goal enters them, the closest configuration they allow. Returns
        (q, reached, error, clear) as _ik_frames; clear to 1e-6, as its Ipopt configuration."""
        from ..planner.ik import solve_ik

        rows = np.flatnonzero(np.array(self.constraint_kinds) != "joint").tolist()
        q = ca.SX.sym("q", self.nq)
        rho = self.clearance(ca.vertcat(q, ca.DM.zeros(self.nx - self.nq)), self.lower, self.upper,
                             self.obstacle_data, self.param_data)[rows]
        fun = ca.Function("ik_rows", [q], [rho, ca.jacobian(rho, q)])

        def values(x):
            value, jacobian = fun(x)
            return np.asarray(value).ravel(), np.asarray(jacobian)

        ik = solve_ik(self.robot, p_goal, self.q0, respect_limits=True, lower=lower, upper=upper, strict=False,
                      restarts=0, frame=frame, R_goal=R_goal, rotation_weight=rotation_weight, rows=values)
        return ik.q, ik.converged, ik.error, self._clear(ik.q, tol=1e-6)

    def _goal_residuals(self, goals, q) -> list:
        """The terminal frame goals' residuals at the configuration q (SX), their parameters at their values."""
        stage = terms.Stage(q, None, ca.DM(self.q0), ca.DM.zeros(self.nq), ca.DM(self.q0), self.robot)
        p = self._param_symbols(ca.DM(self.param_data))
        return [c.spec.residual(stage, **{k: p[k] for k in c.spec.params}) for c in goals]

    def _goal_cost(self, goals, q) -> float:
        """sum w 1/2 ||r(q)||^2 over the terminal frame goals (the terminal cost they add)."""
        x = ca.SX.sym("q", self.nq)
        J = sum(0.5 * c.weight * ca.sumsqr(r) for c, r in zip(goals, self._goal_residuals(goals, x)))
        return float(ca.Function("goal_cost", [x], [J])(q))

    def _ik_frames(self, goals, lower, upper):
        """Ipopt on sum w 1/2 ||r(q)||^2 over the terminal frame goals (+ 1e-6 1/2 ||q - q0||^2, the
        redundancy), lower <= q <= upper, the obstacle and constraint rows >= 0; from q0. ``reached``:
        every frame goal's residual below 1e-4 (m, rad); ``error``: the largest position miss (m)."""
        q = ca.SX.sym("q", self.nq)
        residuals = self._goal_residuals(goals, q)
        J = sum(0.5 * c.weight * ca.sumsqr(r) for c, r in zip(goals, residuals)) + 0.5e-6 * ca.sumsqr(q - self.q0)
        rows = np.array(self.constraint_kinds) != "joint"
        g = self.clearance(ca.vertcat(q, ca.DM.zeros(self.nx - self.nq)), self.lower, self.upper, self.obstacle_data, self.param_data)[np.flatnonzero(rows).tolist()] \
            if rows.any() else ca.SX(0, 1)
        solver = ca.nlpsol("joint_goal", "ipopt", {"x": q, "f": J, "g": g},
                           {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-12})
        out = solver(x0=np.clip(self.q0, lower, upper), lbx=lower, ubx=upper, lbg=0, ubg=np.inf)
        q_opt = np.clip(np.array(out["x"]).ravel(), lower, upper)  # Ipopt relaxes the bounds by 1e-8
        values = [np.array(v).ravel() for v in ca.Function("miss", [q], residuals).call([q_opt])]
        reached = all(np.linalg.norm(v) < 1e-4 for v in values)
        error = max((np.linalg.norm(v[:3]) for c, v in zip(goals, values) if c.spec.frame_goal[1]), default=0.0)
        return q_opt, reached, error, self._clear(q_opt, tol=1e-6)  # Ipopt holds g >= 0 to its tolerance

    def _check_start(self):
        robot, q0 = self.robot, self.q0
        outside = [(n, q0[k], robot.lower[k], robot.upper[k]) for k, n in enumerate(robot.joint_names)
                   if not robot.lower[k] <= q0[k] <= robot.upper[k]]
        if outside:
            n, v, lo, hi = outside[0]
            raise ValueError(f"q0 is outside the joint limits: {n} = {v:g} not in [{lo:g}, {hi:g}]")
        if self.allow_infeasible_start or not self.nc:
            return
        rho = self.clearances(self.x0)
        bad = np.flatnonzero(rho < 0)
        if bad.size:
            k = bad[np.argmin(rho[bad])]
            where = {"obstacle": "is inside an obstacle", "joint": "is outside a joint window"}.get(
                self.constraint_kinds[k], "violates a constraint")
            unit = {"joint": " rad", "obstacle": " m"}.get(self.constraint_kinds[k], "")
            raise ValueError(f"q0 {where}: constraint {self.constraint_names[k]} is violated by {-rho[k]:.4g}{unit}; "
                             "pass allow_infeasible_start=True to let the solver report it instead")

    # -- symbolic parts -------------------------------------------------------------------------------
    def _param_symbols(self, p):
        """{name: the slice of p (SX or DM) that holds that parameter}."""
        return {name: p[start:stop] for name, (start, stop) in self.param_slices.items()}

    def _residual(self, cost, stage, p):
        try:
            r = cost.spec.residual(stage, **{k: p[k] for k in cost.spec.params})
        except Exception as err:  # noqa: BLE001 - a user's expression: say whose
            raise ValueError(f"cost term {cost.name!r}: its residual failed on CasADi symbols: "
                             f"{type(err).__name__}: {err}") from None
        return _sx(r, f"cost term {cost.name!r}")

    def _remember_controls(self):
        """x = (x_dynamics, u_prev) where a term reads the previous control (terms.control_change),
        u_prev+ = u, u_prev at the start the control that held the arm there (previous_control_at_start);
        the plain state otherwise. Resizes x0 and x_ref."""
        n_memory = self.nu if any(c.spec.previous_control for c in self.costs) else 0
        if n_memory == self.n_memory:
            return
        nd = self.nx_dynamics
        self.n_memory, self.nx = n_memory, nd + n_memory
        self.x0 = np.r_[self.x0[:nd], self.previous_control_at_start() if n_memory else np.zeros(0)]
        self.x_ref = np.hstack([self.x_ref[:, :nd], np.zeros((self.N + 1, n_memory))])

    def previous_control_at_start(self) -> np.ndarray:
        """u_{-1} of terms.control_change: the control that held the arm in x0 before the start, with
        zero acceleration: at the torque level RNEA(q0, v0, 0) (gravity, and Coriolis if v0 != 0: a
        change counted from 0 would charge the first stage for holding the arm up), else 0 (at rest
        for a kinematic problem, no acceleration at the acceleration level)."""
        if self.dynamics_kind != "torque":
            return np.zeros(self.nu)
        nq, x0 = self.nq, self.x0
        return np.array(self.robot.rnea()(x0[:nq], x0[nq:2 * nq], np.zeros(nq))).ravel()

    @functools.cached_property
    def goal_check(self):
        """toolkit.outcome.goal_check_function(self): the terminal frame goals' misses and the rows that
        oppose them, built when first asked for (every solve's outcome reads it); None without a frame goal."""
        from ..outcome import goal_check_function

        return goal_check_function(self)

    def _build_functions(self):
        nq, robot = self.nq, self.robot
        self.__dict__.pop("goal_check", None)  # the terms or rows changed: built again when asked for
        self._remember_controls()
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
        x_ref, u_ref, q_goal = ca.SX.sym("x_ref", self.nx), ca.SX.sym("u_ref", self.nu), ca.SX.sym("q_goal", nq)
        p_all = ca.SX.sym("p", self.param_data.size)
        p = self._param_symbols(p_all)
        first = self.param_data.size - self.statement_numbers().size
        number = {key: p_all[first + k] for k, (key, _) in enumerate(self._numbered())}
        q = x[:nq]
        # terms and constraints see the dynamics' state; the remembered control is Stage.u_prev
        nd = self.nx_dynamics
        xd, u_prev = (x[:nd], x[nd:]) if self.n_memory else (x, None)

        step = self._step(xd, u)
        self.dynamics = ca.Function("dynamics", [x, u], [ca.vertcat(step, u) if self.n_memory else step],
                                    ["x", "u"], ["x_next"])

        # a profiled term's weight enters as data, sqrt_w[k] = sqrt(w profile(t_i)) per stage
        # (stage_weights()): no sqrt in the graph, whose derivative at a zero profile would be infinite
        running = [c for c in self.costs if c.stage == "running"]
        sqrt_w = ca.SX.sym("sqrt_w", sum(c.profiled for c in running))
        stage, parts, k = terms.Stage(xd, u, x_ref[:nd], u_ref, q_goal, robot, u_prev), [], 0
        for c in running:
            r = self._residual(c, stage, p)
            parts.append((sqrt_w[k] if c.profiled else number["weight", c.name]) * r)
            k += c.profiled
        r = math.sqrt(self.dt) * ca.vertcat(*parts) if parts else ca.SX(0, 1)
        ins, names = [x, u, x_ref, u_ref, sqrt_w, p_all], ["x", "u", "x_ref", "u_ref", "sqrt_w", "p"]
        self.stage_residual = ca.Function("stage_residual", ins, [r], names, ["r"])
        self.stage_cost = ca.Function("stage_cost", ins, [0.5 * ca.sumsqr(r)], names, ["l"])
        terminal = terms.Stage(xd, None, x_ref[:nd], u_ref, q_goal, robot)
        parts = [number["weight", c.name] * self._residual(c, terminal, p) for c in self.costs if c.stage == "terminal"]
        rN = ca.vertcat(*parts) if parts else ca.SX(0, 1)
        self.terminal_residual = ca.Function("terminal_residual", [x, p_all, q_goal], [rN], ["x", "p", "q_goal"], ["r"])
        self.terminal_cost = ca.Function("terminal_cost", [x, p_all, q_goal], [0.5 * ca.sumsqr(rN)],
                                         ["x", "p", "q_goal"], ["phi"])

        # clearance rows: rho >= 0 is safe. Joint windows first (priority level 1), then obstacles,
        # then the user's constraints
        lower, upper = ca.SX.sym("lower", nq), ca.SX.sym("upper", nq)
        obstacles = ca.SX.sym("obstacles", self.obstacle_data.size)
        rows, names, kinds, joints = [], [], [], []  # joints: the joint of a window row, -1 otherwise
        for k, name in enumerate(robot.joint_names):
            if np.isfinite(self.lower[k]):
                rows.append(q[k] - lower[k]); names.append(f"{name}>=lower"); kinds.append("joint"); joints.append(k)
            if np.isfinite(self.upper[k]):
                rows.append(upper[k] - q[k]); names.append(f"{name}<=upper"); kinds.append("joint"); joints.append(k)
        offsets = np.cumsum([0] + [o.size for o in self.obstacles])
        for a, sphere in enumerate(self.link_spheres):
            pf, R = robot.fk(sphere.frame)(q)
            centre = pf + R @ ca.DM(sphere.offset)
            for b, obstacle in enumerate(self.obstacles):
                rows.append(obstacle.clearance(centre, obstacles[offsets[b]:offsets[b + 1]], sphere.radius))
                names.append(f"sphere{a}@{sphere.frame}~obstacle{b}"); kinds.append("obstacle"); joints.append(-1)
        for con in self.constraints:
            if not con.mixed:
                n = len(names)
                names += _bound_rows(con, con.fn(xd, **{k: p[k] for k in con.params}), rows, number)
                kinds += ["custom"] * (len(names) - n); joints += [-1] * (len(names) - n)
        rho = ca.vertcat(*rows) if rows else ca.SX(0, 1)
        self.constraint_names, self.constraint_kinds, self.constraint_joints = names, kinds, joints
        self.nc = len(names)
        ins, in_names = [x, lower, upper, obstacles, p_all], ["x", "lower", "upper", "obstacles", "p"]
        self.clearance = ca.Function("clearance", ins, [rho], in_names, ["rho"])
        self.clearance_jacobian = ca.Function("clearance_jacobian", ins, [ca.jacobian(rho, x)], in_names, ["drho_dx"])

        # input rows: the mixed constraints' rows rho(x_i, u_i) >= 0 of stages i = 0..N-1, which the
        # planner holds on u_i (row stage i + 1, as the velocity limits; docs/method.md "Mixed rows")
        rows, names = [], []
        for con in self.constraints:
            if con.mixed:
                names += _bound_rows(con, con.fn(xd, u, **{k: p[k] for k in con.params}), rows, number)
        rho = ca.vertcat(*rows) if rows else ca.SX(0, 1)
        self.input_row_names, self.ni = names, len(names)
        ins, in_names = [x, u, p_all], ["x", "u", "p"]
        self.input_rows = ca.Function("input_rows", ins, [rho], in_names, ["rho"])
        self.input_rows_jacobian = ca.Function("input_rows_jacobian", ins, [ca.jacobian(rho, x), ca.jacobian(rho, u)],
                                               in_names, ["drho_dx", "drho_du"])

    def _step(self, x, u):
        """x_{i+1} = f(x_i, u_i): kinematic x + dt u; second order semi-implicit Euler (Crocoddyl's
        IntegratedActionModelEuler), v+ = v + dt a, q+ = q + dt v+, with a = u (acceleration) or
        a = ABA(q, v, tau = u) (torque: the toolkit's transcription of Pinocchio's ABA, the model's
        armature included, no joint friction or damping)."""
        if self.dynamics_kind == "kinematic":
            return x + self.dt * u
        if self.dynamics_kind == "function":
            return self._dynamics_function(x, u)
        nq = self.nq
        q, v = x[:nq], x[nq:]
        a = u if self.dynamics_kind == "acceleration" else self.robot.aba()(q, v, u)
        v_next = v + self.dt * a
        return ca.vertcat(q + self.dt * v_next, v_next)

    # -- runtime data and numeric helpers --------------------------------------------------------------
    @property
    def kinematic(self) -> bool:
        """x+ = x + dt u with x = q: the structure of the solvers' specialised paths."""
        return self.dynamics_kind == "kinematic" and not self.n_memory

    @property
    def obstacle_data(self) -> np.ndarray:
        """The obstacles' numbers as the flat vector the clearance functions take (each shape's data())."""
        return np.concatenate([o.data() for o in self.obstacles]) if self.obstacles else np.zeros(0)

    @property
    def times(self) -> np.ndarray:
        return self.dt * np.arange(self.N + 1)

    def _profile(self, cost) -> np.ndarray:
        """The factors profile(t_i / T) of a profiled running term at the N stages (checked)."""
        s = np.arange(self.N) / self.N  # t_i / T as a ratio of integers: a coarse grid's are the knots'
        profile = cost.profile
        if isinstance(profile, tuple):  # ("at", t): a via-point
            i = int(round(profile[1] / self.dt))
            if i >= self.N:
                raise ValueError(f"cost term {cost.name!r}: t = {profile[1]:g} s is at or past the horizon's last "
                                 f"running stage ({(self.N - 1) * self.dt:g} s); a goal at T is a terminal term")
            values = np.zeros(self.N)
            values[i] = 1.0 / self.dt
        elif callable(profile):
            try:
                values = np.broadcast_to(np.asarray(profile(s), float), (self.N,)).copy()
            except Exception as err:  # noqa: BLE001
                raise ValueError(f"cost term {cost.name!r}: profile(s) must return one factor per stage (an array "
                                 f"of {self.N}) for the array s = t_i / T: {type(err).__name__}: {err}") from None
        else:
            try:
                values = np.asarray(profile, float).reshape(self.N)
            except (TypeError, ValueError):
                raise ValueError(f"cost term {cost.name!r}: profile must be a callable of t / T or {self.N} "
                                 f"factors, got {profile!r}") from None
        if not np.all(np.isfinite(values) & (values >= 0)):
            k = int(np.flatnonzero(~(np.isfinite(values) & (values >= 0)))[0])
            raise ValueError(f"cost term {cost.name!r}: profile factors must be finite and >= 0, got {values[k]} "
                             f"at stage {k}")
        return values

    def stage_weights(self) -> np.ndarray:
        """(N, n) sqrt(w profile(t_i / T)) of the n profiled running terms (the paper's: w_x(t_i), w_p(t_i),
        docs/method.md, 'The problem')."""
        columns = [np.sqrt(c.weight * self._profile(c)) for c in self.costs if c.profiled]
        return np.column_stack(columns) if columns else np.zeros((self.N, 0))

    def clearances(self, xs) -> np.ndarray:
        """rho at one state (nq,) -> (nc,), or at many (K, nq) -> (K, nc)."""
        xs = np.asarray(xs, dtype=float)
        single = xs.ndim == 1
        X = xs.reshape(-1, self.nx)
        rho = np.array(self.clearance.map(X.shape[0])(X.T, self.lower, self.upper, self.obstacle_data,
                                                      self.param_data)).T
        return rho[0] if single else rho

    def cost(self, xs, us) -> float:
        xs, us = np.asarray(xs), np.asarray(us)
        stage = self.stage_cost.map(self.N)(xs[:-1].T, us.T, self.x_ref[:-1].T, self.u_ref.T,
                                            self.stage_weights().T, self.param_data)
        return float(np.sum(np.array(stage)) + float(self.terminal_cost(xs[-1], self.param_data, self.q_goal_data())))

    def input_row_values(self, xs, us) -> np.ndarray:
        """(N, ni) the input rows rho(x_i, u_i) of the mixed constraints at stages 0..N-1 (>= 0 holds)."""
        xs, us = np.asarray(xs, dtype=float), np.asarray(us, dtype=float)
        return np.array(self.input_rows.map(self.N)(xs[:-1].T, us.T, self.param_data)).T.reshape(self.N, self.ni)

    def max_violation(self, xs, us) -> float:
        """Largest violation: clearances over stages 1..N (rad or m), the mixed constraints' rows over
        stages 0..N-1, velocity limits (rad/s), dynamics."""
        xs, us = np.asarray(xs), np.asarray(us)
        worst = 0.0
        if self.nc:
            worst = max(worst, float(np.max(-self.clearances(xs[1:]), initial=0.0)))
        if self.ni:
            worst = max(worst, float(np.max(-self.input_row_values(xs, us), initial=0.0)))
        worst = max(worst, float(np.max(np.abs(us) - self.control_limit, initial=0.0)))
        if self.kinematic:
            defects = xs[1:] - xs[:-1] - self.dt * us
        else:
            defects = np.array(self.dynamics.map(self.N)(xs[:-1].T, us.T)).T - xs[1:]
        worst = max(worst, float(np.max(np.abs(defects), initial=0.0)))
        worst = max(worst, float(np.max(np.abs(xs[0] - self.x0))))
        return worst

    def ee_positions(self, xs) -> np.ndarray:
        xs = np.asarray(xs)[:, :self.nq]
        return np.array(self.robot.fk().map(xs.shape[0])(xs.T)[0]).T

    def ee_error(self, xs) -> float:
        """Distance of the last end-effector position to the position goal (m); 0 without one (no goal to miss)."""
        if self.goal is None:
            return 0.0
        return float(np.linalg.norm(self.ee_positions(np.asarray(xs)[-1:])[0] - self.goal))

    def with_reference(self, x_ref, u_ref) -> "Problem":
        """A copy tracking another reference path (e.g. the planner's initial path)."""
        other = self._copy()
        other.x_ref = array(x_ref, (self.N + 1, self.nx), "x_ref")
        other.u_ref = array(u_ref, (self.N, self.nu), "u_ref")
        return other

    def coarsened(self, factor: int) -> "Problem":
        """The same problem on the grid dt * factor (N / factor stages): same robot, terms, parameters,
        windows, obstacles, constraints, limits and joint goal; the reference is sampled at the coarse
        knots (positions) and averaged over each block of ``factor`` stages (velocities); the profiled
        weights are sampled at the knots."""
        if not checks.is_integer(factor) or factor < 1:
            raise ValueError(f"factor must be a positive integer, got {factor!r}")
        if self.N % factor:
            raise ValueError(f"factor {factor} does not divide the horizon N = {self.N}")
        from ..planner.coarse import restrict

        q_goal = self.q_goal_data()  # the fine problem's joint goal: the coarse plans toward the same
        coarse = self._copy()
        # dt as T / N of the coarse grid: the same double as a problem stated on that grid (and its
        # compiled C library, keyed by the generated code, dt included, is the same one)
        coarse.T, coarse.dt, coarse.N = checks.horizon(self.T, self.T / (self.N // factor))
        coarse.x_ref, coarse.u_ref = restrict(self.x_ref, self.u_ref, factor)
        coarse.velocity_limit = self.velocity_limit.copy()
        coarse._q_goal = None if self._q_goal is None else q_goal
        # profiled weights: the fine grid's at the coarse knots (for a profile of t / T, its values there;
        # a via-point keeps its fine weight 1 / dt at its knot, and one between knots is left to the
        # fine solve: the coarse solve is a start), as the exported package samples them
        coarse.costs = [dataclasses.replace(c, profile=self._profile(c)[::factor]) if c.profiled else c
                        for c in self.costs]
        coarse._build_functions()
        return coarse

    def describe(self) -> dict:
        return {"robot": self.robot.name, "goal": None if self.goal is None else self.goal.tolist(), "T": self.T,
                "dt": self.dt, "N": self.N, "nq": self.nq,
                "joint_limits": {k: list(v) for k, v in self.joint_limits.items()},
                "obstacles": [o.describe() for o in self.obstacles],
                "n_constraints_per_stage": self.nc, "n_input_rows_per_stage": self.ni,
                "weights": dataclasses.asdict(self.weights),
                "costs": [c.describe() for c in self.costs], "constraints": [c.describe() for c in self.constraints],
                "params": {k: v.tolist() for k, v in self.params.items()}}


def _velocity_limits(robot, value) -> np.ndarray:
    """Problem(velocity_limits=): True, False or per-joint limits (> 0, inf for none)."""
    if value is True or value is False:
        return robot.velocity_limit.copy() if value else np.full(robot.nq, np.inf)
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"velocity_limits must be True, False or {robot.nq} limits (rad/s), got {value!r}") from None
    if v.shape != (robot.nq,):
        raise ValueError(f"velocity_limits must be True, False or {robot.nq} limits (rad/s), got shape {v.shape}")
    bad = np.flatnonzero(~(v > 0))  # NaN fails too
    if bad.size:
        raise ValueError(f"velocity_limits must be positive (inf for none): {robot.joint_names[bad[0]]} has "
                         f"{v[bad[0]]!r}")
    return v.copy()


def _bound_rows(con, h, rows, number) -> list[str]:
    """Append the rows h_j - lower_j >= 0 and upper_j - h_j >= 0 of ``con``'s finite bounds to ``rows``,
    the bounds the symbols ``number[side, con.name, j]`` of p (Problem.statement_numbers); returns
    their names."""
    h, names = _sx(h, f"constraint {con.name!r}"), []
    for j in range(h.numel()):
        label = con.name if h.numel() == 1 else f"{con.name}[{j}]"
        for side, bound in (("lower", con.lower[j]), ("upper", con.upper[j])):
            if np.isfinite(bound):
                b = number[side, con.name, j]
                rows.append(h[j] - b if side == "lower" else b - h[j])
                names.append(f"{label}{'>=' if side == 'lower' else '<='}{bound:g}")
    return names


def _sx(value, owner) -> ca.SX:
    """A term's or a constraint's value as an SX column (a number or a DM is a constant)."""
    if isinstance(value, (ca.MX,)):
        raise ValueError(f"{owner}: the expression must be CasADi SX (of the x, u it was given), got MX")
    try:
        value = ca.SX(value)
    except Exception:  # noqa: BLE001
        raise ValueError(f"{owner}: the expression must be a CasADi SX, a number or an array, got {value!r}") from None
    if value.size2() != 1:
        value = ca.vec(value)
    return value
