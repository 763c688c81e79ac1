"""The results as Markdown, beside the paper's Table I and its constrained-case numbers."""

from __future__ import annotations

import math

# [BVJ] Table I (unconstrained, 30 goals): RMSE (m), completion (%), mean total time (s), STD (s)
PAPER_TABLE = {
    "optimal-adapt": (0.109, 91, 7.226, 2.408),
    "optimal-lqr": (0.153, 91, 11.812, 5.065),
    "adapt": (0.156, 91, 10.250, 1.998),
    "est": (0.223, 78, 5.199, 7.271),
    "rrt": (0.188, 66, 6.504, 6.197),
}
# [BVJ] constrained case: mean end-effector error of the successful plans (m)
PAPER_CONSTRAINED_ERROR = {"optimal-adapt": 0.223, "optimal-lqr": 0.286}
NAMES = {"optimal-adapt": "Optimal-Adapt", "optimal-lqr": "Optimal-LQR", "adapt": "Adapt", "est": "EST", "rrt": "RRT"}


def _f(value, fmt):
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, fmt)


def markdown_table(result: dict) -> str:
    meta, summary = result["meta"], result["summary"]
    lines = [f"Run: `{meta['command']}` ({meta['wall_time_s']:.0f} s wall, backend {meta['backend']}).", "",
             "**Unconstrained** (ours | paper's Table I)", "",
             "| method | RMSE (m) | completion (%) | mean total time (s) | STD (s) | mean planning time (s) |",
             "|---|---|---|---|---|---|"]
    for method, row in summary.get("unconstrained", {}).items():
        p = PAPER_TABLE.get(method)
        lines.append(f"| {NAMES[method]} | {row['rmse_m']:.3f} \\| {p[0]:.3f} | {row['completion_pct']:.0f} \\| {p[1]} "
                     f"| {row['mean_total_time_s']:.3f} \\| {p[2]:.3f} | {row['std_total_time_s']:.3f} \\| {p[3]:.3f} "
                     f"| {row['mean_planning_time_s']:.3f} |")
    lines += ["", "**Constrained** (one joint's window q0 ± 0.1 rad per goal, rotating over the joints)", "",
              "| method | success (%) | constraints kept (%) | mean RMSE of successful plans (m) | "
              "mean final error of successful plans (m) | paper: mean end-effector error (m) |",
              "|---|---|---|---|---|---|"]
    for method, row in summary.get("constrained", {}).items():
        paper = PAPER_CONSTRAINED_ERROR.get(method)
        lines.append(f"| {NAMES[method]} | {row['completion_pct']:.0f} | {row['constraints_kept_pct']:.0f} | "
                     f"{_f(row['rmse_successful_m'], '.3f')} | {_f(row['final_error_successful_m'], '.4f')} | "
                     f"{_f(paper, '.3f')} |")
    return "\n".join(lines) + "\n"
