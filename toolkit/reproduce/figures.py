"""The paper's figures, from the example goal's executed trajectories and all trials."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .experiments import METHODS
from .table import NAMES

COLOURS = {"optimal-adapt": "C0", "optimal-lqr": "C1", "adapt": "C2", "rrt": "C3", "est": "C4"}


def write_figures(examples: dict, trials: list, goal, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    paths = []

    # 1. end-effector x/y/z over time, example goal, all methods (time from the start of planning)
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    for method in METHODS:
        tr = examples.get(("unconstrained", method))
        if tr is None:
            continue
        t = tr["t"] + tr["planning_time"]
        for k, ax in enumerate(axes):
            ax.plot(t, tr["ee"][:, k], color=COLOURS[method], label=NAMES[method])
    for k, ax in enumerate(axes):
        ax.axhline(goal[k], color="k", ls="--", lw=0.8)
        ax.set_ylabel(f"{'xyz'[k]} (m)")
    axes[0].set_title("End effector to (%.2f, %.2f, %.2f) m; time includes planning; dashed: goal" % tuple(goal),
                      fontsize=10)
    axes[0].legend(ncol=5, fontsize=8, loc="best")
    axes[-1].set_xlabel("time since the start of planning (s)")
    paths.append(_save(fig, out / "ee_xyz.png", plt))

    # 2. joint errors, Adapt vs Optimal-Adapt
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, method in zip(axes, ("adapt", "optimal-adapt")):
        tr = examples.get(("unconstrained", method))
        if tr is None:
            continue
        err = tr["q_goal"] - tr["q"]
        for j in range(err.shape[1]):
            ax.plot(tr["t"], err[:, j], label=f"joint {j + 1}")
        ax.axhline(0, color="k", lw=0.6)
        ax.set_title(f"({'ab'[axes.tolist().index(ax)]}) {NAMES[method]}", fontsize=10)
        ax.set_xlabel("execution time (s)")
    axes[0].set_ylabel("joint goal − executed joint angle (rad)")
    if axes[1].get_legend_handles_labels()[0]:
        axes[1].legend(fontsize=8, ncol=2)
    paths.append(_save(fig, out / "joint_errors.png", plt))

    # 3. the restricted joint 1 over time, band shaded
    fig, ax = plt.subplots(figsize=(8, 4))
    window = None
    for method in METHODS:
        tr = examples.get(("constrained", method))
        if tr is None:
            continue
        window = tr["window"]
        ax.plot(tr["t"], tr["q"][:, 0], color=COLOURS[method], label=NAMES[method])
    if window:
        ax.axhspan(window[0], window[1], color="0.5", alpha=0.25, label="allowed window")
    ax.set_xlabel("execution time (s)")
    ax.set_ylabel("joint 1, shoulder pan (rad)")
    ax.set_title("Constrained case: joint 1 held to ±0.1 rad (executed)", fontsize=10)
    ax.legend(fontsize=8, ncol=3)
    paths.append(_save(fig, out / "restricted_joint.png", plt))

    # 4. success rate and RMSE per method, both experiments
    fig, (ax_s, ax_r) = plt.subplots(1, 2, figsize=(10, 4))
    width = 0.38
    x = np.arange(len(METHODS))
    for n, experiment in enumerate(("unconstrained", "constrained")):
        rate, rmse = [], []
        for method in METHODS:
            ts = [t for t in trials if t.experiment == experiment and t.method == method]
            ok = [t for t in ts if t.success]
            rate.append(100 * len(ok) / len(ts) if ts else 0)
            rmse.append(np.mean([t.rmse for t in ok]) if ok else 0)
        ax_s.bar(x + (n - 0.5) * width, rate, width, label=experiment)
        ax_r.bar(x + (n - 0.5) * width, rmse, width, label=experiment)
    for ax in (ax_s, ax_r):
        ax.set_xticks(x, [NAMES[m] for m in METHODS], fontsize=8)
    ax_s.set_ylim(0, 115)
    ax_s.legend(fontsize=8, loc="upper center", ncol=2)
    ax_r.legend(fontsize=8, loc="upper left")
    ax_s.set_ylabel("success rate (%)")
    ax_r.set_ylabel("mean end-effector RMSE of successful plans (m)")
    paths.append(_save(fig, out / "performance.png", plt))

    # 5. every trial's planning time per method (the paper: 0.005-20 s for the sampling planners)
    fig, ax = plt.subplots(figsize=(9, 4))
    rng = np.random.default_rng(0)  # horizontal jitter only, so that equal times stay visible
    for n, experiment in enumerate(("unconstrained", "constrained")):
        for k, method in enumerate(METHODS):
            times = [t.planning_time for t in trials if t.experiment == experiment and t.method == method]
            if times:
                ax.scatter(k + (n - 0.5) * 0.38 + rng.uniform(-0.1, 0.1, len(times)), times, s=12,
                           color=COLOURS[method], marker="o" if n == 0 else "^", alpha=0.7,
                           label=experiment if k == 0 else None)
    ax.set_yscale("log")
    ax.set_xticks(np.arange(len(METHODS)), [NAMES[m] for m in METHODS], fontsize=8)
    ax.set_ylabel("planning time (s)")
    ax.set_title("Planning time of every trial (circles: unconstrained, triangles: constrained)", fontsize=10)
    ax.grid(axis="y", lw=0.3, alpha=0.5)
    paths.append(_save(fig, out / "planning_times.png", plt))
    return paths


def _save(fig, path: Path, plt) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
