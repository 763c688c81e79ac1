"""The fuzz harness: seeded random problems nobody tuned, the planner against Ipopt on each.

    OMP_NUM_THREADS=1 python validation/fuzz.py --cases 200 [--seed 0] [--workers 2]
    OMP_NUM_THREADS=1 python validation/fuzz.py --seed 0 --case 17      # replay one case alone
    OMP_NUM_THREADS=1 python validation/fuzz.py --family statement --cases 140   # the composable statement
    OMP_NUM_THREADS=1 python validation/fuzz.py --family dynamics --cases 200    # torque / acceleration level
    OMP_NUM_THREADS=1 python validation/fuzz.py --cases 200 --scheduler tcp://HOST:8786   # on a Dask cluster

The cases run on the reproduce engine (toolkit.reproduce.engine: a local Dask cluster of --workers
processes, or the cluster of --scheduler) and each one's record is appended to OUT's ``.jsonl``
twin as it ends (toolkit.reproduce.journal; the settings in the ``.run.json`` twin): the same
command run again (after Ctrl-C, a kill, or with more --cases) runs only the cases missing there,
and retries once a case that raised (a harness error). The workers of another machine need the
toolkit only: this script's code travels with each case.

Family "statement" (make_statement_case, generator [seed, index, 1]): problems stated with terms
and shapes, Problem(robot, T, dt, q0) + control effort, a terminal position or pose goal (40 %),
sometimes a via-point half-way and a ramped reference term, 0-2 obstacles drawn from sphere, box
(oriented), capsule and plane (a table below the start and the goal), sometimes the end
effector held above a height by a custom constraint, and sometimes (from its own generator
[seed, index, 2], so the other fields are those drawn without it) its speed limited by a mixed
constraint on state and control, ||J(q) u||^2 <= v_max^2; written to fuzz_statement_<seed>.json.

Family "dynamics" (make_dynamics_case, generator [seed, index, 3]): second-order reaches, x = (q, v),
at the torque level (u = tau through ABA) or the acceleration level (u = qdd), both with the
semi-implicit Euler step of Crocoddyl's IntegratedActionModelEuler; T 0.3-2 s, dt 1-20 ms, N at most
N_MAX; at rest or moving (v0 != 0); the model's limits, the efforts alone or none; sometimes extra
windows drawn to bind, obstacles, a height constraint; every weight log-uniform over two or more
decades. The same optimum is DYNAMICS_GAP_TOL (1 + |J|) here (GAP_TOL, relative, in the other
families). Where crocoddyl imports (the bench extra), each case Crocoddyl can state is solved again
by FDDP / BoxFDDP (no state bounds) or by mim_solvers' CSQP (state and control bounds as constraints),
from the same initial path, with the cross-costs and, where the end points differ, the stationarity
test from both; written to fuzz_dynamics_<seed>.json.

Case ``index`` of seed ``seed`` is drawn from ``numpy.random.default_rng([seed, index])`` alone, so
it replays without the others. Each case: a catalogue robot (in turn), N = 100..200 stages of
dt = 10 or 20 ms, a start at home or random inside the limits, an end-effector goal that is the
position of a random configuration inside the limits, 0-3 joint windows containing the start (some
0.05 rad half-width) and 0-2 obstacle spheres near the straight end-effector path.

Solved by ``toolkit.solve`` (Optimal-Adapt, C backend) and by Ipopt on the very problem the planner
solved (its reference path included), from the same initial path (what ``validate`` does). Then:

- ``stationary``: Ipopt started at the planner's solution, with a small initial barrier parameter
  and bound push (POLISH_OPTIONS), every state kept within POLISH_RADIUS of the planner's: a local
  minimum stays (the box's optimum is inside it). Unbounded, Ipopt walked from local minima into
  other basins, 1.6-3.2 rad away (from its own solution of a kinova case too): its barrier pushes
  the iterate off the active rows before it settles. A point that satisfies the problem's
  optimality conditions keeps its cost: the planner's cost is at most ``POLISH_TOL (1 + |J|)``
  above the cost Ipopt reaches from there (the scale of the planner's own stopping test,
  tol (1 + |Phi|)), and, if the box's optimum is lower, none of its states at the box's edge (the
  descent goes on beyond it). Run for every case the planner calls converged and every
  case whose cost is above Ipopt's; a case above Ipopt's that is stationary is a different local
  minimum, not a defect.
- every ``numpy_every``-th case is solved by the NumPy reference too: C and NumPy must agree.

Prints a table (a status marked * came from the solve restarted at the other initial path, after
the first ended outside the rows) and a summary, writes validation/results/fuzz_<seed>.json.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from toolkit.result import STATIONARY  # noqa: E402

ROBOTS = ("fetch", "panda", "xarm7", "talos_arm", "tiago", "kinova", "ur5")
GAP_TOL = 1e-4      # planner cost within this (relative) of Ipopt's counts as the same optimum
DYNAMICS_GAP_TOL = 1e-6  # the dynamics family's instead: within this times (1 + |J|) of another solver's cost
                         # (at the torque level a few 1e-4 above Ipopt was the defect issue 24 reports)
N_MAX = 400         # the dynamics family's largest N (a 2 s horizon at 1 ms would be 2000 stages): where T / dt
                    # is above it, dt is raised to T / N_MAX (it stays in 1-20 ms, a case takes seconds)
POLISH_TOL = 1e-5   # Ipopt from the planner's solution lowers the cost by at most this times
                    # (1 + |J|): stationary. The planner stops when a step changes the merit by less
                    # than tol (1 + |Phi|), tol = 1e-6; a tail that converges linearly at a rate up
                    # to 0.9 leaves at most 10x that
FEASIBLE_TOL = 1e-4  # largest row violation (m or rad) of a feasible planner result: the obstacle rows' tolerance
AGREE_TOL = 1e-9    # C and NumPy costs (relative) when both converge
POLISH_OPTIONS = {"mu_init": 1e-7, "bound_push": 1e-9, "bound_frac": 1e-9}  # start Ipopt at the point
POLISH_RADIUS = 0.05  # rad: the neighbourhood of the planner's solution in which Ipopt looks


@dataclass
class _Drawn:
    """What every family's case has: where it was drawn, the robot, the grid, the start, the goal."""

    seed: int
    index: int
    robot: str
    N: int
    dt: float
    q0: np.ndarray
    goal: np.ndarray


