"""The ``toolkit`` command line: thin verbs over the Python API."""

from __future__ import annotations

import argparse
import json
import re
import signal
import sys
from pathlib import Path


def _robots(args) -> int:
    from .robot import CATALOG, Robot

    rows = []
    for name, entry in CATALOG.items():
        try:
            robot = Robot.load(name)
        except (FileNotFoundError, ValueError) as err:  # e.g. example-robot-data missing
            rows.append({"name": name, "error": str(err)})
            continue
        rows.append({"name": name, "dof": robot.nq, "ee_frame": robot.ee_frame, "joints": robot.joint_names,
                     "description": entry.description})
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    for row in rows:
        if "error" in row:
            print(f"{row['name']:<10} unavailable: {row['error']}")
            continue
        print(f"{row['name']:<10} {row['dof']} dof  ee={row['ee_frame']:<24} {row['description']}")
        print(f"{'':<10} joints: {', '.join(row['joints'])}")
    return 0


def _robot(args) -> int:
    from .robot import Robot

    locked = dict(_key_value(s) for s in args.lock)
    robot = Robot.load(args.name, ee_frame=args.ee_frame, locked=locked or None)
    print(robot.summary())
    return 0


def _key_value(text: str) -> tuple[str, float]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise ValueError(f"--lock expects JOINT=VALUE, got {text!r}")
    try:
        return key, float(value)
    except ValueError:
        raise ValueError(f"--lock {text}: the value of {key!r} is {value!r}, not a number") from None


# -- checks of the inputs, before any work ------------------------------------------------------

def _raw(pairs: list[str]) -> dict:
    """KEY -> the KEY=VALUE text as typed (the last one of a repeated KEY)."""
    return {pair.partition("=")[0]: pair for pair in pairs}


def _named(flag: str, keys, raw: dict, reason: str) -> str:
    """``--set dt=abc: reason``: the message of a wrong KEY=VALUE, with the input as typed."""
    shown = " ".join(f"{flag} {raw.get(k, k)}" for k in keys)
    return f"{shown}: {reason}" if shown else reason


def _solver_keys() -> list[str]:
    from .planner.ilqr import ILQROptions

    return list(ILQROptions.__dataclass_fields__)


def _split_set(args) -> tuple[list[str], list[str]]:
    """``--set`` pairs: (those for make_problem, those that are solver options). A key is the
    problem's if make_problem takes it, else a solver option if it is a field of ILQROptions."""
    from .problem.registry import _make_problem, problem_file, problem_keywords

    pairs = getattr(args, "set", None) or []
    if not pairs:
        return [], []
    try:
        accepted = problem_keywords(_make_problem(problem_file(args.problem))) or []
    except (ValueError, OSError):
        return pairs, []  # the file's own error is reported by _load
    solver = set(_solver_keys()) - set(accepted)
    return ([p for p in pairs if p.partition("=")[0] not in solver],
            [p for p in pairs if p.partition("=")[0] in solver])


def _load(args):
    """The problem of ``args.problem`` with ``--set`` (checked before make_problem runs: keywords,
    number types, at most registry.MAX_STAGES stages); errors name the --set input or the file. The
    solver options among the --set keys are _planner_options'."""
    from .problem.registry import OverrideError, load_checked, parse_overrides

    pairs, _ = _split_set(args)
    try:
        return load_checked(args.problem, parse_overrides(pairs))
    except OverrideError as err:
        reason = err.reason
        if "has no keyword" in reason:
            reason += f"; solver options are: {', '.join(_solver_keys())}"
        raise ValueError(_named("--set", err.keys, _raw(pairs), reason)) from None


def _planner_options(args) -> dict:
    """``--option KEY=VALUE`` and the solver options among ``--set`` (fields of ILQROptions, checked by
    name and value), and ``--coarse-dt``."""
    from .planner.ilqr import ILQROptions
    from .problem.registry import parse_overrides

    _, from_set = _split_set(args)
    pairs = list(args.option) + from_set
    options = parse_overrides(pairs, "--option")
    raw = {**_raw(args.option), **_raw(from_set)}
    flag = {p.partition("=")[0]: "--set" for p in from_set}
    if getattr(args, "method", None) == "ipopt" and (options or args.coarse_dt is not None):
        raise ValueError("--option, solver options in --set and --coarse-dt set the planner's options; "
                         "method 'ipopt' takes none")
    fields = _solver_keys()
    for key in options:
        if key not in fields:
            hint = " (use --coarse-dt)" if key == "coarse_dt" else ""
            raise ValueError(_named("--option", [key], raw, f"unknown planner option {key!r}{hint}; "
                                    f"options are: {', '.join(fields)}"))
    try:
        ILQROptions(**options)
    except (ValueError, TypeError) as err:
        named = [k for k in options if re.search(rf"(?<!\w){re.escape(k)}(?!\w)", str(err))] or list(options)
        shown = " ".join(f"{flag.get(k, '--option')} {raw.get(k, k)}" for k in named)
        raise ValueError(f"{shown}: {err}") from None
    if args.coarse_dt is not None:
        options["coarse_dt"] = args.coarse_dt
    return options


