"""The paper's two experiments (Sec. V): seeded end-effector goals, five methods, executed in simulation,
in free space or in a scene (:mod:`toolkit.scene`: a table and a shelf in front of the robot).

Every plan is executed on the arm's forward dynamics (:func:`toolkit.simulate.execute`, 1 ms, URDF
damping plus Coulomb friction, effort limits) by the same tracking controller, then held at its last
point for ``HOLD`` s. Metrics, on the *executed* end-effector trajectory p(t), goal g:

- RMSE = sqrt(mean_k ||p(t_k) - g||^2) over the whole execution (the paper's "RMSE for the end
  effector"; its values of 0.1-0.2 m can only be a trajectory average, not a final error);
- final error = ||p(t_end) - g||;
- reached: final error <= ``GOAL_TOLERANCE`` (toolkit.outcome's, the one goal tolerance: the plan's
  own goal check uses it too) and the plan not ``goal_not_reached``; constraints kept: every tightened window holds on the
  executed joints to ``WINDOW_TOLERANCE`` (tracking error allowance);
- collided (scene only): some link sphere of the *executed* trajectory enters some obstacle by more
  than ``COLLISION_TOLERANCE`` (the default link spheres, the rows RRT and EST read, evaluated on
  every 1 ms sample of the execution, not only on the plan; the optimal methods plan with padded
  spheres, ``SETTINGS``, whose rows are these less the padding);
- judged by coal (``judge_*``, alongside the count above, not part of success): coal's exact distance
  between the robot's URDF collision geometry and the obstacles and its own links on every 1 ms
  sample of the execution (:mod:`toolkit.collision`; ``JUDGE_STRIDE``). The bundled Fetch has no
  collision geometry: it is judged on the default link spheres (``judge_geometry`` "spheres"), which
  cross-checks the count with coal's distances (0.06 ms a sample, 0.4 s a 6 s execution);
- completion / success = reached and constraints kept and not collided;
- time-to-goal: the first time after which ||p - g|| stays <= GOAL_TOLERANCE (the execution length
  if never); total time = planning time + time-to-goal. For RRT/EST the planning time is OMPL's
  wall time (the time limit included when it is hit), and execution starts after it, as in the paper.

Methods in a scene: Optimal-Adapt and Optimal-LQR plan with the obstacle rows; Adapt is the paper's
(its law knows no constraint: its collisions are counted, not avoided); RRT and EST check every state
against the same link spheres and obstacles (:mod:`toolkit.sampling.ompl_planner`).

The optimal methods use the potential-field mode ("field", the paper's literal reading) by default:
its fixed point keeps a band rho_0 inside a window (0.02 rad) or away from an obstacle, which absorbs
the tracking error of the executed motion; "pin" plans on the boundary itself. Per-scene settings
(the band, the sampling planners' limit and margin, and in the shelf scene the optimal methods' joint
goal inside the window, the plans' velocity limits from the drives and the padded link spheres) are
in ``SETTINGS`` (see its comment).
"""

from __future__ import annotations

import functools
import time
from dataclasses import asdict, dataclass, fields

import numpy as np

from .. import outcome
from .. import scene as scenes
from ..methods import plan
from ..problem import Problem
from ..result import GOAL_NOT_REACHED
from ..robot import Robot

METHODS = ("optimal-adapt", "optimal-lqr", "adapt", "rrt", "est")
EXPERIMENTS = ("unconstrained", "constrained")
EXAMPLE_GOAL = scenes.EXAMPLE_GOAL
GOAL_TOLERANCE = outcome.GOAL_TOLERANCE  # m: the plans' goal check (Result status goal_not_reached) too
WINDOW_TOLERANCE = 0.01     # rad: allowance for tracking error on the executed trajectory
COLLISION_TOLERANCE = 1e-4  # m: the solver's own tolerance on obstacle rows (ILQROptions.tol_obstacle)
WINDOW_HALF_WIDTH = 0.1     # rad: constrained experiment, window q0_j +- 0.1 (the paper's joint 1: +-0.1)
HOLD = 1.0                  # s of hold after the plan ends
JUDGE_STRIDE = 1            # every executed sample is judged by coal (0.06 ms each for the Fetch's spheres)
KEEP_GOALS = 3              # the executed trajectories of goals 0..2 are kept (figures, animation)
GOAL_BOX = scenes.FREE_GOAL_BOX

