"""Crocoddyl's arm-manipulation example on the Panda (``panda_torque``), with its own C++ action models.

The benchmark's DDP anchor: Crocoddyl 3.2.1 FDDP (or BoxFDDP with the URDF's effort limits) on
the problem the toolkit states as ``panda_torque``, built from the same Pinocchio model as
``Robot.load("panda")`` (example-robot-data's panda.urdf, fingers locked at 0, gravity -9.81 z,
armature 0 as the URDF gives; damping, which Crocoddyl's free forward dynamics ignores as
pin.aba does, plays no part). Analytical derivatives, ``nthreads = 1``.

Crocoddyl's cost, which ``cost_of`` evaluates (``CostModelResidual`` with its default quadratic
activation is 0.5 w ||r||^2, and ``IntegratedActionModelEuler`` multiplies the running cost by dt):

    J = sum_{i<N} dt (0.5 |p(q_i) - p_goal|^2 + 0.05 |x_i - x0|^2 + 0.05 |u_i|^2)
        + 0.5e3 |p(q_N) - p_goal|^2

with x = (q, v), u = tau, and the semi-implicit Euler step v+ = v + dt ABA(q, v, tau),
q+ = q + dt v+ (tests/test_dynamics_kernels.py checks it against our CasADi ABA to 1e-12).

Importable only where crocoddyl is installed: the ``bench`` extra, which pins pin 4.0.0
(crocoddyl 3.2.1 crashes with pin 4.1.0), so it lives in its own venv (``.venv-bench``).

``python -m toolkit.bench_crocoddyl`` measures FDDP at N = 100, dt = 10 ms and N = 1000,
dt = 1 ms and writes validation/results/crocoddyl_panda_torque.json. :func:`compare` (``toolkit bench
--torque``) times FDDP (BoxFDDP with the efforts) against the toolkit's generated C backend on the
same problem in one run, and checks that it is the same problem: each solver's cost evaluated on the
other's trajectory, Crocoddyl's rollout of our torques against our states.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

try:
    import crocoddyl
except ImportError as exc:  # the bench extra only
    raise ImportError("toolkit.bench_crocoddyl needs crocoddyl: pip install -e '.[bench]' "
                      "(in a separate venv: it pins pin 4.0.0)") from exc

import pinocchio as pin

from .robot import Robot

# The example's weights (issue 13: panda_torque)
W_GOAL, W_STATE, W_CONTROL, W_TERMINAL = 1.0, 0.1, 0.1, 1e3
GOAL_OFFSET = np.array([0.1, 0.1, -0.1])  # default goal: the end effector at home moved by this (m)


@dataclass
class PandaTorque:
    """A built Crocoddyl shooting problem and what it was built from."""

    problem: "crocoddyl.ShootingProblem"
    robot: Robot
    N: int
    dt: float
    x0: np.ndarray
    p_goal: np.ndarray


@dataclass
class Solution:
    xs: np.ndarray          # (N + 1, 14)
    us: np.ndarray          # (N, 7)
    cost: float             # Crocoddyl's total cost of (xs, us)
    iterations: int
    converged: bool
    wall_time: float        # median over the repeats (s), solve() alone
    wall_times: list[float]
    cpu_time: float         # median process CPU time of solve() (s): on a shared host, wall time minus the waits
    solver: str


def default_goal(robot: Robot | None = None) -> np.ndarray:
    """The end effector at the Panda's home configuration, moved by GOAL_OFFSET (reachable)."""
    robot = robot or Robot.load("panda")
    p, _ = robot.fk()(robot.home)
    return np.array(p).ravel() + GOAL_OFFSET