def _seconds(text: str) -> float:
    """argparse type of --coarse-dt: a number of seconds >= 0."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a number of seconds >= 0 (0: no coarse start), got {text!r}")
    return value


def _check_out(args, check) -> None:
    try:
        check()
    except ValueError as err:
        raise ValueError(f"--out: {err}") from None


def _write(args, write) -> tuple[list[str], str | None]:
    """Run ``write()`` (checked beforehand, so this rarely fails): (files, error message or None);
    on an error the caller still prints the solve's summary, so the result is not lost."""
    try:
        return [str(p) for p in write()], None
    except OSError as err:
        return [], f"--out {args.out}: writing failed after the solve: {err}"


def _solve(args) -> int:
    from .output import check_output_dir, solution_names, write_solution
    from .solve import solve

    options = _planner_options(args)
    if args.out:  # before the solve, whose result would be lost
        _check_out(args, lambda: check_output_dir(args.out, solution_names()))
    problem = _load(args)
    result = solve(problem, method=args.method, backend=args.backend, **options)
    summary = {"problem": args.problem, **result.to_json(problem)}
    failed = None
    if args.out:
        solved = result.problem if result.problem is not None else problem
        summary["files"], failed = _write(args, lambda: write_solution(solved, result, args.out, summary))
    code = _print_solve(args, problem, result, summary)
    if failed:
        print(f"error: {failed}", file=sys.stderr)
        return 2
    return code


def _print_solve(args, problem, result, summary) -> int:
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{args.problem}: {result.method} ({result.backend}) {result.status} in {result.iterations} iterations, "
              f"{result.solve_time:.3f} s; cost {result.cost:.6g}, max violation {result.max_violation:.2e}, "
              f"end-effector error {1000 * result.ee_error:.3f} mm (N = {problem.N}, dt = {problem.dt:g} s)")
        _print_joint_goal(problem)
        _print_goal(summary)
        _print_restart(summary)
        for f in summary.get("files", []):
            print(f"  wrote {f}")
    return 0 if result.success else 1  # goal_not_reached is no success: 1, as every status but converged


def _print_goal(solved: dict) -> None:
    """One line when the solve ends away from its frame goal (toolkit.outcome): how far, and what keeps it away."""
    goal = solved.get("goal")
    if goal and not goal["reached"]:
        print(f"  goal not reached: {goal['explanation']}")


def _print_restart(planner: dict) -> None:
    """One line when the solve was restarted from the other initial path (toolkit.methods._restart)."""
    r = planner.get("restart")
    if not r:
        return
    if "first_status" in r:
        print(f"  restarted from {r['from']}: the first solve ended {r['first_status']} with a row violated by "
              f"{r['first_max_violation']:.2e} (cost {r['first_cost']:.6g})")
    else:
        print(f"  restarted from {r['from']}, which ended {r['status']} with a row violated by "
              f"{r['max_violation']:.2e}: the first solve's result is kept")


def _print_joint_goal(problem) -> None:
    """One line when the goal cannot be reached within the windows (Problem.joint_goal)."""
    info = getattr(problem, "joint_goal_info", {})
    if info.get("source") == "ik" and not info["reached"]:
        print(f"  the goal cannot be reached within the joint windows and the travel of the horizon: the closest configuration leaves the end "
              f"effector {1000 * info['error_m']:.1f} mm away, at {', '.join(info['binding']) or 'no bound'}")
    elif info.get("source") == "ik" and not info["clear"]:
        print("  no configuration found that reaches the goal clear of the obstacles")


