"""``toolkit reproduce``: run both experiments on the engine (:mod:`.engine`), streaming every trial to
disk, then write the results, the table and the figures.

Output folder:

- ``run.json``: what the trials depend on (scene, seed, dt, backend, constraint mode) and one entry
  per invocation (how many trials it found on disk, how many it ran, how many of those failed);
- ``trials.jsonl``: one line per finished trial, appended and flushed as it arrives, so an
  interrupted run loses only the trials in flight (:mod:`.journal`). Run the same command again (or
  with more ``--goals``: the goals are a seeded sequence, goal k is the same for every count) and
  only the missing trials run; a folder made with other settings is refused. A trial that raised is
  a line too, with its error and traceback: the sweep goes on, the summary counts it apart
  (``failed`` in each row, ``failed_trials`` in results.json), and the next run retries it once;
- ``trajectories/``: the executed trajectories of the first KEEP_GOALS goals (figures, ``toolkit
  animate``);
- ``results.json``, ``results.md`` and the figures, from all the trials of the requested goals.

Test hook: with ``TOOLKIT_TRIAL_FAULT=EXPERIMENT/GOAL/METHOD`` in a worker's environment (e.g.
``constrained/0/adapt``) that trial raises instead of running, to show what a failing trial does.
"""

from __future__ import annotations

import functools
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from .. import scene as scenes
from .engine import run_tasks
from .experiments import (EXPERIMENTS, KEEP_GOALS, METHODS, make_goals, restricted_joint, run_trial,
                          summarise, trial_dict, trial_from_dict, trial_key)
from .figures import write_figures
from .journal import Journal
from .table import markdown_table

TRIALS, RUN, TRAJECTORIES = "trials.jsonl", "run.json", "trajectories"
FAULT = "TOOLKIT_TRIAL_FAULT"


def _task(**task):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if os.environ.get(FAULT) == f"{task['experiment']}/{task['goal_index']}/{task['method']}":
        raise RuntimeError(f"{FAULT}: a fault injected into this trial (a test hook)")
    return run_trial(**task)


def _build_c_solvers(goal, dt: float, restricted_joints, scene: str = "free") -> None:
    """Compile the generated C solvers into the cache before the trials, so that their one-time
    builds (about 3 s each) do not land in a trial's planning time. Goals and windows are runtime
    data, but which rows exist is not: a window on a joint without model limits (Fetch's continuous
    rolls) adds rows, so each restricted joint, and no restriction, is built, on the trials' grid and
    on the coarse start's."""
    from ..codegen import CSolver
    from ..planner import coarse
    from .experiments import make_problem

    for joint in {None, *restricted_joints}:
        # the optimal methods' link spheres may be padded (experiments.SETTINGS): their radii are
        # compiled in, so the Adapt row's problem and theirs are built apart
        for method in ("adapt", "optimal-adapt"):
            problem = make_problem(goal, dt, joint, scene=scene, method=method)
            CSolver(problem)
            factor = coarse.factor(problem.N, problem.dt, coarse.COARSE_DT)
            if factor > 1:
                CSolver(problem.coarsened(factor))


def trajectory_path(out, experiment: str, method: str, goal_index: int) -> Path:
    return Path(out) / TRAJECTORIES / f"{experiment}_{method}_goal{goal_index}.npz"


def load_trajectory(path) -> dict:
    with np.load(path, allow_pickle=False) as data:
        traj = {k: data[k] for k in data.files}
    for key in ("planning_time", "dt"):
        traj[key] = float(traj[key])
    traj["scene"] = str(traj["scene"])
    traj["window"] = traj["window"].tolist() if traj["window"].size else None
    j = int(traj["restricted_joint"])
    traj["restricted_joint"] = None if j < 0 else j
    traj["joint_names"] = [str(n) for n in traj["joint_names"]]
    return traj


def _save_trajectory(path: Path, traj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    j = traj["restricted_joint"]
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, t=traj["t"], q=traj["q"], ee=traj["ee"], q_plan=traj["q_plan"], q_goal=traj["q_goal"],
             planning_time=traj["planning_time"], window=np.array(traj["window"] or [], float),
             joint_names=np.array(traj["joint_names"]), goal=np.asarray(traj["goal"], float), dt=traj["dt"],
             scene=traj["scene"], restricted_joint=-1 if j is None else int(j))
    os.replace(tmp, path)  # a trial's trajectory is whole or absent


def _key_of(record: dict) -> tuple:
    """A trial's key from its record or its failure line."""
    return trial_key(record["experiment"], record["goal_index"], record["method"])


