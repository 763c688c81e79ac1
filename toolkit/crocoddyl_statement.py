"""A torque-level toolkit problem stated again with Crocoddyl's own action models, and solved by
Crocoddyl's FDDP / BoxFDDP or mim_solvers' CSQP: the comparisons of the dynamics fuzz family
(validation/fuzz.py --family dynamics).

The statement is the one toolkit.bench_crocoddyl writes for panda_torque, for any robot without
continuous joints: ``IntegratedActionModelEuler`` (semi-implicit, v+ = v + dt a, q+ = q + dt v+, the
running cost times dt, the terminal model at dt = 0) over ``DifferentialActionModelFreeFwdDynamics``
with full actuation. Its cost terms are given as dicts (``kind``, ``weight``, ``stage``, ``target``,
``activation``), each 1/2 w ||r||^2 as the toolkit's:

- ``frame_translation``: p_ee(q) - target (ResidualModelFrameTranslation);
- ``state``: x - target (ResidualModelState), weighted per entry by ``activation`` if given
  (ActivationModelWeightedQuad: 1/2 sum a_k r_k^2);
- ``control``: u; ``control_grav``: u - g(q) (ResidualModelControlGrav).

Bounds: for FDDP / BoxFDDP the control box is the action models' u_lb / u_ub (BoxFDDP only reads it);
for CSQP the state bounds (stages 1..N, as the toolkit's state rows) and the control bounds (0..N-1)
are constraints (ConstraintModelResidual), which CSQP holds.

The built problem is toolkit.bench_crocoddyl's container (``PandaTorque``: the shooting problem, N,
dt, x0), so its ``solve`` (FDDP, BoxFDDP), ``cost_of`` and ``rollout`` apply to it unchanged.

Importable only where crocoddyl and mim_solvers are installed (the ``bench`` extra, its own venv);
mim_solvers is imported after crocoddyl (its bindings register against crocoddyl's).
"""

from __future__ import annotations

import time

import numpy as np

from . import bench_crocoddyl  # raises ImportError without crocoddyl
from .bench_crocoddyl import PandaTorque, Solution

import crocoddyl  # noqa: E402  - after bench_crocoddyl, which says how to install it
import mim_solvers  # noqa: E402  - after crocoddyl


def _cost(state, nu, ee: int, term: dict):
    kind = term["kind"]
    if kind == "frame_translation":
        residual = crocoddyl.ResidualModelFrameTranslation(state, ee, np.asarray(term["target"], float), nu)
    elif kind == "state":
        residual = crocoddyl.ResidualModelState(state, np.asarray(term["target"], float), nu)
    elif kind == "control":
        residual = crocoddyl.ResidualModelControl(state, nu)
    elif kind == "control_grav":
        residual = crocoddyl.ResidualModelControlGrav(state, nu)
    else:
        raise ValueError(f"unknown Crocoddyl cost kind {kind!r}")
    if term.get("activation") is not None:
        activation = crocoddyl.ActivationModelWeightedQuad(np.asarray(term["activation"], float))
        return crocoddyl.CostModelResidual(state, activation, residual)
    return crocoddyl.CostModelResidual(state, residual)


def build(robot, N: int, dt: float, x0, costs: list[dict], u_limit=None, x_bounds=None,
          constrained: bool = False) -> PandaTorque:
    """The shooting problem of N stages at dt from x0 with ``costs`` (module docstring).

    ``u_limit``: |u| <= u_limit (None: none); ``x_bounds``: (lower, upper) of the state (None: none;
    infinite entries are no bound). ``constrained`` False: the control box on the action models (for
    BoxFDDP; state bounds refused: FDDP has none); True: both as CSQP's constraints."""
    if robot.continuous.any():  # x - target and q + dt v are plain vectors only without (cos, sin) joints
        raise ValueError(f"{robot.name}: continuous joints are not stated here")
    if x_bounds is not None and not constrained:
        raise ValueError("FDDP / BoxFDDP hold no state bounds: constrained=True states them for CSQP")
    state = crocoddyl.StateMultibody(robot.model)
    actuation = crocoddyl.ActuationModelFull(state)
    nu = actuation.nu
    ee = robot.frame_id(robot.ee_frame)

    def stage_model(stage: str, step: float):
        total = crocoddyl.CostModelSum(state, nu)
        for k, term in enumerate(costs):
            if term["stage"] == stage:
                total.addCost(f"{term['kind']}_{k}", _cost(state, nu, ee, term), float(term["weight"]))
        constraints = crocoddyl.ConstraintModelManager(state, nu)
        if constrained and x_bounds is not None:
            lower, upper = (np.asarray(b, float) for b in x_bounds)
            constraints.addConstraint("x_bounds", crocoddyl.ConstraintModelResidual(
                state, crocoddyl.ResidualModelState(state, np.zeros(state.nx), nu), lower, upper))
        if constrained and u_limit is not None and stage == "running":
            limit = np.asarray(u_limit, float)
            constraints.addConstraint("u_bounds", crocoddyl.ConstraintModelResidual(
                state, crocoddyl.ResidualModelControl(state, nu), -limit, limit))
        model = crocoddyl.IntegratedActionModelEuler(
            crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, total, constraints), step)
        if not constrained and u_limit is not None and stage == "running":
            model.u_lb, model.u_ub = -np.asarray(u_limit, float), np.asarray(u_limit, float)
        return model

    running, terminal = stage_model("running", dt), stage_model("terminal", 0.0)
    x0 = np.asarray(x0, float)
    problem = crocoddyl.ShootingProblem(x0, [running] * N, terminal)
    problem.nthreads = 1
    p_goal = next((np.asarray(t["target"], float) for t in costs if t["kind"] == "frame_translation"), None)
    return PandaTorque(problem, robot, N, dt, x0, p_goal)


def solve_fddp(p: PandaTorque, init, box: bool, max_iter: int = 200) -> Solution:
    """FDDP (BoxFDDP with the control box) from ``init`` = (xs, us), Crocoddyl's th_stop 1e-9, once."""
    return bench_crocoddyl.solve(p, max_iter=max_iter, repeats=1, box=box, init=init)


def solve_csqp(p: PandaTorque, init, max_iter: int = 200, tol: float = 1e-8) -> Solution:
    """mim_solvers' CSQP from ``init`` = (xs, us): the KKT residual to ``tol`` (``termination_tolerance``),
    its QPs (ADMM) to 1e-8 absolute in at most 1000 iterations, the filter line search (its default)."""
    xs, us = ([np.asarray(v, float) for v in part] for part in init)
    solver = mim_solvers.SolverCSQP(p.problem)
    solver.termination_tolerance = tol
    solver.eps_abs, solver.eps_rel, solver.max_qp_iters = 1e-8, 0.0, 1000
    solver.with_callbacks = False
    t0, c0 = time.perf_counter(), time.process_time()
    converged = bool(solver.solve(xs, us, max_iter, False))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    xs, us = np.array(solver.xs), np.array(solver.us)
    return Solution(xs, us, bench_crocoddyl.cost_of(p, xs, us), int(solver.iter), converged, wall, [wall], cpu,
                    "CSQP")
