"""Writing a solved trajectory: NPZ arrays and a PNG plot.

``trajectory.npz`` holds t (N+1,) in s, xs (N+1, nq) in rad, us (N, nq) in rad/s, ee (N+1, 3) in m,
goal (3,) (NaN without a position goal), joint_names (nq,); ``result.json`` the solve summary;
``trajectory.png`` the end-effector x/y/z, the joint angles and the obstacles' and constraints'
clearances over time.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np


def solution_names(compare_method: str | None = None) -> list[str]:
    """The files :func:`write_solution` writes (``compare_method``: the method of its ``compare``)."""
    return ["trajectory.npz"] + ([f"trajectory_{compare_method}.npz"] if compare_method else []) + \
        ["result.json", "trajectory.png"]


def check_output_dir(out_dir, names=()) -> Path:
    """Check, without writing anything, that ``out_dir`` can be created (or is a folder) and that
    the files ``names`` can be written in it: ValueError naming the path otherwise. For use before
    a long computation whose result would go there."""
    out = Path(out_dir).expanduser()
    if out.exists():
        if not out.is_dir():
            raise ValueError(f"output folder {out} exists and is not a folder")
        for name in names:
            if (out / name).is_dir():
                raise ValueError(f"output folder {out}: {name} is a folder, cannot write the file {name}")
        if not os.access(out, os.W_OK | os.X_OK):
            raise ValueError(f"output folder {out} is not writable")
        return out
    parent = out.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"output folder {out} cannot be created: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"output folder {out} cannot be created: {parent} is not writable")
    return out


def check_output_file(path) -> Path:
    """Check, without writing anything, that the file ``path`` can be written: ValueError naming it."""
    path = Path(path).expanduser()
    if path.is_dir():
        raise ValueError(f"output file {path} is a folder")
    check_output_dir(path.absolute().parent)
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"output file {path} is not writable")
    return path


def write_solution(problem, result, out_dir, summary: dict | None = None, compare=None) -> list[Path]:
    """Write trajectory.npz, result.json and trajectory.png; ``compare``: a second result (e.g. Ipopt)
    drawn dashed in the plot and saved as trajectory_<method>.npz. (:func:`check_output_dir` checks
    the folder beforehand.)"""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = [_write_npz(problem, result, out / "trajectory.npz")]
    if compare is not None:
        files.append(_write_npz(problem, compare, out / f"trajectory_{compare.method}.npz"))
    js = out / "result.json"
    js.write_text(json.dumps(summary if summary is not None else result.to_json(problem), indent=2))
    png = out / "trajectory.png"
    plot_trajectory(problem, [result] + ([compare] if compare is not None else []), png)
    return files + [js, png]


def _write_npz(problem, result, path: Path) -> Path:
    goal = problem.goal if problem.goal is not None else np.full(3, np.nan)  # NaN: no position goal
    np.savez(path, t=problem.times, xs=result.xs, us=result.us, ee=problem.ee_positions(result.xs),
             goal=goal, joint_names=np.array(problem.robot.joint_names))
    return path


def _clearance_curves(problem, xs) -> list[tuple[str, np.ndarray]]:
    """(label, smallest row per stage) of each obstacle (over the link spheres) and each constraint."""
    if not problem.nc:
        return []
    rho = problem.clearances(xs)
    names, kinds = problem.constraint_names, problem.constraint_kinds
    curves = []
    for b, obstacle in enumerate(problem.obstacles):
        rows = [k for k, n in enumerate(names) if kinds[k] == "obstacle" and n.endswith(f"~obstacle{b}")]
        if rows:
            curves.append((f"{obstacle.kind} {b} (m)", rho[:, rows].min(axis=1)))
    for con in problem.constraints:
        rows = [k for k, n in enumerate(names)  # its rows: the name, then "[j]", ">=" or "<="
                if kinds[k] == "custom" and n.startswith(con.name) and n[len(con.name)] in "[<>"]
        if rows:
            curves.append((f"{con.name}", rho[:, rows].min(axis=1)))
    return curves


def plot_trajectory(problem, results, path) -> None:
    """End-effector x/y/z, joint angles (windows shaded, active bounds drawn) and, with obstacles or
    constraints, their smallest clearance over time; the first result solid, the others dashed;
    legends beside the axes, off the curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = results if isinstance(results, (list, tuple)) else [results]
    t = problem.times
    curves = [_clearance_curves(problem, r.xs) for r in results]
    panels = 3 if curves[0] else 2
    fig, axes = plt.subplots(panels, 1, figsize=(10, 3.4 * panels), sharex=True)
    ax_ee, ax_q = axes[0], axes[1]
    styles = ["-", "--", ":", "-."]
    for n, result in enumerate(results):
        ee = problem.ee_positions(result.xs)
        for k, axis in enumerate("xyz"):
            ax_ee.plot(t, ee[:, k], color=f"C{k}", ls=styles[n % 4],
                       label=f"{axis} ({result.method})" if len(results) > 1 else axis)
        for k, name in enumerate(problem.robot.joint_names):
            ax_q.plot(t, result.xs[:, k], color=f"C{k}", ls=styles[n % 4], lw=1.2,
                      label=name if n == 0 else None)
        if panels == 3:
            for c, (label, values) in enumerate(curves[n]):
                axes[2].plot(t, values, color=f"C{c}", ls=styles[n % 4], label=label if n == 0 else None)
    if problem.goal is not None:
        for k in range(3):
            ax_ee.axhline(problem.goal[k], color=f"C{k}", ls=(0, (1, 3)), lw=0.8)
    main = results[0]
    for k in range(problem.nq):
        if problem.robot.lower[k] != problem.lower[k] or problem.robot.upper[k] != problem.upper[k]:
            ax_q.axhspan(problem.lower[k], problem.upper[k], color=f"C{k}", alpha=0.15)
            for bound in (problem.lower[k], problem.upper[k]):  # a bound the plan reaches: drawn
                if np.any(np.abs(main.xs[1:, k] - bound) < 1e-6):
                    ax_q.axhline(bound, color=f"C{k}", lw=0.8, ls=(0, (4, 2)))
    note = ""
    if len(results) > 1:
        gap = max(float(np.max(np.abs(problem.ee_positions(r.xs) - problem.ee_positions(main.xs)))) for r in results[1:])
        note = f"; the curves coincide (largest end-effector difference {1000 * gap:.3f} mm)" if gap < 1e-3 else \
            f"; largest end-effector difference {1000 * gap:.1f} mm"
    ax_ee.set_ylabel("end-effector position (m)")
    goal = "dotted: goal" if problem.goal is not None else "no position goal"
    ax_ee.set_title(f"{problem.robot.name}: {' vs '.join(f'{r.method} ({r.backend})' for r in results)}\n"
                    f"status {main.status}, final error {1000 * main.ee_error:.2f} mm; {goal}{note}", fontsize=10)
    legend = dict(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    ax_ee.legend(**legend)
    ax_q.set_ylabel("joint angle (rad)")
    ax_q.legend(title="shaded: a tightened window;\ndashed: a bound reached", title_fontsize=7, **legend)
    if panels == 3:
        axes[2].axhline(0.0, color="k", lw=0.8)
        axes[2].set_ylabel("smallest clearance")
        axes[2].legend(title="obstacles (m), constraints;\n0: the boundary", title_fontsize=7, **legend)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