@dataclass
class Case(_Drawn):
    windows: dict = field(default_factory=dict)
    spheres: list = field(default_factory=list)   # (center, radius)
    start: str = "home"

    def describe(self) -> dict:
        return {"seed": self.seed, "index": self.index, "robot": self.robot, "N": self.N, "dt": self.dt,
                "start": self.start, "q0": self.q0.tolist(), "goal": self.goal.tolist(),
                "windows": {k: list(v) for k, v in self.windows.items()},
                "spheres": [{"center": list(c), "radius": r} for c, r in self.spheres]}

    def problem(self):
        from toolkit import Problem, Sphere

        return Problem(_robot(self.robot), goal=self.goal, T=self.N * self.dt, dt=self.dt, q0=self.q0,
                       joint_limits=self.windows, obstacles=[Sphere(c, r) for c, r in self.spheres])


_ROBOTS: dict = {}


def _robot(name: str):
    from toolkit import Robot

    if name not in _ROBOTS:
        _ROBOTS[name] = Robot.load(name)
    return _ROBOTS[name]


def _random_configuration(rng, robot, around) -> np.ndarray:
    """Uniform inside the model's limits; continuous joints within pi of ``around``."""
    lo = np.where(np.isfinite(robot.lower), robot.lower, around - np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, around + np.pi)
    return rng.uniform(lo, hi)


def make_case(seed: int, index: int) -> Case:
    """Case ``index`` of ``seed``, drawn from its own generator (replays alone)."""
    from toolkit.problem.geometry import default_link_spheres

    rng = np.random.default_rng([seed, index])
    name = ROBOTS[index % len(ROBOTS)]
    robot = _robot(name)
    N, dt = int(rng.integers(100, 201)), float(rng.choice([0.01, 0.02]))
    start = "home" if rng.random() < 0.5 else "random"
    q0 = robot.home.copy() if start == "home" else _random_configuration(rng, robot, robot.home)
    goal = _ee(robot, _random_configuration(rng, robot, q0))

    windows = {}
    for j in rng.choice(robot.nq, size=int(rng.integers(0, 4)), replace=False):
        if rng.random() < 0.3:
            lo, hi = q0[j] - 0.05, q0[j] + 0.05
        else:
            lo, hi = q0[j] - rng.uniform(0.05, 1.0), q0[j] + rng.uniform(0.05, 1.0)
        windows[robot.joint_names[j]] = (float(lo), float(hi))

    spheres = []
    n_spheres = int(rng.integers(0, 3))
    if n_spheres:
        links = default_link_spheres(robot)
        centres0 = _link_centres(robot, links, q0)
        p0 = _ee(robot, q0)
        for _ in range(n_spheres):
            for _attempt in range(20):  # near the straight path, clear of the start and of the goal
                s = rng.uniform(0.3, 0.7)
                offset = rng.normal(size=3)
                offset *= rng.uniform(0.05, 0.2) / np.linalg.norm(offset)
                c, r = p0 + s * (goal - p0) + offset, float(rng.uniform(0.04, 0.1))
                clear_start = np.min(np.linalg.norm(centres0 - c, axis=1) - [l.radius for l in links]) - r > 0.02
                if clear_start and np.linalg.norm(goal - c) > r + 0.1:
                    spheres.append((c.tolist(), r))
                    break
    return Case(seed, index, name, N, dt, q0, goal, windows, spheres, start)


@dataclass
class StatementCase(_Drawn):
    """A case of the "statement" family: a problem stated with terms (toolkit.terms) and shapes."""

    R_goal: np.ndarray | None = None          # a pose goal's rotation (None: a position goal)
    via: tuple | None = None                  # (position, time)
    reference: bool = False                   # the reference-tracking term with a ramp
    obstacles: list = field(default_factory=list)   # shape dicts (toolkit.problem.shapes.shape)
    floor: float | None = None                # a custom constraint: the end effector above this height
    start: str = "home"
    speed: float | None = None                # a mixed constraint: the end effector's speed at most this (m/s)

    def describe(self) -> dict:
        return {"family": "statement", "seed": self.seed, "index": self.index, "robot": self.robot, "N": self.N,
                "dt": self.dt, "start": self.start, "q0": self.q0.tolist(), "goal": self.goal.tolist(),
                "R_goal": None if self.R_goal is None else self.R_goal.tolist(),
                "via": None if self.via is None else [list(self.via[0]), self.via[1]], "reference": self.reference,
                "obstacles": self.obstacles, "floor": self.floor, "speed": self.speed}

    def problem(self):
        from toolkit import Problem, terms

        robot = _robot(self.robot)
        pb = Problem(robot, T=self.N * self.dt, dt=self.dt, q0=self.q0, obstacles=self.obstacles)
        pb.add_cost(terms.control(), weight=1e-1)
        if self.reference:
            pb.add_cost(terms.reference(), weight=1.0, profile=lambda s: 1 - s)
        if self.via is not None:
            pb.add_cost(terms.via_point(self.via[0], t=self.via[1]), weight=1e2)
        if self.R_goal is None:
            pb.add_cost(terms.ee_position(self.goal), weight=1e4, stage="terminal")
        else:
            pb.add_cost(terms.ee_pose(self.goal, self.R_goal), weight=1e4, stage="terminal")
        pb.add_cost(terms.posture(), weight=1e-2, stage="terminal")
        if self.floor is not None:
            fk = robot.fk()
            pb.add_constraint(lambda x, floor: fk(x)[0][2] - floor, lower=0.0, name="ee_above",
                              params={"floor": self.floor})
        if self.speed is not None:
            import casadi as ca

            J = robot.jacobian()
            pb.add_constraint(lambda x, u, v_max: ca.sumsqr(J(x) @ u) - v_max ** 2, upper=0.0, name="ee_speed",
                              params={"v_max": self.speed})
        return pb