def make_problem(N: int, dt: float, q0=None, p_goal=None, robot: Robot | None = None) -> PandaTorque:
    """Crocoddyl's panda_torque: N stages of IntegratedActionModelEuler at dt, x0 = (q0, 0).

    q0 defaults to the toolkit's panda home, p_goal to default_goal(). Every running stage shares
    one action model (as Crocoddyl's example does); the effort limits of the URDF are the models'
    control bounds (used by BoxFDDP only).
    """
    robot = robot or Robot.load("panda")
    if robot.continuous.any():  # x - x0 and q + dt v below are plain vectors only without cos/sin joints
        raise ValueError("panda_torque is written for robots without continuous joints")
    q0 = robot.home if q0 is None else np.asarray(q0, dtype=float)
    p_goal = default_goal(robot) if p_goal is None else np.asarray(p_goal, dtype=float)
    x0 = np.concatenate([q0, np.zeros(robot.nq)])

    state = crocoddyl.StateMultibody(robot.model)
    actuation = crocoddyl.ActuationModelFull(state)
    nu = actuation.nu
    ee = robot.frame_id(robot.ee_frame)
    goal = crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelFrameTranslation(state, ee, p_goal, nu))
    x_reg = crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelState(state, x0, nu))
    u_reg = crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelControl(state, nu))

    running_costs = crocoddyl.CostModelSum(state, nu)
    running_costs.addCost("goal", goal, W_GOAL)
    running_costs.addCost("x_reg", x_reg, W_STATE)
    running_costs.addCost("u_reg", u_reg, W_CONTROL)
    terminal_costs = crocoddyl.CostModelSum(state, nu)
    terminal_costs.addCost("goal", goal, W_TERMINAL)

    running = crocoddyl.IntegratedActionModelEuler(
        crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, running_costs), dt)
    running.u_lb = -np.array(robot.effort_limit)
    running.u_ub = np.array(robot.effort_limit)
    # the terminal model's cost is not scaled by dt (calc(data, x) without u); 0 as in Crocoddyl's examples
    terminal = crocoddyl.IntegratedActionModelEuler(
        crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, terminal_costs), 0.0)
    problem = crocoddyl.ShootingProblem(x0, [running] * N, terminal)
    problem.nthreads = 1
    return PandaTorque(problem, robot, N, dt, x0, p_goal)


def _initial_guess(p: PandaTorque, init):
    """Crocoddyl's own default ("default": xs = zero state but x0, us = 0, infeasible), the
    quasi-static one ("quasistatic": xs = x0 throughout, us = gravity compensation at x0), or (xs, us)."""
    if init == "default":
        return [], [], False
    if init == "quasistatic":
        xs = [p.x0] * (p.N + 1)
        return xs, p.problem.quasiStatic(xs[:-1]), False
    xs, us = init
    return [np.asarray(x, dtype=float) for x in xs], [np.asarray(u, dtype=float) for u in us], False


def solve(p: PandaTorque, max_iter: int = 200, repeats: int = 5, box: bool = False, init="default",
          th_stop: float = 1e-9) -> Solution:
    """Solve with FDDP (box=False) or BoxFDDP under the effort limits (box=True); median wall time.

    Each repeat builds a fresh solver (no warm start left from the previous one) and times
    ``solve()`` alone. th_stop is Crocoddyl's stopping threshold (its default, 1e-9).
    """
    init_xs, init_us, feasible = _initial_guess(p, init)
    times, cpu_times, solver = [], [], None
    for _ in range(repeats):
        solver = crocoddyl.SolverBoxFDDP(p.problem) if box else crocoddyl.SolverFDDP(p.problem)
        solver.th_stop = th_stop
        t0, c0 = time.perf_counter(), time.process_time()
        converged = solver.solve(init_xs, init_us, max_iter, feasible)
        times.append(time.perf_counter() - t0)
        cpu_times.append(time.process_time() - c0)
    xs, us = np.array(solver.xs), np.array(solver.us)
    return Solution(xs, us, cost_of(p, xs, us), int(solver.iter), bool(converged),
                    statistics.median(times), times, statistics.median(cpu_times), "BoxFDDP" if box else "FDDP")