# Per scene: the optimal methods' options, the sampling planners' time limit (s) and clearance
# margin (a state is valid iff every row >= margin: m for obstacles, rad for windows).
# free: as first reproduced (5 s limit, no margin: OMPL always solves there within 0.1 s).
# shelf: the paper's sampling times reach 20 s, so 20 s is the limit. The band of the field mode is
# 2 cm from obstacles (the default 5 cm cannot hold at goals 2-3 cm from a board: the fixed point is
# pushed off the goal and the solve ends at max_iterations after 30-40 s, 1.6 cm short), and the
# sampling planners get the same 2 cm / 0.02 rad margin on their states, so that neither plans on
# the boundary that the executed motion's tracking error would cross. Their paths are timed with the
# trapezoid profile (rest to rest at each waypoint, 5 rad/s^2): the linear profile's velocity jumps
# give 0.08-0.27 rad of tracking error, which drove a link 2 cm into the table on the example goal
# (the trapezoid: 0.03 rad, 0.9 cm clear).
#
# The constrained experiment's joint goal ("joint_goal"): "unconstrained", the IK of the goal without
# the window, for every method (the Adapt row's law knows no constraint, and Optimal-Adapt refines
# that path); "windowed": the Adapt row keeps it, the other methods get the problem's own joint goal,
# the IK inside the window (what Problem gives any problem with windows): the optimal methods plan
# toward it, and RRT and EST take it where it is a valid state (inside the windows and clear by
# their margin), else solve their own IK inside the windows as they did from the unconstrained one.
# In the shelf scene, from an Adapt path toward a joint goal outside the window (goal 28 of seed 0:
# the shoulder pan 0.57 rad out of its +-0.1 rad window) through a board 7 cm deep, both optimal
# methods stopped after 2 iterations (line_search_failed, the restart from the other initial path
# too); toward the window's joint goal they reach the goal.
# The plans' velocity limits ("plan_velocity_reach_time"): None, the URDF limits; t, the limits at
# which the drives follow a velocity step within t s (toolkit.simulate.drive_velocity_limit). The
# kinematic plan may reverse a joint's velocity within a stage; Fetch's shoulder pan accelerates the
# extended arm at 6.2 rad/s^2 at most, so a plan that reverses it at its 1.256 rad/s limit saturates
# the drive: the executed pan fell 0.25-0.39 rad behind converged plans 2 cm clear of the boards and
# a wrist sphere entered a wall by 6-7 cm (shelf, seed 0, constrained goals 5 and 22). At 0.1 s
# (the pan at 0.62 rad/s) a converged plan still reversed the pan within a stage, the execution fell
# behind, overshot to twice the plan's speed catching up, and entered a wall by 7 mm (constrained
# goal 10); another overshot its window by 0.05 rad (goal 28). At 0.05 s the pan plans at 0.31 rad/s
# and the shoulder lift at 0.94 rad/s (a_1 = 18.9 rad/s^2 with gravity), and the upper arm roll and
# the elbow flex at 1.04 and 0.86 rad/s, what their accelerations may ask of the pan's drive (a plan
# that reversed the upper arm roll at 1.57 rad/s within two stages asked 96 N m of it and dragged it
# 0.08 rad off the plan, 5 mm into a board: constrained goal 26); the wrist keeps its URDF limits.
# The Adapt path of the optimal methods keeps these limits (methods.initial_path clips the
# Adapt model's velocity at them). Only the optimal methods get them: the Adapt row is the paper's,
# and RRT and EST time their paths with the trapezoid profile at 5 rad/s^2 and the URDF limits.
# The optimal methods' link spheres ("plan_padding", m): grown by it, so that their hard rows hold
# that far from the boards (the band rho_0_obstacle is then counted from the padded spheres: 1 cm
# there, 2 cm from the true ones, as before). In the field mode only rho >= 0 is hard: a converged
# plan toward a goal the window keeps out of reach (constrained goal 1, 7 cm short) passed 0.5 mm
# from the table top, and its execution 1.3 mm inside it. The trials' clearances are those of the
# true spheres (obstacle_clearance adds the padding back); RRT and EST and the Adapt row plan with the
# true spheres (the samplers' margin is 2 cm on them).
# free: as first reproduced (no executed collision or failed solve there to mend).
SETTINGS = {
    "free": {"options": {}, "sampling_budget": 5.0, "sampling_margin": 0.0, "sampling_profile": "linear",
             "joint_goal": "unconstrained", "plan_velocity_reach_time": None, "plan_padding": 0.0},
    "shelf": {"options": {"rho_0_obstacle": 0.01}, "sampling_budget": 20.0, "sampling_margin": 0.02,
              "sampling_profile": "trapezoid", "joint_goal": "windowed", "plan_velocity_reach_time": 0.05,
              "plan_padding": 0.01},
}