def _validate(args) -> int:
    from .output import check_output_dir, solution_names, write_solution
    from .validate import validate

    options = _planner_options(args)
    if args.out:  # before the two solves
        _check_out(args, lambda: check_output_dir(args.out, solution_names("ipopt")))
    problem = _load(args)
    report = validate(problem, method=args.method, backend=args.backend, **options)
    summary = {"problem": args.problem, **report.to_json()}
    failed = None
    if args.out:
        summary["files"], failed = _write(args, lambda: write_solution(
            report.problem, report.planner, args.out, summary, compare=report.ipopt))
    _print_validate(args, problem, summary)
    if failed:
        print(f"error: {failed}", file=sys.stderr)
        return 2
    return 0


def _print_validate(args, problem, summary) -> None:
    if args.json:
        print(json.dumps(summary))
        return
    p, i = summary["planner"], summary["ipopt"]
    print(f"{args.problem}: N = {problem.N}, dt = {problem.dt:g} s, {problem.nc} constraint rows per stage")
    print(f"  {'':<22}{'planner':>24}{'ipopt':>16}")
    print(f"  {'method (backend)':<22}{p['method'] + ' (' + p['backend'] + ')':>24}{'ipopt (casadi)':>16}")
    for key, label, fmt in [("status", "status", "s"), ("iterations", "iterations", "d"), ("cost", "cost", ".6g"),
                            ("max_violation", "max violation", ".2e"), ("ee_error", "final ee error (m)", ".2e"),
                            ("solve_time_s", "solve time (s)", ".3f")]:
        print(f"  {label:<22}{format(p[key], fmt):>24}{format(i[key], fmt):>16}")
    tp, ti = summary["time"]["planner"], summary["time"]["ipopt"]
    print(f"  {'set-up (s)':<22}{tp['setup_s']:>24.3f}{ti['setup_s']:>16.3f}")
    print(f"  {'wall time (s)':<22}{tp['wall_s']:>24.3f}{ti['wall_s']:>16.3f}")
    if "coarse_factor" in p:
        print(f"  planner's coarse start: {p['coarse_iterations']} iterations ({p['coarse_status']}) on a "
              f"{p['coarse_dt'] * 1e3:g} ms grid (N = {p['coarse_N']}) in {p['coarse_time_s'] * 1e3:.1f} ms, "
              "included in its solve time")
    print(f"  cost gap (J_planner - J_ipopt)/|J_ipopt| = {summary['cost_gap']:.3e}")
    print(f"  max joint-trajectory difference = {summary['max_state_diff']:.3e} rad")
    print(f"  speedup t_ipopt/t_planner: {summary['speedup_solve']:.1f}x on the solve alone, "
          f"{summary['speedup_wall']:.1f}x on the wall time with set-up (planner: {_planner_setup(p)}; "
          "Ipopt: the NLP's construction)")
    _print_restart(p)
    _print_joint_goal(problem)
    _print_goal(p)
    for f in summary.get("files", []):
        print(f"  wrote {f}")


def _planner_setup(planner: dict) -> str:
    """What the planner's set-up time holds (toolkit.validate.Timing)."""
    if planner["backend"] != "c":
        return "the joint goal"
    library = "its compiled library found in the cache" if planner["cached"] else "its library compiled (first use)"
    return f"the joint goal, the code generation, {library}"


