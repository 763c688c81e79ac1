"""Writing a solved trajectory: NPZ arrays and a PNG plot.

``trajectory.npz`` holds t (N+1,) in s, xs (N+1, nq) in rad, us (N, nq) in rad/s, ee (N+1, 3) in m,
goal (3,), joint_names (nq,); ``result.json`` the solve summary; ``trajectory.png`` the end-effector
x/y/z and the joint angles over time.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def write_solution(problem, result, out_dir, summary: dict | None = None) -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ee = problem.ee_positions(result.xs)
    npz = out / "trajectory.npz"
    np.savez(npz, t=problem.times, xs=result.xs, us=result.us, ee=ee, goal=problem.goal,
             joint_names=np.array(problem.robot.joint_names))
    js = out / "result.json"
    js.write_text(json.dumps(summary if summary is not None else result.to_json(problem), indent=2))
    png = out / "trajectory.png"
    plot_trajectory(problem, result, png)
    return [npz, js, png]


def plot_trajectory(problem, result, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, ee = problem.times, problem.ee_positions(result.xs)
    fig, (ax_ee, ax_q) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for k, (axis, colour) in enumerate(zip("xyz", ("C0", "C1", "C2"))):
        ax_ee.plot(t, ee[:, k], color=colour, label=f"{axis}")
        ax_ee.axhline(problem.goal[k], color=colour, ls="--", lw=0.8)
    ax_ee.set_ylabel("end-effector position (m)")
    ax_ee.set_title(f"{problem.robot.name}: {result.method} ({result.backend}), status {result.status}, "
                    f"final error {1000 * result.ee_error:.2f} mm")
    ax_ee.legend(title="dashed: goal", ncol=3, loc="best")
    for k, name in enumerate(problem.robot.joint_names):
        line, = ax_q.plot(t, result.xs[:, k], label=name)
        if problem.robot.lower[k] != problem.lower[k] or problem.robot.upper[k] != problem.upper[k]:
            ax_q.axhspan(problem.lower[k], problem.upper[k], color=line.get_color(), alpha=0.15)
    ax_q.set_xlabel("time (s)")
    ax_q.set_ylabel("joint angle (rad)")
    ax_q.legend(fontsize=7, ncol=2, loc="best", title="shaded: tightened windows", title_fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