@dataclass
class Trial:
    experiment: str          # "unconstrained" or "constrained"
    goal_index: int
    goal: list
    method: str
    restricted_joint: int | None
    window: list | None
    status: str
    planning_time: float
    execution_time: float
    time_to_goal: float
    total_time: float
    rmse: float
    final_error: float
    window_violation: float
    reached: bool
    constraints_kept: bool
    success: bool
    plan_iterations: int
    scene: str = "free"
    min_clearance: float | None = None       # m, executed trajectory, over all link spheres and obstacles
    plan_min_clearance: float | None = None  # m, the plan's samples
    collided: bool = False
    sampling_states: int | None = None       # RRT/EST: vertices of the planner's tree
    sampling_solved: bool | None = None      # RRT/EST: OMPL found an exact solution within its limit
    judge_geometry: str | None = None        # coal's judgement of the execution: "urdf" or "spheres" (no geometry)
    judge_min_distance: float | None = None  # m, the smallest signed distance of any judged pair (None: no pair)
    judge_pairs_in_collision: list | None = None  # "part / other" of the pairs penetrating beyond the tolerance

    @property
    def key(self) -> tuple:
        return (self.experiment, self.goal_index, self.method)


def trial_key(experiment: str, goal_index: int, method: str) -> tuple:
    return (experiment, int(goal_index), method)


def make_goals(n: int, seed: int, robot: Robot | None = None, scene: str = "free") -> np.ndarray:
    """n seeded goals of ``scene``, the paper's example goal first (:func:`toolkit.scene.make_goals`)."""
    return scenes.make_goals(n, seed, scene, robot)


def restricted_joint(goal_index: int, nq: int = 7) -> int:
    """The joint restricted for goal ``goal_index`` in the constrained experiment: rotating over the
    joints, the example goal (0) gets the paper's joint 1 (shoulder pan)."""
    return goal_index % nq


OPTIMAL = ("optimal-adapt", "optimal-lqr")


@functools.lru_cache(maxsize=None)
def _drive_velocity_limit(reach_time: float) -> np.ndarray:
    from ..simulate import drive_velocity_limit

    limits = drive_velocity_limit(Robot.load("fetch"), reach_time)
    limits.flags.writeable = False
    return limits


def padded_link_spheres(robot, padding: float) -> list:
    """The default link spheres with their radii grown by ``padding`` (m): every obstacle row of a
    problem with them is the true clearance less ``padding`` (a row is distance - radius)."""
    from ..problem.geometry import LinkSphere, default_link_spheres

    return [LinkSphere(s.frame, s.offset, s.radius + padding) for s in default_link_spheres(robot)]


def padding_of(problem) -> float:
    """How much the problem's link spheres are grown over the default ones (0 for the default)."""
    from ..problem.geometry import default_link_spheres

    if not problem.link_spheres:
        return 0.0
    default = default_link_spheres(problem.robot)
    return float(problem.link_spheres[0].radius - default[0].radius)