def _reproduce(args) -> int:
    from .output import check_output_dir
    from .reproduce import reproduce

    _check_out(args, lambda: check_output_dir(args.out))
    methods = [m.strip() for m in args.methods.split(",") if m.strip()] if args.methods else None

    def stop(signum, frame):  # `kill` stops the run as Ctrl-C does: the engine's workers are shut down
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        result = reproduce(goals=args.goals, seed=args.seed, out=args.out, workers=args.workers, dt=args.dt,
                           backend=args.backend, progress=not args.json, scene=args.scene, scheduler=args.scheduler,
                           **({"methods": methods} if methods else {}))
    except KeyboardInterrupt:
        print(f"\ninterrupted: the finished trials are in {Path(args.out) / 'trials.jsonl'}; "
              "run the same command again to go on", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
    if args.json:
        print(json.dumps({"meta": result["meta"], "summary": result["summary"], "figures": result["figures"]}))
    else:
        print((Path(args.out) / "results.md").read_text())
        print(f"wrote {Path(args.out) / 'results.json'}, {Path(args.out) / 'results.md'} and {len(result['figures'])} figures")
    return 0


def _animate(args) -> int:
    from .animate import animate
    from .output import check_output_file

    _check_out(args, lambda: check_output_file(args.out))
    if args.keyframes:
        try:
            check_output_file(args.keyframes)
        except ValueError as err:
            raise ValueError(f"--keyframes: {err}") from None
    paths = animate(args.dir, out=args.out, keyframes=args.keyframes, experiment=args.experiment, method=args.method,
                    goal=args.goal)
    for p in paths:
        print(f"wrote {p}")
    return 0


def _check_collisions(args) -> int:
    from .collision import judge_folder
    from .output import check_output_file

    if not Path(args.dir).is_dir():
        raise ValueError(f"{args.dir}: no such folder (a `toolkit solve --out` or `toolkit reproduce --out` folder)")
    out = Path(args.out) if args.out else Path(args.dir) / "collisions.json"
    _check_out(args, lambda: check_output_file(out))
    if args.stride < 1:
        raise ValueError(f"--stride must be a whole number >= 1, got {args.stride}")
    verdict = judge_folder(args.dir, stride=args.stride)
    out.write_text(json.dumps(verdict, indent=2))
    if args.json:
        print(json.dumps(verdict))
    else:
        for e in verdict["trajectories"]:
            c = e["closest"]
            where = "no pair" if c is None else (f"{1000 * c['distance']:.2f} mm between {c['a']} and {c['b']}, "
                                                 f"stage {c['stage']} (t = {e['closest_time_s']:.3f} s)")
            print(f"{e['trajectory']} ({e['motion']}, {e['geometry']}): min {where}; "
                  f"{len(e['pairs_in_collision'])} pairs in collision")
        c = verdict["closest"]
        if c is not None:
            print(f"closest: {1000 * c['distance']:.2f} mm, {c['a']} and {c['b']} ({c['kind']}), {c['trajectory']} "
                  f"({c['motion']}) stage {c['stage']}, t = {c['time_s']:.3f} s")
        print(f"{'collision in ' + ', '.join(verdict['collided']) if verdict['collided'] else 'no collision'} "
              f"(coal, stride {args.stride}, penetration beyond {1000 * verdict['trajectories'][0]['tolerance_m']:g} mm)")
        print(f"wrote {out}")
    return 1 if verdict["collided"] else 0


def _bench(args) -> int:
    from .bench import run
    from .output import check_output_file

    if args.out:  # before the minutes of timing
        _check_out(args, lambda: check_output_file(args.out))
    log = (lambda *a, **k: print(*a, file=sys.stderr, **k)) if args.json else print
    result = run(repeats=args.repeats, python=not args.no_python, ipopt=not args.no_ipopt,
                 scale=not args.no_scaling, log=log, torque_only=args.torque)
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2))
        log(f"wrote {args.out}")
    if args.json:
        print(json.dumps(result))
    return 0


def _export(args) -> int:
    from .codegen.export import build_package, export_package, run_example

    options = _planner_options(args)
    before = _export_folder(args.out, args.force)
    problem = _load(args)
    package = export_package(problem, args.out, method=args.method, name=Path(args.problem).stem, **options)
    files = [str(f.relative_to(package.directory)) for f in package.files]
    summary = {"problem": args.problem, "method": args.method, "out": str(package.directory), "N": problem.N,
               "dt": problem.dt, "export_time_s": package.export_time, "files": files}
    if before:
        summary["replaced"] = sorted(set(before) & set(files))
        summary["kept"] = sorted(set(before) - set(files))
    if args.build:
        try:
            built = build_package(package.directory)
            run = run_example(built.executable)
        except RuntimeError as err:
            print(f"error: {err}", file=sys.stderr)
            return 1
        summary["build"] = {"executable": str(built.executable), "configure_time_s": built.configure_time,
                            "build_time_s": built.build_time}
        summary["example"] = {k: run[k] for k in ("status", "iterations", "cost", "solve_time_s",
                                                  "heap_allocations_during_solve")}
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"{args.problem}: wrote a C package to {package.directory} ({len(package.files)} files, N = {problem.N}, "
          f"dt = {problem.dt:g} s, {args.method}); build: cmake -S {package.directory} -B {package.directory}/build "
          f"&& cmake --build {package.directory}/build")
    if before:
        print(f"  replaced {len(summary['replaced'])} files of the folder{_some(summary['replaced'])}; "
              f"kept {len(summary['kept'])} other files{_grouped(summary['kept'])}")
    if args.build:
        e = summary["example"]
        print(f"  built {built.executable} in {built.configure_time + built.build_time:.1f} s; example: {e['status']} "
              f"in {e['iterations']} iterations, {1000 * e['solve_time_s']:.2f} ms, cost {e['cost']:.6g}, "
              f"heap allocations during the solve: {e['heap_allocations_during_solve']}")
    return 0


