"""``toolkit reproduce``: run both experiments in parallel processes, write results, table and figures."""

from __future__ import annotations

import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from .experiments import METHODS, make_goals, run_trial, summarise, trial_dict
from .figures import write_figures
from .table import markdown_table

PAPER_JOINT = 0  # the paper restricts its joint 1 (shoulder pan) to +-0.1 rad


def _task(args):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    return run_trial(*args)


def _build_c_solvers(goal, dt: float, restricted_joints) -> None:
    """Compile the generated C solvers into the cache before the trials, so that their one-time
    builds (about 3 s each) do not land in a trial's planning time. Goals and windows are runtime
    data, but which rows exist is not: a window on a joint without model limits (Fetch's continuous
    rolls) adds rows, so each restricted joint, and no restriction, is built, on the trials' grid and
    on the coarse start's."""
    from ..codegen import CSolver
    from ..planner import coarse
    from .experiments import make_problem

    for joint in {None, *restricted_joints}:
        problem = make_problem(goal, dt, joint)
        CSolver(problem)
        factor = coarse.factor(problem.N, problem.dt, coarse.COARSE_DT)
        if factor > 1:
            CSolver(problem.coarsened(factor))


def reproduce(goals: int = 30, seed: int = 0, out: str | Path = "reproduce_out", workers: int = 2,
              dt: float = 0.01, backend: str | None = None, methods=METHODS, progress: bool = True,
              constraint_mode: str = "field") -> dict:
    """Both experiments on ``goals`` seeded goals; returns the summary (also written to out/)."""
    if goals < 1:
        raise ValueError(f"goals must be >= 1, got {goals}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown method(s) {', '.join(unknown)}; methods are: {', '.join(METHODS)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    targets = make_goals(goals, seed)
    nq = 7
    tasks = []
    restricted_joints = [(PAPER_JOINT + g) % nq for g in range(goals)]  # rotate; the example goal gets joint 1
    for g, (goal, restricted) in enumerate(zip(targets, restricted_joints)):
        for method in methods:
            keep = g == 0
            tasks.append(("unconstrained", g, goal, method, dt, backend, None, seed, keep, constraint_mode))
            tasks.append(("constrained", g, goal, method, dt, backend, restricted, seed, keep, constraint_mode))
    if backend in (None, "c") and {"optimal-adapt", "optimal-lqr", "adapt"} & set(methods):
        _build_c_solvers(targets[0], dt, set(restricted_joints))
    trials, examples = [], {}
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(_task, t): t for t in tasks}
        for done, future in enumerate(as_completed(futures), 1):
            task = futures[future]
            trial, traj = future.result()
            trials.append(trial)
            if traj is not None:
                examples[(task[0], task[3])] = traj
            if progress:
                _progress(done, len(tasks), time.perf_counter() - t_start, trial)
    if progress:
        print(file=sys.stderr)
    trials.sort(key=lambda t: (t.experiment, t.goal_index, METHODS.index(t.method)))
    summary = summarise(trials)
    meta = {"goals": goals, "seed": seed, "dt": dt, "backend": backend or "default", "workers": workers,
            "constraint_mode": constraint_mode,
            "wall_time_s": time.perf_counter() - t_start, "methods": list(methods),
            "command": f"toolkit reproduce --goals {goals} --seed {seed} --dt {dt} --workers {workers}"}
    result = {"meta": meta, "summary": summary, "trials": [trial_dict(t) for t in trials],
              "goals": targets.tolist()}
    (out / "results.json").write_text(json.dumps(result, indent=2))
    (out / "results.md").write_text(markdown_table(result))
    result["figures"] = [str(p) for p in write_figures(examples, trials, targets[0], out)]
    return result


def _progress(done: int, total: int, elapsed: float, trial) -> None:
    width = 30
    filled = int(width * done / total)
    eta = elapsed / done * (total - done)
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total}  {elapsed:5.0f} s elapsed, "
                     f"~{eta:4.0f} s left  (last: {trial.experiment[:5]} goal {trial.goal_index} {trial.method})   ")
    sys.stderr.flush()