def make_problem(goal, dt: float, restricted_joint: int | None = None, T: float = 5.0,
                 scene: str = "free", method: str | None = None) -> Problem:
    """The paper's problem in ``scene`` for ``method``; for the optimal methods with the scene's plan
    velocity limits and padded link spheres (SETTINGS). With a restricted joint, the joint goal is the IK of the goal without the
    restriction (in [BVJ] the adaptive law knows no constraint, so the Adapt path heads for it), for
    the Adapt row always and for the other methods where the scene's "joint_goal" is
    "unconstrained"; with "windowed" they get the problem's own joint goal, inside the window (as a
    problem stated by a user does)."""
    settings = SETTINGS[scenes.check(scene)]
    kwargs = {}
    if settings["plan_padding"] and method in OPTIMAL:
        kwargs["link_spheres"] = padded_link_spheres(Robot.load("fetch"), settings["plan_padding"])
    if settings["plan_velocity_reach_time"] and method in OPTIMAL:
        kwargs["velocity_limits"] = _drive_velocity_limit(settings["plan_velocity_reach_time"])
    if restricted_joint is None:
        return scenes.make_problem(goal, dt, scene, T=T, **kwargs)
    robot = Robot.load("fetch")
    q0 = robot.home[restricted_joint]
    limits = {robot.joint_names[restricted_joint]: (q0 - WINDOW_HALF_WIDTH, q0 + WINDOW_HALF_WIDTH)}
    if settings["joint_goal"] == "unconstrained" or method == "adapt":
        kwargs["q_goal"] = scenes.make_problem(goal, dt, scene, T=T, **kwargs).q_goal
    return scenes.make_problem(goal, dt, scene, T=T, joint_limits=limits, **kwargs)


def run_trial(experiment: str, goal_index: int, goal, method: str, dt: float, backend: str | None,
              restricted_joint: int | None, seed: int, keep_trajectories: bool = False,
              constraint_mode: str = "field", scene: str = "free"):
    """Plan one goal with one method, execute it, and measure. Returns (Trial, trajectories or None)."""
    from ..collision import judge
    from ..simulate import execute

    settings = SETTINGS[scenes.check(scene)]
    problem = make_problem(goal, dt, restricted_joint, scene=scene, method=method)
    t0 = time.perf_counter()
    states = solved = None
    if method in ("rrt", "est"):
        from ..sampling import plan_sampling

        sp = plan_sampling(problem, planner=method, time_budget=settings["sampling_budget"], seed=seed + goal_index,
                           clearance_margin=settings["sampling_margin"], profile=settings["sampling_profile"])
        xs, us, status, iterations = sp.xs, sp.us, sp.status, 0
        planning_time = sp.planning_time + sp.simplification_time
        states, solved = sp.n_states, bool(sp.solved)
    else:
        options = {} if backend is None else {"backend": backend}
        res = plan(problem, method, constraint_mode=constraint_mode, **settings["options"], **options)
        xs, us, status, iterations = res.xs, res.us, res.status, res.iterations
        planning_time = time.perf_counter() - t0
    run = execute(problem.robot, xs, us, problem.dt, extra_time=HOLD)
    dist = np.linalg.norm(run.ee - problem.goal, axis=1)
    outside = np.flatnonzero(dist > GOAL_TOLERANCE)
    # a plan that ends beyond the tolerance says so (goal_not_reached): its execution is not counted
    # reached even where the tracking error happens to carry it within the tolerance
    reached = dist[-1] <= GOAL_TOLERANCE and status != GOAL_NOT_REACHED
    time_to_goal = float(run.t[outside[-1] + 1]) if reached and outside.size else (0.0 if reached else float(run.t[-1]))
    window, violation = None, 0.0
    if restricted_joint is not None:
        j = restricted_joint
        window = [float(problem.lower[j]), float(problem.upper[j])]
        violation = run.window_violation(problem.lower, problem.upper)
    kept = violation <= WINDOW_TOLERANCE
    clearance, plan_clearance = obstacle_clearance(problem, run.q), obstacle_clearance(problem, xs)
    collided = clearance is not None and clearance < -COLLISION_TOLERANCE
    judged = judge(problem.robot, problem.obstacles, run.q, stride=JUDGE_STRIDE, tolerance=COLLISION_TOLERANCE)
    trial = Trial(experiment=experiment, goal_index=goal_index, goal=[float(v) for v in problem.goal], method=method,
                  restricted_joint=restricted_joint, window=window, status=str(status), planning_time=planning_time,
                  execution_time=float(run.t[-1]), time_to_goal=time_to_goal,
                  total_time=planning_time + time_to_goal, rmse=run.rmse_ee(problem.goal),
                  final_error=float(dist[-1]), window_violation=violation, reached=bool(reached),
                  constraints_kept=bool(kept), success=bool(reached and kept and not collided),
                  plan_iterations=int(iterations), scene=scene, min_clearance=clearance,
                  plan_min_clearance=plan_clearance, collided=bool(collided), sampling_states=states,
                  sampling_solved=solved, judge_geometry=judged.geometry, judge_min_distance=judged.min_distance,
                  judge_pairs_in_collision=[f"{p.a} / {p.b}" for p in judged.in_collision])
    traj = None
    if keep_trajectories:
        traj = {"t": run.t, "q": run.q, "ee": run.ee, "q_plan": run.q_plan, "planning_time": planning_time,
                "q_goal": problem.q_goal, "window": window, "joint_names": problem.robot.joint_names,
                "goal": problem.goal, "dt": dt, "scene": scene, "restricted_joint": restricted_joint}
    return trial, traj


