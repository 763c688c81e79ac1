"""``toolkit reproduce``: run both experiments on the engine (:mod:`.engine`), streaming every trial to
disk, then write the results, the table and the figures.

Output folder:

- ``run.json``: what the trials depend on (scene, seed, dt, backend, constraint mode) and one entry
  per invocation (how many trials it found on disk, how many it ran);
- ``trials.jsonl``: one line per finished trial, appended and flushed as it arrives, so an
  interrupted run loses only the trials in flight. Run the same command again (or with more
  ``--goals``: the goals are a seeded sequence, goal k is the same for every count) and only the
  missing trials run; a folder made with other settings is refused;
- ``trajectories/``: the executed trajectories of the first KEEP_GOALS goals (figures, ``toolkit
  animate``);
- ``results.json``, ``results.md`` and the figures, from all the trials of the requested goals.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from .. import scene as scenes
from .engine import run_tasks
from .experiments import (EXPERIMENTS, KEEP_GOALS, METHODS, Trial, make_goals, restricted_joint, run_trial,
                          summarise, trial_dict, trial_from_dict, trial_key)
from .figures import write_figures
from .table import markdown_table

TRIALS, RUN, TRAJECTORIES = "trials.jsonl", "run.json", "trajectories"
SETTINGS_KEYS = ("scene", "seed", "dt", "backend", "constraint_mode")


def _task(**task):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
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


class TrialStore:
    """The finished trials of an output folder: ``trials.jsonl``, appended one line per trial."""

    def __init__(self, out: Path, settings: dict):
        self.out, self.settings = Path(out), settings
        self.path = self.out / TRIALS
        run_file = self.out / RUN
        self.run = json.loads(run_file.read_text()) if run_file.exists() else {"settings": settings, "invocations": []}
        theirs = {k: self.run["settings"].get(k) for k in SETTINGS_KEYS}
        if theirs != settings:
            differ = ", ".join(f"{k} {theirs[k]!r} (now {settings[k]!r})" for k in SETTINGS_KEYS if theirs[k] != settings[k])
            raise ValueError(f"{self.out} holds trials of another setting: {differ}; choose another --out folder")
        self.trials: dict[tuple, Trial] = {}
        ran: dict[int, int] = {}
        if self.path.exists():
            for line in self.path.read_text().splitlines():
                try:
                    record = json.loads(line)
                    trial = trial_from_dict(record["trial"])
                except (ValueError, KeyError, TypeError):
                    continue  # a line cut short by an interruption: that trial runs again
                self.trials[trial.key] = trial
                ran[record.get("invocation", -1)] = ran.get(record.get("invocation", -1), 0) + 1
        for n, entry in enumerate(self.run["invocations"]):  # an interrupted invocation: count its lines
            entry["ran"] = ran.get(n, 0)
        self.invocation = len(self.run["invocations"])

    def begin(self, wanted: int, found: int) -> None:
        self.run["invocations"].append({"wanted": wanted, "found_on_disk": found, "ran": 0, "finished": False})
        self._write_run()

    def add(self, trial: Trial) -> None:
        with open(self.path, "a") as f:
            f.write(json.dumps({"invocation": self.invocation, "trial": trial_dict(trial)}) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.trials[trial.key] = trial
        self.run["invocations"][-1]["ran"] += 1

    def end(self) -> None:
        self.run["invocations"][-1]["finished"] = True
        self._write_run()

    def _write_run(self) -> None:
        tmp = self.out / (RUN + ".tmp")
        tmp.write_text(json.dumps(self.run, indent=2))
        os.replace(tmp, self.out / RUN)


def reproduce(goals: int = 30, seed: int = 0, out: str | Path = "reproduce_out", workers: int = 2,
              dt: float = 0.01, backend: str | None = None, methods=METHODS, progress: bool = True,
              constraint_mode: str = "field", scene: str = "free", scheduler: str | None = None) -> dict:
    """Both experiments on ``goals`` seeded goals of ``scene``; returns the summary (also written to
    out/). Trials already in ``out/trials.jsonl`` (an interrupted or smaller run of the same setting)
    are not run again."""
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
    store = TrialStore(out, settings)
    targets = make_goals(goals, seed, scene=scene)
    for trial in store.trials.values():  # the goals are seeded: the trials on disk must be of these goals
        if trial.goal_index < goals and not np.allclose(trial.goal, targets[trial.goal_index], atol=1e-9):
            raise ValueError(f"{out / TRIALS}: goal {trial.goal_index} is {trial.goal}, this run's is "
                             f"{targets[trial.goal_index].tolist()}; choose another --out folder")
    wanted = [trial_key(e, g, m) for g in range(goals) for m in methods for e in EXPERIMENTS]
    found = [k for k in wanted if k in store.trials]
    tasks = []
    for experiment, g, method in wanted:
        if (experiment, g, method) in store.trials:
            continue
        tasks.append(dict(experiment=experiment, goal_index=g, goal=targets[g], method=method, dt=dt, backend=backend,
                          restricted_joint=restricted_joint(g) if experiment == "constrained" else None, seed=seed,
                          keep_trajectories=g < KEEP_GOALS, constraint_mode=constraint_mode, scene=scene))
    joints = {restricted_joint(g) for g in range(goals)}
    build = None
    if backend in (None, "c") and any(t["method"] in ("optimal-adapt", "optimal-lqr", "adapt") for t in tasks):
        _build_c_solvers(targets[0], dt, joints, scene)
        build = lambda: _build_c_solvers(targets[0], dt, joints, scene)  # noqa: E731  (a real cluster's workers)
    store.begin(len(wanted), len(found))
    done = [len(found)]

    def arrived(task, value):
        trial, traj = value
        if traj is not None:
            _save_trajectory(trajectory_path(out, task["experiment"], task["method"], task["goal_index"]), traj)
        store.add(trial)
        done[0] += 1
        if progress:
            _progress(done[0], len(wanted), time.perf_counter() - t_start, trial, len(found))

    if progress and found:
        print(f"{out}: {len(found)} of {len(wanted)} trials already on disk, running the other {len(tasks)}",
              file=sys.stderr)
    run_tasks(_task, tasks, arrived, workers=workers, scheduler=scheduler, prepare=build if scheduler else None)
    if progress and tasks:
        print(file=sys.stderr)
    store.end()
    trials = sorted((store.trials[k] for k in wanted),
                    key=lambda t: (t.experiment, t.goal_index, METHODS.index(t.method)))
    summary = summarise(trials)
    command = (f"toolkit reproduce --scene {scene} --goals {goals} --seed {seed} --dt {dt} --workers {workers}"
               + (f" --methods {','.join(methods)}" if list(methods) != list(METHODS) else ""))
    meta = {"goals": goals, "seed": seed, "dt": dt, "backend": backend or "default", "workers": workers,
            "constraint_mode": constraint_mode, "scene": scene, "engine": "dask.distributed",
            "scheduler": scheduler or "local cluster",
            "wall_time_s": time.perf_counter() - t_start, "methods": list(methods),
            "trials_found_on_disk": len(found), "trials_run": len(tasks), "command": command}
    result = {"meta": meta, "summary": summary, "trials": [trial_dict(t) for t in trials],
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


def _progress(done: int, total: int, elapsed: float, trial, resumed: int = 0) -> None:
    width = 30
    filled = int(width * done / total)
    ran = done - resumed
    eta = elapsed / ran * (total - done) if ran else 0.0
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total}  {elapsed:5.0f} s elapsed, "
                     f"~{eta:4.0f} s left  (last: {trial.experiment[:5]} goal {trial.goal_index} {trial.method})   ")
    sys.stderr.flush()