def reproduce(goals: int = 30, seed: int = 0, out: str | Path = "reproduce_out", workers: int = 2,
              dt: float = 0.01, backend: str | None = None, methods=METHODS, progress: bool = True,
              constraint_mode: str = "field", scene: str = "free", scheduler: str | None = None) -> dict:
    """Both experiments on ``goals`` seeded goals of ``scene``; returns the summary (also written to
    out/). Trials already in ``out/trials.jsonl`` (an interrupted or smaller run of the same setting)
    are not run again, but for those that failed there once (retried once). ``scheduler``: a running
    Dask cluster's address (``workers`` is then that cluster's business)."""
    if goals < 1:
        raise ValueError(f"goals must be >= 1, got {goals}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown method(s) {', '.join(unknown)}; methods are: {', '.join(METHODS)}")
    scenes.check(scene)
    methods = [m for m in METHODS if m in methods]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    settings = {"scene": scene, "seed": seed, "dt": dt, "backend": backend or "default", "constraint_mode": constraint_mode}
    journal = Journal(out / TRIALS, out / RUN, settings, key=_key_of, field="trial", parse=trial_from_dict,
                      noun="trials")
    targets = make_goals(goals, seed, scene=scene)
    for trial in journal.results.values():  # the goals are seeded: the trials on disk must be of these goals
        if trial.goal_index < goals and not np.allclose(trial.goal, targets[trial.goal_index], atol=1e-9):
            raise ValueError(f"{out / TRIALS}: goal {trial.goal_index} is {trial.goal}, this run's is "
                             f"{targets[trial.goal_index].tolist()}; choose another --out folder")
    wanted = [trial_key(e, g, m) for g in range(goals) for m in methods for e in EXPERIMENTS]
    found = [k for k in wanted if journal.done(k)]
    retried = [k for k in wanted if not journal.done(k) and journal.failure(k)]
    tasks = []
    for experiment, g, method in wanted:
        if journal.done((experiment, g, method)):
            continue
        tasks.append(dict(experiment=experiment, goal_index=g, goal=targets[g], method=method, dt=dt, backend=backend,
                          restricted_joint=restricted_joint(g) if experiment == "constrained" else None, seed=seed,
                          keep_trajectories=g < KEEP_GOALS, constraint_mode=constraint_mode, scene=scene))
    joints = {restricted_joint(g) for g in range(goals)}
    build = None
    if backend in (None, "c") and any(t["method"] in ("optimal-adapt", "optimal-lqr", "adapt") for t in tasks):
        if scheduler:  # every worker builds into its own machine's cache before its first trial
            build = functools.partial(_build_c_solvers, targets[0], dt, joints, scene)
        else:  # the local cluster's workers share this process's cache: built once, here
            _build_c_solvers(targets[0], dt, joints, scene)
    journal.begin(len(wanted), len(found))
    done = [len(found)]

    def arrived(task, value):
        trial, traj = value
        if traj is not None:
            _save_trajectory(trajectory_path(out, task["experiment"], task["method"], task["goal_index"]), traj)
        journal.add(trial_dict(trial), trial)
        done[0] += 1
        if progress:
            _progress(done[0], len(wanted), time.perf_counter() - t_start, _label(task), len(found))

    def failed(task, error):
        journal.add_failure({k: task[k] for k in ("experiment", "goal_index", "method")}, error)
        done[0] += 1
        if progress:
            _progress(done[0], len(wanted), time.perf_counter() - t_start, _label(task) + " FAILED", len(found))

    if progress and (found or retried):
        print(f"{out}: {len(found)} of {len(wanted)} trials already on disk, running the other {len(tasks)}"
              + (f" ({len(retried)} of them failed before: retried once)" if retried else ""), file=sys.stderr)
    run_tasks(_task, tasks, arrived, failed, workers=workers, scheduler=scheduler, prepare=build)
    if progress and tasks:
        print(file=sys.stderr)
    journal.end()
    trials = sorted((journal.results[k] for k in wanted if k in journal.results),
                    key=lambda t: (t.experiment, t.goal_index, METHODS.index(t.method)))
    failed_trials = [journal.failure(k) for k in wanted if k not in journal.results]
    summary = summarise(trials, failed_trials)
    where = f"--scheduler {scheduler}" if scheduler else f"--workers {workers}"
    command = (f"toolkit reproduce --scene {scene} --goals {goals} --seed {seed} --dt {dt} {where}"
               + (f" --methods {','.join(methods)}" if list(methods) != list(METHODS) else ""))
    meta = {"goals": goals, "seed": seed, "dt": dt, "backend": backend or "default", "workers": workers,
            "constraint_mode": constraint_mode, "scene": scene, "engine": "dask.distributed",
            "scheduler": scheduler or "local cluster",
            "wall_time_s": time.perf_counter() - t_start, "methods": list(methods),
            "trials_found_on_disk": len(found), "trials_run": len(tasks), "trials_failed": len(failed_trials),
            "command": command}
    result = {"meta": meta, "summary": summary, "trials": [trial_dict(t) for t in trials],
              "failed_trials": failed_trials,
              "goals": targets.tolist(), "regions": [scenes.region_of(g) for g in targets] if scene != "free" else None}
    (out / "results.json").write_text(json.dumps(result, indent=2))
    (out / "results.md").write_text(markdown_table(result))
    examples = {}
    for experiment in EXPERIMENTS:
        for method in methods:
            path = trajectory_path(out, experiment, method, 0)
            if path.exists():
                examples[(experiment, method)] = load_trajectory(path)
    result["figures"] = [str(p) for p in write_figures(examples, trials, targets[0], out)]
    return result


def _label(task: dict) -> str:
    return f"{task['experiment'][:5]} goal {task['goal_index']} {task['method']}"


def _progress(done: int, total: int, elapsed: float, last: str, resumed: int = 0) -> None:
    width = 30
    filled = int(width * done / total)
    ran = done - resumed
    eta = elapsed / ran * (total - done) if ran else 0.0
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total}  {elapsed:5.0f} s elapsed, "
                     f"~{eta:4.0f} s left  (last: {last})   ")
    sys.stderr.flush()
