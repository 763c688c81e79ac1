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
    scene = meta.get("scene", "free")
    in_scene = scene != "free"
    lines = [f"Run: `{meta['command']}` ({meta['wall_time_s']:.0f} s wall, backend {meta['backend']}, scene {scene}; "
             f"{meta.get('trials_run', '?')} trials run, {meta.get('trials_found_on_disk', 0)} found on disk).", "",
             "**Unconstrained** (ours | paper's Table I)", "",
             "| method | RMSE (m) | completion (%) | mean total time (s) | STD (s) | mean planning time (s) "
             "| planning time min–max (s) |" + (" collisions (%) | min clearance (m) |" if in_scene else ""),
             "|---|---|---|---|---|---|---|" + ("---|---|" if in_scene else "")]
    for method, row in summary.get("unconstrained", {}).items():
        if not row["n"]:
            lines.append(f"| {NAMES[method]} | every trial failed ({row['failed']}) |")
            continue
        p = PAPER_TABLE.get(method)
        line = (f"| {NAMES[method]} | {row['rmse_m']:.3f} \\| {p[0]:.3f} | {row['completion_pct']:.0f} \\| {p[1]} "
                f"| {row['mean_total_time_s']:.3f} \\| {p[2]:.3f} | {row['std_total_time_s']:.3f} \\| {p[3]:.3f} "
                f"| {row['mean_planning_time_s']:.3f} | {_range(row)} |")
        lines.append(line + (_scene_cells(row) if in_scene else ""))
    lines += ["", "**Constrained** (one joint's window q0 ± 0.1 rad per goal, rotating over the joints)", "",
              "| method | success (%) | constraints kept (%) | mean RMSE of successful plans (m) | "
              "mean final error of successful plans (m) | paper: mean end-effector error (m) |"
              + (" collisions (%) | min clearance (m) |" if in_scene else ""),
              "|---|---|---|---|---|---|" + ("---|---|" if in_scene else "")]
    for method, row in summary.get("constrained", {}).items():
        if not row["n"]:
            lines.append(f"| {NAMES[method]} | every trial failed ({row['failed']}) |")
            continue
        paper = PAPER_CONSTRAINED_ERROR.get(method)
        line = (f"| {NAMES[method]} | {row['completion_pct']:.0f} | {row['constraints_kept_pct']:.0f} | "
                f"{_f(row['rmse_successful_m'], '.3f')} | {_f(row['final_error_successful_m'], '.4f')} | "
                f"{_f(paper, '.3f')} |")
        lines.append(line + (_scene_cells(row) if in_scene else ""))
    if result.get("regions"):
        lines += _region_table(result)
    sampling = [(e, m, row) for e, rows in summary.items() for m, row in rows.items() if "sampling_solved_pct" in row]
    if sampling:
        lines += ["", "**Sampling planners** (OMPL's own statistics)", "",
                  "| experiment | method | exact solution within the limit (%) | mean tree size (states) "
                  "| planning time min–max (s) |", "|---|---|---|---|---|"]
        for experiment, method, row in sampling:
            lines.append(f"| {experiment} | {NAMES[method]} | {row['sampling_solved_pct']:.0f} | "
                         f"{row['mean_tree_states']:.0f} | {_range(row)} |")
    if result.get("failed_trials"):
        lines += ["", f"**Failed trials** ({len(result['failed_trials'])}: they raised, so they are in no row above; "
                      "their tracebacks are in results.json)", ""]
        for f in result["failed_trials"]:
            lines.append(f"- {f['experiment']} goal {f['goal_index']} {NAMES[f['method']]}: {f['error']} "
                         f"({f['attempts']} attempt{'s' if f['attempts'] > 1 else ''})")
    return "\n".join(lines) + "\n"


def _range(row) -> str:
    return f"{row['min_planning_time_s']:.3f}–{row['max_planning_time_s']:.3f}" if "min_planning_time_s" in row else "–"


def _scene_cells(row) -> str:
    return f" {row['collision_pct']:.0f} | {_f(row.get('min_clearance_m'), '.4f')} |"


def _region_table(result) -> list[str]:
    """Success (%) of each method per goal region of the scene (the example goal is 'other')."""
    regions = result["regions"]
    names = list(dict.fromkeys(regions))
    methods = [m for m in ("optimal-adapt", "optimal-lqr", "adapt", "rrt", "est") if any(t["method"] == m for t in result["trials"])]
    lines = ["", "**Success by goal region** (unconstrained / constrained, %; goals per region in brackets)", "",
             "| region | " + " | ".join(NAMES[m] for m in methods) + " |", "|---|" + "---|" * len(methods)]
    for region in names:
        goals = {g for g, r in enumerate(regions) if r == region}
        cells = []
        for method in methods:
            rates = []
            for experiment in ("unconstrained", "constrained"):
                ts = [t for t in result["trials"] if t["method"] == method and t["experiment"] == experiment
                      and t["goal_index"] in goals]
                rates.append(f"{100 * sum(t['success'] for t in ts) / len(ts):.0f}" if ts else "–")
            cells.append(" / ".join(rates))
        lines.append(f"| {region} ({len(goals)}) | " + " | ".join(cells) + " |")
    return lines