def cost_of(p: PandaTorque, xs, us) -> float:
    """Crocoddyl's total cost of a trajectory: problem.calc(xs, us), xs (N + 1, 14), us (N, 7).

    It sums the stage costs at the given states; it does not check that xs is the rollout of us
    (use rollout() for that).
    """
    xs = [np.asarray(x, dtype=float) for x in xs]
    us = [np.asarray(u, dtype=float) for u in us]
    if len(xs) != p.N + 1 or len(us) != p.N:
        raise ValueError(f"expected {p.N + 1} states and {p.N} controls, got {len(xs)} and {len(us)}")
    return float(p.problem.calc(xs, us))


def rollout(p: PandaTorque, us) -> np.ndarray:
    """The states Crocoddyl's dynamics give from x0 under the controls us: (N + 1, 14)."""
    return np.array(p.problem.rollout([np.asarray(u, dtype=float) for u in us]))


def _measure(cases, repeats: int, max_iter: int) -> dict:
    robot = Robot.load("panda")
    p_goal = default_goal(robot)
    runs = []
    for N, dt, box, init in cases:
        p = make_problem(N, dt, robot.home, p_goal, robot)
        s = solve(p, max_iter=max_iter, repeats=repeats, box=box, init=init)
        ee, _ = robot.fk()(s.xs[-1, :robot.nq])
        run = dict(N=N, dt=dt, T=N * dt, solver=s.solver, init=init, iterations=s.iterations,
                   converged=s.converged, cost=s.cost, wall_time_median_s=s.wall_time,
                   wall_time_min_s=min(s.wall_times), wall_times_s=s.wall_times, cpu_time_median_s=s.cpu_time,
                   load_average_1min=os.getloadavg()[0],  # the 2 cores are shared: a busy host slows the median
                   terminal_ee_error_m=float(np.linalg.norm(np.array(ee).ravel() - p_goal)),
                   max_abs_tau=float(np.abs(s.us).max()),
                   effort_limit_violated=bool(np.any(np.abs(s.us) > robot.effort_limit + 1e-9)))
        runs.append(run)
        print(f"N={N:5d} dt={dt:g} {s.solver:8s} init={init:11s} it={s.iterations:3d} conv={s.converged} "
              f"cost={s.cost:.10g} median={s.wall_time * 1e3:.2f} ms (cpu {s.cpu_time * 1e3:.2f} ms) "
              f"|tau|max={run['max_abs_tau']:.2f}",
              flush=True)
    return dict(
        problem="panda_torque (Crocoddyl arm-manipulation pattern)",
        model=f"Robot.load('panda').model: {robot.urdf.name}, fingers locked at 0, gravity "
              f"{list(np.array(robot.model.gravity.linear))}, armature {list(np.array(robot.model.armature))}",
        ee_frame=robot.ee_frame, q0=list(robot.home), v0=[0.0] * robot.nq,
        p_goal=list(p_goal), goal_rule=f"ee at home + {list(GOAL_OFFSET)}",
        costs=dict(running={"frame_translation": W_GOAL, "state x - x0": W_STATE, "control": W_CONTROL},
                   terminal={"frame_translation": W_TERMINAL},
                   formula="sum_i dt * 0.5 * sum_k w_k |r_k|^2 + 0.5 * 1e3 |p(q_N) - p_goal|^2"),
        solver_settings=dict(nthreads=1, th_stop=1e-9, max_iter=max_iter, repeats=repeats,
                             timing="median of solve() wall time (and process CPU time), fresh solver per repeat",
                             cpu_count=os.cpu_count(),
                             OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS")),
        versions=dict(crocoddyl=crocoddyl.__version__, pinocchio=pin.__version__,
                      python=platform.python_version(), numpy=np.__version__),
        runs=runs,
    )


def _ours(N: int, dt: float, p_goal, efforts: bool, repeats: int, tol: float | None):
    """The toolkit's plan() of panda_torque (C backend, Optimal-Adapt: its initial path included),
    median wall time of ``repeats`` after a first call that builds (or loads) the library."""
    from .methods import plan
    from .problem.registry import load_problem

    pb = load_problem("panda_torque", T=N * dt, dt=dt, goal=p_goal, efforts=efforts)
    options = {} if tol is None else {"tol": tol}
    plan(pb, "optimal-adapt", backend="c", **options)  # build outside the timing
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = plan(pb, "optimal-adapt", backend="c", **options)
        times.append(time.perf_counter() - t0)
    return pb, result, statistics.median(times), times


def compare(Ns=(100, 200, 500, 1000), T: float = 1.0, repeats: int = 5, efforts=(False, True), tols=(None, 1e-11),
            log=print) -> list[dict]:
    """panda_torque at N in Ns (dt = T / N): Crocoddyl FDDP (BoxFDDP with the efforts) from its default
    start against our C backend (plan(): initial path + solve), median wall times of ``repeats`` in this
    one run, iterations, costs, and the checks that the two solve the same problem.

    ``tols``: our stopping tolerances (None: the default, 1e-6 on the relative merit change). At 1e-6
    we stop 3e-7 above the optimum; at 1e-11 below Crocoddyl's cost (its th_stop = 1e-9 on the
    expected improvement): the row to compare times at a cost no higher than Crocoddyl's."""
    robot = Robot.load("panda")
    p_goal = default_goal(robot)
    rows = []
    for N in Ns:
        dt = T / N
        for box in efforts:
            p = make_problem(N, dt, robot.home, p_goal, robot)
            s = solve(p, repeats=repeats, box=box)
            row = dict(N=N, dt=dt, efforts=box, crocoddyl=dict(solver=s.solver, time_s=s.wall_time,
                       iterations=s.iterations, converged=s.converged, cost=s.cost), ours=[])
            for tol in tols:
                pb, r, t, _ = _ours(N, dt, p_goal, box, repeats, tol)
                croc_on_ours = cost_of(p, r.xs, r.us)
                ours_on_croc = pb.cost(s.xs, s.us)
                row["ours"].append(dict(
                    tol=tol if tol is not None else 1e-6, time_s=t, iterations=r.iterations,
                    status=r.status, cost=r.cost, ratio=s.wall_time / t,
                    cost_above_crocoddyl=(r.cost - s.cost) / abs(s.cost),
                    crocoddyl_cost_of_ours_rel=abs(croc_on_ours - r.cost) / abs(r.cost),
                    our_cost_of_crocoddyls_rel=abs(ours_on_croc - s.cost) / abs(s.cost),
                    crocoddyl_rollout_of_our_torques=float(np.max(np.abs(rollout(p, r.us) - r.xs))),
                    max_abs_tau_over_effort=float(np.max(np.abs(r.us) / robot.effort_limit))))
                o = row["ours"][-1]
                log(f"N={N:5d} dt={dt * 1e3:g} ms efforts={box!s:5} {s.solver:7s} {s.wall_time * 1e3:8.1f} ms "
                    f"{s.iterations:3d} it cost {s.cost:.12g} | ours tol={tol or 1e-6:g} {t * 1e3:8.1f} ms "
                    f"{r.iterations:3d} it cost {r.cost:.12g} ({o['cost_above_crocoddyl']:+.1e}) x{o['ratio']:.2f} | "
                    f"same problem: {o['crocoddyl_cost_of_ours_rel']:.0e} {o['our_cost_of_crocoddyls_rel']:.0e} "
                    f"rollout {o['crocoddyl_rollout_of_our_torques']:.0e}", flush=True)
            rows.append(row)
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--max-iter", type=int, default=200)
    parser.add_argument("--out", default="validation/results/crocoddyl_panda_torque.json")
    args = parser.parse_args(argv)
    cases = [(N, dt, box, init) for N, dt in ((100, 0.01), (1000, 0.001))
             for box, init in ((False, "default"), (False, "quasistatic"), (True, "default"))]
    result = _measure(cases, args.repeats, args.max_iter)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