def make_statement_case(seed: int, index: int) -> StatementCase:
    """Case ``index`` of the "statement" family (its own generator: [seed, index, 1]): a position or
    pose goal of a random configuration, sometimes a via-point (the end effector half-way along a
    random configuration path), a ramped reference term, 0-2 obstacles of the four kinds near the
    straight path (clear of the start's link spheres and of the goal by 2 cm), sometimes the end
    effector held above a height below both its start and its goal, and sometimes (30 %, drawn from
    the generator [seed, index, 2]: the other fields stay those of the cases drawn without it) its speed
    held below 1.5-3 times the straight distance over the horizon (a mixed constraint)."""
    from toolkit.problem.geometry import default_link_spheres

    rng = np.random.default_rng([seed, index, 1])
    name = ROBOTS[index % len(ROBOTS)]
    robot = _robot(name)
    N, dt = int(rng.integers(50, 121)), 0.02
    start = "home" if rng.random() < 0.5 else "random"
    q0 = robot.home.copy() if start == "home" else _random_configuration(rng, robot, robot.home)
    q_target = _random_configuration(rng, robot, q0)
    p_goal = _ee(robot, q_target)
    R_goal = np.array(robot.fk()(q_target)[1]) if rng.random() < 0.4 else None
    via = None
    if rng.random() < 0.3:
        q_mid = 0.5 * (q0 + q_target) + rng.normal(scale=0.2, size=robot.nq)
        via = (_ee(robot, np.clip(q_mid, robot.lower, robot.upper)).tolist(), round(0.5 * N) * dt)
    reference = bool(rng.random() < 0.3)
    links = default_link_spheres(robot)
    centres0 = _link_centres(robot, links, q0)
    radii = np.array([l.radius for l in links])
    p0 = _ee(robot, q0)
    obstacles = _draw_obstacles(rng, int(rng.integers(0, 3)), centres0, radii, p0, p_goal)
    floor = None
    if rng.random() < 0.3:
        floor = float(min(p0[2], p_goal[2]) - rng.uniform(0.0, 0.05))
    extra = np.random.default_rng([seed, index, 2])
    speed = None
    if extra.random() < 0.3:
        speed = float(extra.uniform(1.5, 3.0) * np.linalg.norm(p_goal - p0) / (N * dt))
    return StatementCase(seed, index, name, N, dt, q0, p_goal, R_goal, via, reference, obstacles, floor, start,
                         speed)


def _draw_obstacles(rng, count, centres0, radii, p0, p_goal) -> list:
    """``count`` obstacles (shape dicts), each of a random kind among sphere, box (oriented), capsule and
    plane (a table top below the start's lowest link sphere and the goal), near the straight end-effector
    path from p0 to p_goal and clear of the start's link spheres (centres0, radii) and of the goal
    (_clear); a kind that finds no clear place in 20 draws is left out."""
    obstacles = []
    for _ in range(count):
        kind = str(rng.choice(["sphere", "box", "capsule", "plane"]))
        for _attempt in range(20):
            c = p0 + rng.uniform(0.3, 0.7) * (p_goal - p0) + rng.normal(scale=0.08, size=3)
            size = float(rng.uniform(0.04, 0.1))
            if kind == "sphere":
                shape = {"kind": "sphere", "center": c.tolist(), "radius": size}
            elif kind == "box":
                axis = rng.normal(size=3)
                shape = {"kind": "box", "center": c.tolist(), "size": rng.uniform(0.05, 0.2, size=3).tolist(),
                         "rotation": _rotation(axis, float(rng.uniform(0, np.pi))).tolist()}
            elif kind == "capsule":
                d = rng.normal(size=3)
                d *= rng.uniform(0.05, 0.15) / np.linalg.norm(d)
                shape = {"kind": "capsule", "a": (c - d).tolist(), "b": (c + d).tolist(), "radius": size}
            else:  # a table top below the start's lowest link sphere and the goal
                height = min(float(np.min(centres0[:, 2] - radii)), float(p_goal[2]) - 0.1) - rng.uniform(0.02, 0.1)
                shape = {"kind": "plane", "normal": [0.0, 0.0, 1.0], "offset": height}
            if _clear(shape, centres0, radii, p_goal):
                obstacles.append(shape)
                break
    return obstacles