def obstacle_clearance(problem: Problem, qs) -> float | None:
    """The smallest clearance (m) of the default link spheres from the obstacles over the
    configurations ``qs`` (K, nq): the problem's obstacle rows plus its padding; None without obstacles."""
    rows = np.array(problem.constraint_kinds) == "obstacle"
    if not rows.any():
        return None
    return float(np.min(problem.clearances(np.asarray(qs))[:, rows])) + padding_of(problem)


def summarise(trials: list[Trial], failed: list[dict] = ()) -> dict:
    """Per experiment and method: mean RMSE, completion %, mean total time and its STD, planning-time
    spread, collisions %, success RMSE over the trials that ran (``n``); ``failed``: how many of its
    trials raised instead (``failed``: their failure records, with "experiment" and "method"), counted
    apart from every rate. A method whose every trial failed has a row of ``n`` 0 and ``failed``."""
    out = {}
    for experiment in EXPERIMENTS:
        rows = {}
        for method in METHODS:
            ts = [t for t in trials if t.experiment == experiment and t.method == method]
            n_failed = sum(f["experiment"] == experiment and f["method"] == method for f in failed)
            if not ts:
                if n_failed:
                    rows[method] = {"n": 0, "failed": n_failed}
                continue
            ok = [t for t in ts if t.success]
            total = np.array([t.total_time for t in ts])
            planning = np.array([t.planning_time for t in ts])
            rows[method] = {
                "n": len(ts),
                "failed": n_failed,
                "rmse_m": float(np.mean([t.rmse for t in ts])),
                "completion_pct": 100.0 * len(ok) / len(ts),
                "mean_total_time_s": float(np.mean(total)),
                "std_total_time_s": float(np.std(total)),
                "mean_planning_time_s": float(np.mean(planning)),
                "min_planning_time_s": float(np.min(planning)),
                "max_planning_time_s": float(np.max(planning)),
                "rmse_successful_m": float(np.mean([t.rmse for t in ok])) if ok else float("nan"),
                "final_error_successful_m": float(np.mean([t.final_error for t in ok])) if ok else float("nan"),
                "constraints_kept_pct": 100.0 * np.mean([t.constraints_kept for t in ts]),
                "reached_pct": 100.0 * np.mean([t.reached for t in ts]),
                "collision_pct": 100.0 * np.mean([t.collided for t in ts]),
            }
            clear = [t.min_clearance for t in ts if t.min_clearance is not None]
            if clear:
                rows[method]["min_clearance_m"] = float(np.min(clear))
            judged = [t for t in ts if t.judge_min_distance is not None]
            if judged:  # coal's judgement, alongside the link spheres' count above
                rows[method]["judge_geometry"] = sorted({t.judge_geometry for t in judged})
                rows[method]["judge_collision_pct"] = 100.0 * np.mean([bool(t.judge_pairs_in_collision) for t in judged])
                rows[method]["judge_min_distance_m"] = float(np.min([t.judge_min_distance for t in judged]))
            solved = [t.sampling_solved for t in ts if t.sampling_solved is not None]
            if solved:
                rows[method]["sampling_solved_pct"] = 100.0 * float(np.mean(solved))
                rows[method]["mean_tree_states"] = float(np.mean([t.sampling_states or 0 for t in ts]))
        if rows:
            out[experiment] = rows
    return out


def trial_dict(trial: Trial) -> dict:
    return asdict(trial)


def trial_from_dict(data: dict) -> Trial:
    names = {f.name for f in fields(Trial)}
    return Trial(**{k: v for k, v in data.items() if k in names})
