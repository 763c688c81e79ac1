"""The paper's two experiments (Sec. V): 30 end-effector goals, five methods, executed in simulation.

Every plan is executed on the arm's forward dynamics (:func:`toolkit.simulate.execute`, 1 ms, URDF
damping plus Coulomb friction, effort limits) by the same tracking controller, then held at its last
point for ``HOLD`` s. Metrics, on the *executed* end-effector trajectory p(t), goal g:

- RMSE = sqrt(mean_k ||p(t_k) - g||^2) over the whole execution (the paper's "RMSE for the end
  effector"; its values of 0.1-0.2 m can only be a trajectory average, not a final error);
- final error = ||p(t_end) - g||;
- reached: final error <= ``GOAL_TOLERANCE``; constraints kept: every tightened window holds on the
  executed joints to ``WINDOW_TOLERANCE`` (tracking error allowance);
- completion / success = reached and constraints kept;
- time-to-goal: the first time after which ||p - g|| stays <= GOAL_TOLERANCE (the execution length
  if never); total time = planning time + time-to-goal. For RRT/EST the planning time is OMPL's
  wall time, and execution starts after it, as in the paper.

The optimal methods use the potential-field mode ("field", the paper's literal reading) by default:
its fixed point keeps a margin rho_0 = 0.02 rad inside a window, which absorbs the tracking error of
the executed motion; "pin" plans on the boundary itself.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np

from ..planner.ik import solve_ik
from ..methods import plan
from ..problem import Problem
from ..robot import Robot

METHODS = ("optimal-adapt", "optimal-lqr", "adapt", "rrt", "est")
EXAMPLE_GOAL = (0.81, -0.05, 0.80)
GOAL_TOLERANCE = 0.05     # m
WINDOW_TOLERANCE = 0.01   # rad: allowance for tracking error on the executed trajectory
WINDOW_HALF_WIDTH = 0.1   # rad: constrained experiment, window q0_j +- 0.1 (the paper's joint 1: +-0.1)
HOLD = 1.0                # s of hold after the plan ends
SAMPLING_BUDGET = 5.0     # s of OMPL planning time
# goals "in front of the robot": a box in base_link coordinates (m)
GOAL_BOX = np.array([[0.55, 0.95], [-0.45, 0.45], [0.55, 1.05]])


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


def make_goals(n: int, seed: int, robot: Robot | None = None) -> np.ndarray:
    """n reachable goals in front of the robot; the paper's example goal first.

    Drawn as the FK of seeded random configurations inside the limits, kept when inside GOAL_BOX
    and reachable by the IK from home (so every method is asked something possible).
    """
    robot = robot or Robot.load("fetch")
    rng = np.random.default_rng(seed)
    fk = robot.fk()
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    up = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    goals = [np.array(EXAMPLE_GOAL)]
    while len(goals) < n:
        p = np.array(fk(rng.uniform(lo, up))[0]).ravel()
        if np.all((GOAL_BOX[:, 0] <= p) & (p <= GOAL_BOX[:, 1])) and \
                solve_ik(robot, p, robot.home, strict=False).converged:
            goals.append(p)
    return np.array(goals[:n])


def make_problem(goal, dt: float, restricted_joint: int | None = None, T: float = 5.0) -> Problem:
    """The paper's problem. The joint goal is the IK of the goal without the restriction: in [BVJ]
    the adaptive law knows no constraint, so the Adapt path (Optimal-Adapt's start and reference)
    heads for it; a problem stated by a user gets the joint goal inside its windows instead."""
    robot = Robot.load("fetch")
    if restricted_joint is None:
        return Problem(robot, goal=goal, T=T, dt=dt)
    q0 = robot.home[restricted_joint]
    limits = {robot.joint_names[restricted_joint]: (q0 - WINDOW_HALF_WIDTH, q0 + WINDOW_HALF_WIDTH)}
    q_goal = Problem(robot, goal=goal, T=T, dt=dt).q_goal
    return Problem(robot, goal=goal, T=T, dt=dt, joint_limits=limits, q_goal=q_goal)


def run_trial(experiment: str, goal_index: int, goal, method: str, dt: float, backend: str | None,
              restricted_joint: int | None, seed: int, keep_trajectories: bool = False,
              constraint_mode: str = "field"):
    """Plan one goal with one method, execute it, and measure. Returns (Trial, trajectories or None)."""
    from ..simulate import execute

    problem = make_problem(goal, dt, restricted_joint)
    t0 = time.perf_counter()
    if method in ("rrt", "est"):
        from ..sampling import plan_sampling

        sp = plan_sampling(problem, planner=method, time_budget=SAMPLING_BUDGET, seed=seed + goal_index)
        xs, us, status, iterations = sp.xs, sp.us, sp.status, 0
        planning_time = sp.planning_time + sp.simplification_time
    else:
        options = {} if backend is None else {"backend": backend}
        res = plan(problem, method, constraint_mode=constraint_mode, **options)
        xs, us, status, iterations = res.xs, res.us, res.status, res.iterations
        planning_time = time.perf_counter() - t0
    run = execute(problem.robot, xs, us, problem.dt, extra_time=HOLD)
    dist = np.linalg.norm(run.ee - problem.goal, axis=1)
    outside = np.flatnonzero(dist > GOAL_TOLERANCE)
    reached = dist[-1] <= GOAL_TOLERANCE
    time_to_goal = float(run.t[outside[-1] + 1]) if reached and outside.size else (0.0 if reached else float(run.t[-1]))
    window, violation = None, 0.0
    if restricted_joint is not None:
        j = restricted_joint
        window = [float(problem.lower[j]), float(problem.upper[j])]
        violation = run.window_violation(problem.lower, problem.upper)
    kept = violation <= WINDOW_TOLERANCE
    trial = Trial(experiment=experiment, goal_index=goal_index, goal=[float(v) for v in problem.goal], method=method,
                  restricted_joint=restricted_joint, window=window, status=str(status), planning_time=planning_time,
                  execution_time=float(run.t[-1]), time_to_goal=time_to_goal,
                  total_time=planning_time + time_to_goal, rmse=run.rmse_ee(problem.goal),
                  final_error=float(dist[-1]), window_violation=violation, reached=bool(reached),
                  constraints_kept=bool(kept), success=bool(reached and kept), plan_iterations=int(iterations))
    traj = None
    if keep_trajectories:
        traj = {"t": run.t, "q": run.q, "ee": run.ee, "q_plan": run.q_plan, "planning_time": planning_time,
                "q_goal": problem.q_goal, "window": window, "joint_names": problem.robot.joint_names}
    return trial, traj


def summarise(trials: list[Trial]) -> dict:
    """Per experiment and method: mean RMSE, completion %, mean total time and its STD, success RMSE."""
    out = {}
    for experiment in ("unconstrained", "constrained"):
        rows = {}
        for method in METHODS:
            ts = [t for t in trials if t.experiment == experiment and t.method == method]
            if not ts:
                continue
            ok = [t for t in ts if t.success]
            total = np.array([t.total_time for t in ts])
            rows[method] = {
                "n": len(ts),
                "rmse_m": float(np.mean([t.rmse for t in ts])),
                "completion_pct": 100.0 * len(ok) / len(ts),
                "mean_total_time_s": float(np.mean(total)),
                "std_total_time_s": float(np.std(total)),
                "mean_planning_time_s": float(np.mean([t.planning_time for t in ts])),
                "rmse_successful_m": float(np.mean([t.rmse for t in ok])) if ok else float("nan"),
                "final_error_successful_m": float(np.mean([t.final_error for t in ok])) if ok else float("nan"),
                "constraints_kept_pct": 100.0 * np.mean([t.constraints_kept for t in ts]),
            }
        if rows:
            out[experiment] = rows
    return out


def trial_dict(trial: Trial) -> dict:
    return asdict(trial)