def _rotation(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _clear(shape_dict, centres0, radii, p_goal, margin: float = 0.02) -> bool:
    """The obstacle keeps 2 cm from every link sphere at the start and from the goal point (+ the
    largest link radius)."""
    from toolkit.problem.shapes import shape

    obstacle = shape(shape_dict)
    d0 = min(obstacle.signed_distance(c) - r for c, r in zip(centres0, radii))
    return d0 > margin and obstacle.signed_distance(p_goal) > float(np.max(radii)) + margin



@dataclass
class DynamicsCase(_Drawn):
    """A case of the "dynamics" family: a second-order reach, x = (q, v), at the torque level (u = tau, ABA)
    or the acceleration level (u = qdd), stated with terms (the weights in ``weights``, drawn over two or
    more decades)."""

    level: str = "torque"                 # "torque" or "acceleration"
    v0: np.ndarray | None = None          # the start velocity (zeros: at rest)
    limits: str = "model"                 # "model" (windows, velocities, efforts), "efforts" (torque level), "none"
    windows: dict = field(default_factory=dict)    # extra joint windows (drawn to bind)
    obstacles: list = field(default_factory=list)  # shape dicts
    floor: float | None = None            # an own constraint: the end effector above this height (m)
    control_term: str = "control"         # "control" (u) or "gravity_compensation" (tau - g(q))
    weights: dict = field(default_factory=dict)    # goal_terminal, goal_running, state, control, velocity_terminal
    start: str = "home"

    def describe(self) -> dict:
        return {"family": "dynamics", "seed": self.seed, "index": self.index, "robot": self.robot, "N": self.N,
                "dt": self.dt, "level": self.level, "start": self.start, "q0": self.q0.tolist(),
                "v0": self.v0.tolist(), "moving": bool(np.any(self.v0 != 0)), "goal": self.goal.tolist(),
                "limits": self.limits, "windows": {k: list(v) for k, v in self.windows.items()},
                "obstacles": self.obstacles, "floor": self.floor, "control_term": self.control_term,
                "weights": self.weights}

    def problem(self):
        from toolkit import Problem, terms

        robot = _robot(self.robot)
        nq, w = robot.nq, self.weights
        switches = {"model": {}, "none": dict(model_limits=False, velocity_limits=False, effort_limits=False),
                    "efforts": dict(model_limits=False, velocity_limits=False, effort_limits=True)}[self.limits]
        pb = Problem(robot, T=self.N * self.dt, dt=self.dt, q0=self.q0, v0=self.v0, dynamics=self.level,
                     joint_limits=self.windows, obstacles=self.obstacles, **switches)
        pb.add_cost(terms.ee_position(self.goal), weight=w["goal_terminal"], stage="terminal")
        if w["goal_running"]:
            pb.add_cost(terms.ee_position(self.goal), weight=w["goal_running"])
        pb.add_cost(terms.state(self.rest_target()), weight=w["state"])
        control = terms.gravity_compensation() if self.control_term == "gravity_compensation" else terms.control()
        pb.add_cost(control, weight=w["control"])
        if w["velocity_terminal"]:
            pb.add_cost(lambda x: x[nq:2 * nq], weight=w["velocity_terminal"], stage="terminal",
                        name="terminal_velocity")
        if self.floor is not None:
            fk = robot.fk()
            pb.add_constraint(lambda x, floor: fk(x[:nq])[0][2] - floor, lower=0.0, name="ee_above",
                              params={"floor": self.floor})
        return pb

    def rest_target(self) -> np.ndarray:
        """The state term's target: the start configuration at rest, (q0, 0)."""
        return np.r_[self.q0, np.zeros(self.q0.size)]

    def crocoddyl_terms(self) -> list[dict]:
        """The cost as toolkit.crocoddyl_statement builds it with Crocoddyl's residual models (the same
        1/2 w ||r||^2, running terms times dt)."""
        nq, w = self.q0.size, self.weights
        out = [{"kind": "frame_translation", "weight": w["goal_terminal"], "stage": "terminal", "target": self.goal},
               {"kind": "state", "weight": w["state"], "stage": "running", "target": self.rest_target()},
               {"kind": "control_grav" if self.control_term == "gravity_compensation" else "control",
                "weight": w["control"], "stage": "running"}]
        if w["goal_running"]:
            out.append({"kind": "frame_translation", "weight": w["goal_running"], "stage": "running",
                        "target": self.goal})
        if w["velocity_terminal"]:  # x - 0 weighted on its velocity entries alone: r = v
            out.append({"kind": "state", "weight": w["velocity_terminal"], "stage": "terminal",
                        "target": np.zeros(2 * nq), "activation": np.r_[np.zeros(nq), np.ones(nq)]})
        return out

    def crocoddyl_refusal(self, constrained: bool) -> str | None:
        """Why Crocoddyl cannot state this case, None if it can: FDDP / BoxFDDP (``constrained`` False)
        take no state bounds, only BoxFDDP's control box; CSQP (True) takes state and control bounds as
        constraints and is run where the case has some. Neither states the acceleration level (its
        action models' control is a torque), obstacles or the floor, nor, here, continuous joints (their
        configuration is (cos, sin), the residual x - x_target no plain difference)."""
        if self.level != "torque":
            return "acceleration level"
        if _robot(self.robot).continuous.any():
            return "continuous joints"
        if self.obstacles or self.floor is not None:
            return "obstacles or an own constraint"
        bounded = self.limits == "model" or bool(self.windows)
        if not constrained and bounded:
            return "state bounds"
        if constrained and not (bounded or self.limits == "efforts"):
            return "no bounds"
        return None


def _log_uniform(rng, low: float, high: float) -> float:
    return float(10 ** rng.uniform(math.log10(low), math.log10(high)))


def make_dynamics_case(seed: int, index: int) -> DynamicsCase:
    """Case ``index`` of the "dynamics" family (its own generator: [seed, index, 3]): a robot in turn, the
    torque level (60 %) or the acceleration level, T uniform in 0.3-2 s, dt log-uniform in 1-20 ms (N at
    most N_MAX), a start at home or random in the middle 80 % of each model window, at rest or (50 %)
    moving at up to 30 % of the velocity limits, the end-effector goal of a random configuration; the
    model's limits (windows, velocities, at the torque level efforts), the efforts alone (torque level)
    or none; sometimes 1-2 extra windows that exclude the goal configuration's joint value (they bind),
    0-2 obstacles of the four kinds near the straight path (30 %), the end effector held above a height
    (20 %). Weights, log-uniform: terminal position 1e2-1e4, running position 1e-2-1 (half the cases),
    state (toward (q0, 0)) 1e-3-1e-1, control or gravity compensation 1e-3-1e-1, terminal velocity
    1e-1-1e1 (half the cases)."""
    from toolkit.problem.geometry import default_link_spheres

    rng = np.random.default_rng([seed, index, 3])
    name = ROBOTS[index % len(ROBOTS)]
    robot = _robot(name)
    level = "torque" if rng.random() < 0.6 else "acceleration"
    T, dt = float(rng.uniform(0.3, 2.0)), _log_uniform(rng, 1e-3, 2e-2)
    N = min(int(round(T / dt)), N_MAX)
    dt = T / N
    start = "home" if rng.random() < 0.5 else "random"
    if start == "home":
        q0 = robot.home.copy()
    else:
        lo = np.where(np.isfinite(robot.lower), robot.lower, robot.home - np.pi)
        hi = np.where(np.isfinite(robot.upper), robot.upper, robot.home + np.pi)
        q0 = lo + (hi - lo) * rng.uniform(0.1, 0.9, size=robot.nq)
    v_scale = np.where(np.isfinite(robot.velocity_limit) & (robot.velocity_limit > 0), robot.velocity_limit, 1.0)
    v0 = rng.uniform(-0.3, 0.3, size=robot.nq) * v_scale if rng.random() < 0.5 else np.zeros(robot.nq)
    q_target = _random_configuration(rng, robot, q0)
    goal = _ee(robot, q_target)
    limit_kinds = ("model", "efforts", "none") if level == "torque" else ("model", "none")
    limits = str(rng.choice(limit_kinds))
    windows = {}
    if rng.random() < 0.3:  # the joints that move most toward the goal configuration, held short of it
        for j in np.argsort(-np.abs(q_target - q0))[:int(rng.integers(1, 3))]:
            toward = float(np.sign(q_target[j] - q0[j]) or 1.0)
            near = rng.uniform(0.05, max(0.06, 0.5 * abs(q_target[j] - q0[j])))
            far = rng.uniform(0.1, 1.0)
            lo_j, hi_j = (q0[j] - far, q0[j] + near) if toward > 0 else (q0[j] - near, q0[j] + far)
            windows[robot.joint_names[j]] = (float(lo_j), float(hi_j))
    obstacles = []
    links = default_link_spheres(robot)
    centres0 = _link_centres(robot, links, q0)
    radii = np.array([l.radius for l in links])
    p0 = _ee(robot, q0)
    if rng.random() < 0.3:
        obstacles = _draw_obstacles(rng, int(rng.integers(1, 3)), centres0, radii, p0, goal)
    floor = float(min(p0[2], goal[2]) - rng.uniform(0.0, 0.05)) if rng.random() < 0.2 else None
    control_term = "gravity_compensation" if level == "torque" and rng.random() < 0.5 else "control"
    weights = {"goal_terminal": _log_uniform(rng, 1e2, 1e4),
               "goal_running": _log_uniform(rng, 1e-2, 1.0) if rng.random() < 0.5 else 0.0,
               "state": _log_uniform(rng, 1e-3, 1e-1),
               "control": _log_uniform(rng, 1e-3, 1e-1),
               "velocity_terminal": _log_uniform(rng, 1e-1, 1e1) if rng.random() < 0.5 else 0.0}
    return DynamicsCase(seed, index, name, N, dt, q0, goal, level, v0, limits, windows, obstacles, floor,
                        control_term, weights, start)


FAMILIES = {"reach": make_case, "statement": make_statement_case, "dynamics": make_dynamics_case}
"""Case generators: "reach" (the paper's problem, random windows and spheres), "statement"
(problems stated with terms and the four obstacle shapes) and "dynamics" (second-order reaches at
the torque and the acceleration level)."""


def _ee(robot, q) -> np.ndarray:
    return np.array(robot.fk()(q)[0]).ravel()


def _link_centres(robot, links, q) -> np.ndarray:
    out = []
    for s in links:
        p, R = robot.fk(s.frame)(q)
        out.append(np.array(p).ravel() + np.array(R) @ s.offset)
    return np.array(out)


def _finite(*values) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def run_case(seed: int, index: int, numpy_every: int = 10, polish: bool = True, options: dict | None = None,
             backend: str = "c", family: str = "reach", crocoddyl: bool = True) -> dict:
    """Solve one case (of ``family``, FAMILIES) by the planner and by Ipopt; the record of the table and the JSON.

    ``crocoddyl``: in the dynamics family, also compare with Crocoddyl's solvers where crocoddyl
    imports (_against_crocoddyl)."""
    import toolkit
    from toolkit.reference import solve_ipopt

    case = FAMILIES[family](seed, index)
    record = {"case": case.describe()}
    try:
        problem = case.problem()
    except ValueError as err:  # a statement the toolkit refuses, with its reason
        record["refused"] = str(err)
        return record
    record["nc"] = problem.nc
    t0 = time.perf_counter()
    try:
        planner = toolkit.solve(problem, method="optimal-adapt", backend=backend, **(options or {}))
    except Exception as err:  # noqa: BLE001 - the harness reports every failure as data
        record["planner_error"] = f"{type(err).__name__}: {err}"
        record["traceback"] = traceback.format_exc()
        return record
    record["planner_wall_s"] = time.perf_counter() - t0
    record["joint_goal"] = problem.joint_goal_info
    solved = planner.problem
    record["judge"] = _judged(solved, planner.xs)
    record["planner"] = _summary(planner)
    ipopt = solve_ipopt(solved, warm_start=planner.reference)
    record["ipopt"] = _summary(ipopt)
    record["cost_gap"] = (planner.cost - ipopt.cost) / max(abs(ipopt.cost), 1e-12)
    record["max_state_diff"] = float(np.max(np.abs(planner.xs - ipopt.xs)))
    if polish and (planner.stationary or not same_optimum(record)):
        record.update(_stationarity(solved, planner.xs, planner.us, planner.cost))
    if numpy_every and index % numpy_every == 0 and backend != "python":
        reference = toolkit.solve(problem, method="optimal-adapt", backend="python", **(options or {}))
        record["numpy"] = _summary(reference)
        record["c_vs_numpy"] = {
            "cost_rel": abs(reference.cost - planner.cost) / max(abs(planner.cost), 1e-12),
            "max_state_diff": float(np.max(np.abs(reference.xs - planner.xs))),
            "same_status": reference.status == planner.status,
            "same_iterations": reference.iterations == planner.iterations}
    if family == "dynamics" and crocoddyl:
        _against_crocoddyl(case, solved, planner, record, polish)
    return record


def _judged(problem, xs) -> dict:
    """coal's judgement of the plan (every stage: the URDF's collision geometry against the obstacles and
    the robot's own links; the link spheres for the bundled Fetch), beside the rows' max violation."""
    from toolkit.collision import judge

    report = judge(problem.robot, problem.obstacles, np.asarray(xs)[:, :problem.nq])
    return {k: v for k, v in report.to_json().items() if k not in ("note", "robot", "judge")}


def _stationarity(problem, xs, us, cost: float, key: str = "") -> dict:
    """Ipopt from (xs, us) inside POLISH_RADIUS, and what it says: the record's entries "polish",
    "polish_drop" (relative), "polish_state_diff" and "stationary", each name prefixed by ``key``."""
    from toolkit.reference import solve_ipopt

    polished = solve_ipopt(problem, warm_start=(xs, us), options=POLISH_OPTIONS, trust_radius=POLISH_RADIUS)
    out = {"polish": _summary(polished), "polish_drop": (cost - polished.cost) / max(abs(cost), 1e-12),
           "polish_state_diff": float(np.max(np.abs(np.asarray(xs) - polished.xs)))}
    out["stationary"] = stationary(cost, out["polish"], out["polish_state_diff"])
    return {key + k: v for k, v in out.items()}


def same_optimum(record: dict) -> bool:
    """The planner's cost is Ipopt's (or below): within GAP_TOL relative (reach, statement) or within
    DYNAMICS_GAP_TOL (1 + |J|) (dynamics)."""
    if record["case"].get("family") == "dynamics":
        return _scaled_gap(record["planner"]["cost"], record["ipopt"]["cost"]) <= DYNAMICS_GAP_TOL
    return record["cost_gap"] <= GAP_TOL


def _scaled_gap(cost: float, other: float) -> float:
    """(cost - other) / (1 + |other|): the dynamics family's measure of one cost above another."""
    return (cost - other) / (1 + abs(other))


def _against_crocoddyl(case, problem, planner, record: dict, polish: bool) -> None:
    """Where crocoddyl imports (the bench extra): the planner against FDDP / BoxFDDP (no state bounds) and
    against CSQP (state and control bounds as constraints) on the same statement, each from the planner's
    initial path (as Ipopt). Into ``record["crocoddyl"]`` / ``record["csqp"]``: the other solver's status,
    iterations, cost, time and largest row violation (toolkit's rows), the cross-costs (Crocoddyl's cost
    of our trajectory against ours, ours of its against its own, both relative to 1 + |J|), its
    rollout's distance from its states, the scaled gap (ours - its) / (1 + |its|), and, where the two
    end more than DYNAMICS_GAP_TOL apart, which end point is stationary (Ipopt from each in the box)."""
    try:
        from toolkit import crocoddyl_statement
        from toolkit.bench_crocoddyl import cost_of, rollout
    except ImportError:  # the default venv: Ipopt alone
        return
    robot = _robot(case.robot)
    for key, constrained in (("crocoddyl", False), ("csqp", True)):
        why = case.crocoddyl_refusal(constrained)
        if why is not None:
            record[key] = {"refused": why}
            continue
        u_limit = problem.control_limit if np.isfinite(problem.control_limit).any() else None
        x_bounds = None
        if constrained and (np.isfinite(problem.lower).any() or np.isfinite(problem.velocity_limit).any()):
            x_bounds = (np.r_[problem.lower, -problem.velocity_limit], np.r_[problem.upper, problem.velocity_limit])
        statement = crocoddyl_statement.build(robot, problem.N, problem.dt, problem.x0, case.crocoddyl_terms(),
                                              u_limit=u_limit, x_bounds=x_bounds, constrained=constrained)
        try:
            if constrained:
                other = crocoddyl_statement.solve_csqp(statement, planner.reference)
            else:
                other = crocoddyl_statement.solve_fddp(statement, planner.reference, box=u_limit is not None)
        except Exception as err:  # noqa: BLE001 - a solver that raises is a finding, not a harness error
            record[key] = {"error": f"{type(err).__name__}: {err}"}
            continue
        ours_by_it = cost_of(statement, planner.xs, planner.us)
        its_by_us = problem.cost(other.xs, other.us)
        entry = {"solver": other.solver, "converged": other.converged, "iterations": other.iterations,
                 "cost": other.cost, "time_s": other.wall_time, "cpu_time_s": other.cpu_time,
                 "max_violation": float(problem.max_violation(other.xs, other.us)),
                 "nan": not (np.all(np.isfinite(other.xs)) and np.all(np.isfinite(other.us))),
                 "its_cost_of_ours": _scaled_gap(ours_by_it, planner.cost),
                 "our_cost_of_its": _scaled_gap(its_by_us, other.cost),
                 "rollout_gap": float(np.max(np.abs(rollout(statement, other.us) - other.xs))),
                 "gap": _scaled_gap(planner.cost, other.cost)}
        if polish and abs(entry["gap"]) > DYNAMICS_GAP_TOL and not entry["nan"]:
            if "stationary" not in record:
                record.update(_stationarity(problem, planner.xs, planner.us, planner.cost))
            entry["ours_stationary"] = record["stationary"]
            entry.update(_stationarity(problem, other.xs, other.us, other.cost, key="its_"))
        record[key] = entry


def stationary(cost: float, polish: dict, moved: float) -> bool:
    """Ipopt from the planner's solution within POLISH_RADIUS (``polish``, its record entry; ``moved``
    its largest state change) converged and lowered ``cost`` by at most POLISH_TOL (1 + |cost|), and
    a lower cost lies inside the box (at its edge the descent goes on beyond it; a higher cost at the
    edge is Ipopt restoring a row the planner holds within its tolerance)."""
    drop = cost - polish["cost"]
    inside = moved < POLISH_RADIUS - 1e-6
    return polish["status"] in STATIONARY and drop <= POLISH_TOL * (1 + abs(cost)) and (inside or drop <= 0)


def _summary(result) -> dict:
    out = {"status": result.status, "iterations": result.iterations, "cost": float(result.cost),
           "max_violation": float(result.max_violation), "ee_error": float(result.ee_error),
           "solve_time_s": float(result.solve_time), "restarted": "restart" in result.info,
           "nan": not (np.all(np.isfinite(result.xs)) and np.all(np.isfinite(result.us))
                       and _finite(float(result.cost)))}
    return out


def summarise(records: list[dict]) -> dict:
    """The acceptance counts of the issue over the records."""
    solved = [r for r in records if "planner" in r]
    # converged: stationary, whether or not the goal is reached (goal_not_reached, toolkit.outcome)
    both = [r for r in solved if r["ipopt"]["status"] in STATIONARY]
    converged = [r for r in both if r["planner"]["status"] in STATIONARY]
    # at or below Ipopt's cost, and feasible: a cost below Ipopt's that violates a row is no success
    within = [r for r in both if same_optimum(r) and r["planner"]["max_violation"] <= FEASIBLE_TOL]
    above = [r for r in both if not same_optimum(r)]
    bad_converged = [r["case"]["index"] for r in solved if r["planner"]["status"] in STATIONARY
                     and (r["planner"]["max_violation"] > FEASIBLE_TOL or r.get("stationary") is False)]
    numpy = [r for r in solved if "numpy" in r]
    agree = [r for r in numpy if r["c_vs_numpy"]["same_status"]
             and (r["planner"]["status"] not in STATIONARY or r["c_vs_numpy"]["cost_rel"] <= AGREE_TOL)]
    statuses: dict = {}
    for r in solved:
        statuses[r["planner"]["status"]] = statuses.get(r["planner"]["status"], 0) + 1
    return {
        "cases": len(records), "refused": sum("refused" in r for r in records),
        "errors": [r["case"]["index"] for r in records if "planner_error" in r or "harness_error" in r],
        "planner_statuses": statuses,
        "ipopt_converged": len(both),
        "planner_converged_where_ipopt_converged": len(converged),
        "converged_rate": len(converged) / len(both) if both else float("nan"),
        "cost_within_gap_tol": len(within),
        "within_rate": len(within) / len(both) if both else float("nan"),
        "above_ipopt": [{"index": r["case"]["index"], "gap": r["cost_gap"], "stationary": r.get("stationary"),
                         "status": r["planner"]["status"],
                         **({"scaled_gap": _scaled_gap(r["planner"]["cost"], r["ipopt"]["cost"])}
                            if r["case"].get("family") == "dynamics" else {})} for r in above],
        "converged_but_infeasible_or_not_stationary": bad_converged,
        "restarted": [r["case"]["index"] for r in solved if r["planner"].get("restarted")],
        "nan": sum(r["planner"]["nan"] for r in solved),
        "numpy_cases": len(numpy), "numpy_agree": len(agree),
        "numpy_disagree": [r["case"]["index"] for r in numpy if r not in agree],
        # coal's judgement of the converged plans (toolkit.collision): the cases it finds in collision, per geometry
        "judged_in_collision": {g: [r["case"]["index"] for r in solved if r.get("judge", {}).get("geometry") == g
                                    and r["planner"]["status"] in STATIONARY and r["judge"]["collided"]]
                                for g in ("urdf", "spheres")},
        "median_planner_time_s": float(np.median([r["planner"]["solve_time_s"] for r in solved])) if solved else None,
        "median_ipopt_time_s": float(np.median([r["ipopt"]["solve_time_s"] for r in solved])) if solved else None,
        "faster_than_ipopt": sum(r["planner"]["solve_time_s"] < r["ipopt"]["solve_time_s"] for r in solved),
        **_dynamics_summary(records),
    }


def _dynamics_summary(records: list[dict]) -> dict:
    """The dynamics family's extra counts: the tolerance, the counts by level, and the comparisons with
    Crocoddyl's solvers where they ran (none: an empty dict, the other families' summary unchanged)."""
    dynamics = [r for r in records if r["case"].get("family") == "dynamics"]
    if not dynamics:
        return {}
    out: dict = {"gap_test": f"planner cost - Ipopt's <= {DYNAMICS_GAP_TOL:g} (1 + |J_ipopt|)"}
    for level in ("torque", "acceleration"):
        part = [r for r in dynamics if r["case"]["level"] == level]
        solved = [r for r in part if "planner" in r]
        both = [r for r in solved if r["ipopt"]["status"] in STATIONARY]
        out[level] = {"cases": len(part), "ipopt_converged": len(both),
                      "planner_converged": sum(r["planner"]["status"] in STATIONARY for r in both),
                      "within": sum(same_optimum(r) and r["planner"]["max_violation"] <= FEASIBLE_TOL for r in both),
                      "converged_not_stationary": [r["case"]["index"] for r in solved if r["planner"]["status"]
                                                   in STATIONARY and r.get("stationary") is False],
                      "median_planner_time_s": float(np.median([r["planner"]["solve_time_s"] for r in solved]))
                      if solved else None,
                      "median_ipopt_time_s": float(np.median([r["ipopt"]["solve_time_s"] for r in solved]))
                      if solved else None}
    for key in ("crocoddyl", "csqp"):
        ran = [r for r in dynamics if isinstance(r.get(key), dict) and "cost" in r[key]]
        if not ran:
            continue
        gaps = [r[key]["gap"] for r in ran]
        apart = [r for r in ran if abs(r[key]["gap"]) > DYNAMICS_GAP_TOL]
        out[key] = {
            "cases": len(ran), "solvers": sorted({r[key]["solver"] for r in ran}),
            "errors": [r["case"]["index"] for r in dynamics if isinstance(r.get(key), dict) and "error" in r[key]],
            "its_converged": sum(r[key]["converged"] for r in ran),
            "ours_lower": sum(g < -DYNAMICS_GAP_TOL for g in gaps), "same": sum(abs(g) <= DYNAMICS_GAP_TOL for g in gaps),
            "ours_higher": sum(g > DYNAMICS_GAP_TOL for g in gaps),
            "largest_cross_cost_difference": max(max(abs(r[key]["its_cost_of_ours"]), abs(r[key]["our_cost_of_its"]))
                                                 for r in ran),
            "apart": [{"index": r["case"]["index"], "gap": r[key]["gap"], "ours_status": r["planner"]["status"],
                       "its_converged": r[key]["converged"], "ours_stationary": r[key].get("ours_stationary"),
                       "its_stationary": r[key].get("its_stationary"),
                       "its_max_violation": r[key]["max_violation"]} for r in apart],
            "median_time_ratio": float(np.median([r[key]["time_s"] / r["planner"]["solve_time_s"] for r in ran])),
            "median_its_time_s": float(np.median([r[key]["time_s"] for r in ran])),
            "median_our_time_s": float(np.median([r["planner"]["solve_time_s"] for r in ran]))}
    return out


HEADER = (f"{'case':>5} {'robot':<10}{'N':>4}{'dt':>6}{'win':>4}{'obs':>4} {'planner':<19}{'it':>4}"
          f"{'gap':>10}{'viol':>9}{'ee mm':>8}{'t ms':>9} {'ipopt':<11}{'t s':>6} {'stat':<5}{'numpy':<6}")


def row(r: dict) -> str:
    c = r["case"]
    head = f"{c['index']:>5} {c.get('robot', '?'):<10}"
    if "planner" not in r:
        what = r.get("refused") or r.get("planner_error") or r.get("harness_error")
        return head + f"  -- {what}"
    p, i = r["planner"], r["ipopt"]
    stat = {True: "yes", False: "NO", None: "-"}[r.get("stationary")]
    numpy = "-" if "numpy" not in r else ("same" if r["c_vs_numpy"]["same_status"]
                                          and r["c_vs_numpy"]["cost_rel"] <= 1e-6 else "DIFF")
    status = p["status"] + ("*" if p.get("restarted") else "")  # * : from the other initial path
    if c.get("family") == "dynamics":  # the level (t / a), the limits (m / e / -) and a moving start (v)
        status = f"{c['level'][0]}{'me-'[('model', 'efforts', 'none').index(c['limits'])]}" \
                 f"{'v' if c['moving'] else ' '} " + status
    return (head + f"{c['N']:>4}{c['dt']:>6.3f}{len(c.get('windows', {})):>4}{len(c.get('spheres', c.get('obstacles', []))):>4} {status:<19}"
            f"{p['iterations']:>4}{r['cost_gap']:>10.1e}{p['max_violation']:>9.1e}{1e3 * p['ee_error']:>8.2f}"
            f"{1e3 * p['solve_time_s']:>9.1f} {i['status']:<11}{i['solve_time_s']:>6.2f} {stat:<5}{numpy:<6}")


def _crocoddyl_importable() -> bool:
    try:
        import toolkit.crocoddyl_statement  # noqa: F401
    except ImportError:
        return False
    return True


def _case_key(record: dict) -> tuple:
    """A case's key from its record or its failure line (both have "case": {"index": ...})."""
    return (int(record["case"]["index"]),)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--case", type=int, action="append", default=None, help="replay these cases only")
    parser.add_argument("--workers", type=int, default=1, help="worker processes of the local Dask cluster")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="a Dask scheduler, e.g. tcp://HOST:8786 (default: a local cluster of --workers)")
    parser.add_argument("--numpy-every", type=int, default=10, help="every k-th case also by NumPy (0: none)")
    parser.add_argument("--no-polish", action="store_true", help="skip Ipopt from the planner's solution")
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="planner option")
    parser.add_argument("--backend", default="c", choices=("c", "python"), help="the planner's backend")
    parser.add_argument("--family", default="reach", choices=tuple(FAMILIES),
                        help="reach: the paper's problem with random windows and spheres; statement: problems "
                             "stated with terms (pose goals, via-points, a height constraint) and the four shapes; "
                             "dynamics: second-order reaches (torque and acceleration level), also against "
                             "Crocoddyl's FDDP / BoxFDDP and CSQP where crocoddyl imports")
    parser.add_argument("--out", default=None, help="JSON path (default validation/results/fuzz_<seed>.json; "
                                                    "a --case replay writes only to an --out given)")
    args = parser.parse_args(argv)
    from toolkit.planner.ilqr import ILQROptions
    from toolkit.problem.registry import parse_overrides
    from toolkit.reproduce.engine import run_tasks
    from toolkit.reproduce.journal import Journal

    try:  # checked once here, not as an error in every case
        options = parse_overrides(args.option)
        ILQROptions.from_options(options)
    except (TypeError, ValueError) as err:
        parser.error(f"--option: {err}")
    indices = args.case if args.case is not None else list(range(args.cases))
    if args.seed < 0 or min(indices, default=0) < 0 or args.cases < 1:
        parser.error("--seed, --case and --cases must be non-negative (--cases at least 1)")
    if args.workers < 1:
        parser.error(f"--workers must be at least 1, got {args.workers}")
    stem = f"fuzz_{args.seed}" if args.family == "reach" else f"fuzz_{args.family}_{args.seed}"
    out = Path(args.out) if args.out else Path(__file__).parent / "results" / f"{stem}.json"
    settings = {"seed": args.seed, "family": args.family, "options": options, "backend": args.backend,
                "numpy_every": args.numpy_every, "polish": not args.no_polish}
    if args.family == "dynamics":  # its records hold the Crocoddyl comparisons where crocoddyl imports (here)
        settings["crocoddyl"] = _crocoddyl_importable()
    journal = None
    if args.case is None or args.out:  # a replay does not touch the seed's results unless told where to write
        out.parent.mkdir(parents=True, exist_ok=True)
        try:
            journal = Journal(out.with_suffix(".jsonl"), out.with_suffix(".run.json"), settings, key=_case_key,
                              field="record", noun="cases")
        except ValueError as err:
            parser.error(str(err))
    wanted = [(k,) for k in indices]
    tasks = [dict(seed=args.seed, index=k, numpy_every=args.numpy_every, polish=not args.no_polish, options=options,
                  backend=args.backend, family=args.family)
             for (k,) in wanted if journal is None or not journal.done((k,))]
    records: dict[tuple, dict] = {}
    failures: dict[tuple, dict] = {}  # raised, as harness errors with the worker's traceback

    def arrived(task, record):
        records[_case_key(record)] = record
        if journal is not None:
            journal.add(record)
        print(row(record), flush=True)

    def failed(task, error):
        identity = {"case": {"seed": task["seed"], "index": task["index"]}}
        if journal is not None:
            journal.add_failure(identity, error)
        failures[_case_key(identity)] = {**identity, "harness_error": error.error, "traceback": error.traceback}
        print(row(failures[_case_key(identity)]), flush=True)

    if journal is not None:
        journal.begin(len(wanted), len(wanted) - len(tasks))
        if len(tasks) < len(wanted):
            print(f"{out.with_suffix('.jsonl')}: {len(wanted) - len(tasks)} of {len(wanted)} cases already there, "
                  f"running the other {len(tasks)}", flush=True)
    if __name__ != "__main__":  # imported (the tests): its functions go to the workers by value, as from a script
        import cloudpickle

        cloudpickle.register_pickle_by_value(sys.modules[__name__])
    print(HEADER, flush=True)
    t0 = time.perf_counter()
    run_tasks(run_case, tasks, arrived, failed, workers=args.workers, scheduler=args.scheduler)
    if journal is not None:
        journal.end()
        records = {**journal.results, **records}
        for key in wanted:
            failure = journal.failure(key)
            if failure is not None:
                failures[key] = {"case": failure["case"], "harness_error": failure["error"],
                                 "traceback": failure["traceback"], "attempts": failure["attempts"]}
    ordered = [records[key] if key in records else failures[key] for key in wanted]
    summary = summarise(ordered)
    summary["wall_time_s"] = time.perf_counter() - t0
    print(json.dumps(summary, indent=1))
    if journal is not None:
        out.write_text(json.dumps({"seed": args.seed, "family": args.family, "options": options, "summary": summary,
                                   "cases": ordered},
                                  indent=1, default=float))
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