def _export_folder(out: str, force: bool) -> list[str]:
    """The files already in the export folder (relative paths), checked before any work: an existing
    file is an error, and so is a non-empty folder without ``--force``."""
    folder = Path(out).expanduser()
    if not folder.exists():
        return []
    if not folder.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    entries = sorted(p.name + ("/" if p.is_dir() else "") for p in folder.iterdir())
    if entries and not force:
        raise ValueError(f"--out {out}: the folder is not empty ({len(entries)} entries{_some(entries)}); pass "
                         "--force to write the package over it (its files are replaced, others are kept)")
    return [str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file() or p.is_symlink()]


def _some(names: list[str], n: int = 5) -> str:
    return f": {', '.join(names[:n])}{', ...' if len(names) > n else ''}" if names else ""


def _grouped(paths: list[str]) -> str:
    """Paths grouped by their top-level folder: ``build/ (120 files), notes.txt``."""
    groups: dict[str, int] = {}
    for p in paths:
        top, sep, _ = p.partition("/")
        groups[top + sep] = groups.get(top + sep, 0) + 1
    return _some([f"{g} ({n} file{'s' if n != 1 else ''})" if g.endswith("/") else g for g, n in groups.items()])


class _UsageError(Exception):
    """A command-line syntax error (argparse's), reported in one line by main()."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse prints the usage and exits; main() prints one line instead
        raise _UsageError(f"{self.prog}: {message} (see {self.prog} --help)")


def _add_planner_options(p) -> None:
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="a planner option (field of toolkit.planner.ilqr.ILQROptions), e.g. --option max_iter=200")
    p.add_argument("--coarse-dt", type=_seconds, default=None, metavar="SECONDS",
                   help="grid step of the coarse start (default 0.01 s, as plan(); 0: no coarse start)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="toolkit", description="Constrained trajectory planning for redundant robot arms (CasADi, Pinocchio).")
    verbs = parser.add_subparsers(dest="verb", required=True)

    p = verbs.add_parser("robots", help="list the robots that can be loaded by name, with their planned joints")
    p.add_argument("--json", action="store_true", help="print one JSON list")
    p.set_defaults(run=_robots)

    p = verbs.add_parser("robot", help="load one robot (a name or a URDF path) and print its model summary")
    p.add_argument("name", help="a name from `toolkit robots` or a path to a .urdf file")
    p.add_argument("--ee-frame", default=None, help="end-effector frame (default: the robot's)")
    p.add_argument("--lock", action="append", default=[], metavar="JOINT=VALUE",
                   help="lock a non-planned joint at a value, e.g. --lock torso_lift_joint=0.2")
    p.set_defaults(run=_robot)

    p = verbs.add_parser("solve", help="solve a problem (a name in problems/ or a .py file defining make_problem)")
    p.add_argument("problem")
    p.add_argument("--method", default="optimal-adapt",
                   help="optimal-adapt (default), optimal-lqr, adapt or ipopt")
    p.add_argument("--backend", default=None, help="implementation of the method (default: the method's own)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a make_problem keyword; VALUE is JSON if it parses, e.g. --set dt=0.01")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, metavar="DIR", help="write trajectory.npz, result.json, trajectory.png and scene.png")
    _add_planner_options(p)
    p.set_defaults(run=_solve)

    p = verbs.add_parser("validate", help="solve with the planner and with Ipopt on the same problem; compare")
    p.add_argument("problem")
    p.add_argument("--method", default="optimal-adapt", help="planner method (default: optimal-adapt)")
    p.add_argument("--backend", default=None, help="planner backend")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a make_problem keyword")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, metavar="DIR", help="write both trajectories, result.json and a plot")
    _add_planner_options(p)
    p.set_defaults(run=_validate)

    p = verbs.add_parser("reproduce", help="the paper's two experiments: goals x five methods, executed in simulation")
    p.add_argument("--goals", type=int, default=30, help="number of end-effector goals (default 30)")
    p.add_argument("--seed", type=int, default=0, help="seed of the goals and of the sampling planners")
    p.add_argument("--out", default="reproduce_out", metavar="DIR", help="where results and figures go")
    p.add_argument("--workers", type=int, default=2, help="worker processes of the local Dask cluster (default 2)")
    p.add_argument("--dt", type=float, default=0.01, help="planning step, s (execution is always at 1 ms)")
    p.add_argument("--backend", default=None, help="planner backend of the optimal methods")
    p.add_argument("--scene", default="free", help="free (default: no obstacles) or shelf (a table and a shelf)")
    p.add_argument("--methods", default=None, metavar="M1,M2",
                   help="a subset of optimal-adapt,optimal-lqr,adapt,rrt,est (default: all five)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a Dask scheduler, e.g. tcp://HOST:8786 (default: a local cluster of --workers processes)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON (no progress bar)")
    p.set_defaults(run=_reproduce)

    p = verbs.add_parser("animate", help="a self-contained 3D animation (HTML) of what solve --out or reproduce --out wrote")
    p.add_argument("dir", help="a folder written by `toolkit solve --out` or `toolkit reproduce --out`")
    p.add_argument("--out", required=True, metavar="FILE.html", help="the HTML file (opens offline in a browser)")
    p.add_argument("--keyframes", default=None, metavar="FILE.png", help="also write a PNG strip of five moments")
    p.add_argument("--experiment", default="unconstrained", help="reproduce folders: unconstrained (default) or constrained")
    p.add_argument("--method", default="optimal-adapt", help="reproduce folders: the method (default optimal-adapt)")
    p.add_argument("--goal", type=int, default=0, help="reproduce folders: the goal index (0-2 are kept; default 0)")
    p.set_defaults(run=_animate)

    p = verbs.add_parser("check-collisions", help="judge what solve --out or reproduce --out wrote by coal's exact "
                         "distances between the URDF's collision geometry, the obstacles and the robot's own links")
    p.add_argument("dir", help="a folder written by `toolkit solve --out` or `toolkit reproduce --out`")
    p.add_argument("--stride", type=int, default=1, help="judge every STRIDE-th stage and the last (default 1: all)")
    p.add_argument("--out", default=None, metavar="FILE.json", help="where the JSON goes (default DIR/collisions.json)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_check_collisions)

    p = verbs.add_parser("bench", help="time the headline problem (N = 5000): C backend, NumPy backend, Ipopt")
    p.add_argument("--repeats", type=int, default=5, help="C solves per problem (median reported)")
    p.add_argument("--no-python", action="store_true", help="skip the NumPy backend (minutes at N = 5000)")
    p.add_argument("--no-ipopt", action="store_true", help="skip Ipopt")
    p.add_argument("--no-scaling", action="store_true", help="skip the scaling study in N")
    p.add_argument("--torque", action="store_true",
                   help="only the torque-level comparison: panda_torque, Crocoddyl FDDP / BoxFDDP against the C "
                        "backend (needs the bench extra)")
    p.add_argument("--json", action="store_true", help="print one JSON object (the log goes to stderr)")
    p.add_argument("--out", default=None, metavar="FILE", help="also write the JSON to FILE")
    p.set_defaults(run=_bench)

    p = verbs.add_parser("export", help="write a standalone C package (CMake, no Python) that solves a problem")
    p.add_argument("problem", help="a name in problems/ or a .py file defining make_problem")
    p.add_argument("--out", required=True, metavar="DIR", help="the package folder")
    p.add_argument("--method", default="optimal-adapt", help="optimal-adapt (default) or optimal-lqr")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a make_problem keyword")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="a solver option (ILQROptions field) bundled in the package, e.g. --option max_iter=100")
    p.add_argument("--coarse-dt", type=_seconds, default=None, metavar="SECONDS",
                   help="grid step of the bundled coarse start (default 0.01 s; 0: none in the package)")
    p.add_argument("--force", action="store_true",
                   help="write into a non-empty --out folder (the package's files are replaced, others kept)")
    p.add_argument("--build", action="store_true", help="also build the package with cmake and run its example")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=_export)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one verb; a wrong input (usage, a value, a file, an output path, memory) is one line
    ``error: ...`` on stderr and exit status 2."""
    try:
        args = build_parser().parse_args(argv)
        return args.run(args)
    except (_UsageError, ValueError, TypeError, OSError) as err:
        return _error(str(err))
    except MemoryError as err:
        return _error(f"out of memory: {err}" if str(err) else "out of memory")


def _error(message: str) -> int:
    print("error: " + " ".join(message.split()), file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
