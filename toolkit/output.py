"""Writing a solved trajectory: NPZ arrays and two PNG plots.

``trajectory.npz`` holds t (N+1,) in s, xs (N+1, nx) the states (q in rad; then v at the torque and
acceleration levels), us (N, nu) the controls (rad/s; rad/s^2 or N m), ee (N+1, 3) in m,
goal (3,) (NaN without a position goal), joint_names (nq,); ``result.json`` the solve summary;
``trajectory.png`` the end-effector x/y/z, the joint angles, at the torque and acceleration levels
the joint velocities and torques, the orientation error of pose goals, and the obstacles' and
constraints' clearances over time; ``scene.png`` the obstacles, the end-effector path and the arm's link spheres
at the start and the end, seen from above (x-y) and from the side (x-z).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np


def solution_names(compare_method: str | None = None) -> list[str]:
    """The files :func:`write_solution` writes (``compare_method``: the method of its ``compare``)."""
    return ["trajectory.npz"] + ([f"trajectory_{compare_method}.npz"] if compare_method else []) + \
        ["result.json", "trajectory.png", "scene.png"]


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
    """Write trajectory.npz, result.json, trajectory.png and scene.png; ``compare``: a second result
    (e.g. Ipopt) drawn dashed in the plots and saved as trajectory_<method>.npz.
    (:func:`check_output_dir` checks the folder beforehand.)"""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = [_write_npz(problem, result, out / "trajectory.npz")]
    if compare is not None:
        files.append(_write_npz(problem, compare, out / f"trajectory_{compare.method}.npz"))
    js = out / "result.json"
    js.write_text(json.dumps(summary if summary is not None else result.to_json(problem), indent=2))
    results = [result] + ([compare] if compare is not None else [])
    png, scene = out / "trajectory.png", out / "scene.png"
    plot_trajectory(problem, results, png)
    plot_scene(problem, results, scene)
    return files + [js, png, scene]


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


@dataclass(frozen=True)
class Panel:
    """One panel of trajectory.png beyond the end effector and the joint angles: ``values`` (K, m)
    at the times ``t`` (K,), one curve per ``labels``, and ``limit`` (m,) drawn at +-limit where finite."""

    ylabel: str
    title: str
    t: np.ndarray
    values: np.ndarray
    labels: list
    limit: np.ndarray | None = None


def motion_panels(problem, xs, us) -> list[Panel]:
    """The panels a result has beyond position: at the torque and acceleration levels the joint
    velocities (the state's v) and torques (the controls at the torque level; at the acceleration level
    the inverse dynamics of (q, v, u), what the drives would have to give), and for each terminal
    orientation goal the angle between the frame's rotation and the goal's over time."""
    import pinocchio as pin

    robot, nq, t = problem.robot, problem.nq, problem.times
    xs, us = np.asarray(xs, float), np.asarray(us, float)
    panels = []
    if problem.dynamics_kind in ("torque", "acceleration"):
        q, v = xs[:, :nq], xs[:, nq:2 * nq]
        vmax = problem.velocity_limit
        panels.append(Panel("joint velocity (rad/s)", "dashed: the velocity limits" if np.isfinite(vmax).any() else "",
                            t, v, robot.joint_names, vmax))
        if problem.dynamics_kind == "torque":
            tau, effort, title = us[:, :nq], problem.control_limit, "the controls"
            title += "; dashed: the effort limits" if np.isfinite(effort).any() else ""
        else:
            tau, effort = np.array(robot.rnea().map(problem.N)(q[:-1].T, v[:-1].T, us[:, :nq].T)).T, None
            title = "inverse dynamics of the accelerations"
        panels.append(Panel("joint torque (N m)", title, t[:-1], tau, robot.joint_names, effort))
    for cost in problem.costs:
        frame, _, rotation = cost.spec.frame_goal or (None, None, None)
        if cost.stage != "terminal" or rotation is None:
            continue
        R_goal = problem.params[rotation].reshape(3, 3)
        fk = robot.fk(frame)
        angle = [np.degrees(np.linalg.norm(pin.log3(R_goal.T @ np.array(fk(q)[1])))) for q in xs[:, :nq]]
        panels.append(Panel("orientation error (deg)", "the angle of R_goal^T R", t, np.c_[angle],
                            [frame or robot.ee_frame]))
    return panels


def plot_trajectory(problem, results, path) -> None:
    """End-effector x/y/z, joint angles (windows shaded, active bounds drawn), the motion panels
    (:func:`motion_panels`: velocities and torques at the torque and acceleration levels, the
    orientation error of pose goals) and, with obstacles or constraints, their smallest clearance over
    time; the first result solid, the others dashed; legends beside the axes, off the curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = results if isinstance(results, (list, tuple)) else [results]
    t = problem.times
    curves = [_clearance_curves(problem, r.xs) for r in results]
    motions = [motion_panels(problem, r.xs, r.us) for r in results]
    panels = 2 + len(motions[0]) + (1 if curves[0] else 0)
    fig, axes = plt.subplots(panels, 1, figsize=(10, 3.4 * panels), sharex=True)
    ax_ee, ax_q = axes[0], axes[1]
    ax_motion = axes[2:2 + len(motions[0])]
    styles = ["-", "--", ":", "-."]
    for n, result in enumerate(results):
        ee = problem.ee_positions(result.xs)
        for k, axis in enumerate("xyz"):
            ax_ee.plot(t, ee[:, k], color=f"C{k}", ls=styles[n % 4],
                       label=f"{axis} ({result.method})" if len(results) > 1 else axis)
        for k, name in enumerate(problem.robot.joint_names):
            ax_q.plot(t, result.xs[:, k], color=f"C{k}", ls=styles[n % 4], lw=1.2,
                      label=name if n == 0 else None)
        for ax, panel in zip(ax_motion, motions[n]):
            for k, label in enumerate(panel.labels):
                ax.plot(panel.t, panel.values[:, k], color=f"C{k}", ls=styles[n % 4], lw=1.2,
                        label=label if n == 0 else None)
        if curves[0]:
            for c, (label, values) in enumerate(curves[n]):
                axes[-1].plot(t, values, color=f"C{c}", ls=styles[n % 4], label=label if n == 0 else None)
    if problem.goal is not None:
        for k in range(3):
            ax_ee.axhline(problem.goal[k], color=f"C{k}", ls=(0, (1, 3)), lw=0.8)
    main = results[0]
    for k in range(problem.nq):
        # a window tighter than the model's (model_limits=False loosens them to infinity: nothing to shade)
        if problem.lower[k] > problem.robot.lower[k] or problem.upper[k] < problem.robot.upper[k]:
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
    for p, (ax, panel) in enumerate(zip(ax_motion, motions[0])):
        if panel.limit is not None:
            for k, limit in enumerate(panel.limit):
                if np.isfinite(limit):
                    for sign in (-1, 1):
                        ax.axhline(sign * limit, color=f"C{k}", lw=0.6, ls=(0, (4, 2)))
            # the limits can be far beyond the motion: the view keeps to the curves
            top = max(float(np.max(np.abs(ms[p].values))) for ms in motions)
            ax.set_ylim(-1.15 * top - 1e-9, 1.15 * top + 1e-9)
        ax.set_ylabel(panel.ylabel)
        ax.legend(title=panel.title, title_fontsize=7, **legend)
    if curves[0]:
        axes[-1].axhline(0.0, color="k", lw=0.8)
        axes[-1].set_ylabel("smallest clearance")
        axes[-1].legend(title="obstacles (m), constraints;\n0: the boundary", title_fontsize=7, **legend)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


# -- the scene: obstacles, path and arm in two orthographic views ---------------------------------------

VIEWS = {"top": (0, 1), "side": (0, 2)}
"""The scene's views: the world axes each draws (x-y seen from above, x-z seen from the side)."""

_AXIS_NAMES = "xyz"
_CIRCLE = np.linspace(0.0, 2.0 * np.pi, 73)[:-1]  # a circle's outline: 72 points, 5 degrees apart


def obstacle_geometry(problem) -> list[tuple[str, str, np.ndarray]]:
    """(label, kind, numbers) of each obstacle, the numbers sliced from ``problem.obstacle_data``:
    the vector the clearance rows read, so the plot shows each obstacle where the solver saw it."""
    data, out, k = problem.obstacle_data, [], 0
    for b, obstacle in enumerate(problem.obstacles):
        out.append((f"{obstacle.kind} {b}", obstacle.kind, data[k:k + obstacle.size]))
        k += obstacle.size
    return out


def _box_corners(d) -> np.ndarray:
    """(8, 3) world corners of a box from its data: centre, half sizes, rotation row-major."""
    c, h, R = d[:3], d[3:6], d[6:15].reshape(3, 3)
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    return c + (signs * h) @ R.T


def _solid_extent(kind: str, d) -> tuple[np.ndarray, float] | None:
    """(points, radius): a finite obstacle is inside the union of balls of ``radius`` around ``points``
    (what the view must cover); None for a plane, which has no extent."""
    if kind == "sphere":
        return d[None, :3], float(d[3])
    if kind == "capsule":
        return np.array([d[:3], d[3:6]]), float(d[6])
    if kind == "box":
        return _box_corners(d), 0.0
    return None


def link_sphere_centres(problem, q) -> np.ndarray:
    """(S, 3) world centres of ``problem.link_spheres`` at the configuration q, by the formula of the
    clearance rows (Problem._build_functions): the frame's position plus its rotation times the offset."""
    centres = []
    for sphere in problem.link_spheres:
        p, R = problem.robot.fk(sphere.frame)(q)
        centres.append(np.array(p).ravel() + np.array(R) @ sphere.offset)
    return np.array(centres).reshape(-1, 3)


def scene_bounds(problem, points=None, radii=0.0, margin: float = 0.05):
    """(lo, hi) (3,) each: a world box holding ``points`` (K, 3) with balls of ``radii`` (K or one) around
    them, every finite obstacle and each plane's point nearest the box's centre (so its boundary is in
    view), widened by ``margin`` of the largest side (at least 2 cm)."""
    points = np.zeros((0, 3)) if points is None else np.asarray(points, float).reshape(-1, 3)
    radii = np.broadcast_to(np.asarray(radii, float), (len(points),))
    lows, highs = [points - radii[:, None]], [points + radii[:, None]]
    planes = []
    for _, kind, d in obstacle_geometry(problem):
        extent = _solid_extent(kind, d)
        if extent is None:
            planes.append(d)
        else:
            lows.append(extent[0] - extent[1])
            highs.append(extent[0] + extent[1])
    lo, hi = np.vstack(lows).min(axis=0, initial=np.inf), np.vstack(highs).max(axis=0, initial=-np.inf)
    if not np.all(np.isfinite(lo)):  # nothing to cover: a planes-only scene is seen around the origin
        lo, hi = np.zeros(3), np.zeros(3)
    for d in planes:
        n, centre = d[:3], 0.5 * (lo + hi)
        foot = centre - (n @ centre - d[3]) * n  # n is a unit vector (Plane normalises it)
        lo, hi = np.minimum(lo, foot), np.maximum(hi, foot)
    pad = max(margin * float(np.max(hi - lo)), 0.02)
    return lo - pad, hi + pad


def _hull(points) -> np.ndarray:
    """(K, 2) the convex hull of 2D points, counter-clockwise; empty if they span no area."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        return points[ConvexHull(points).vertices]
    except (QhullError, ValueError):  # fewer than 3 points, or all on a line
        return np.zeros((0, 2))


def _stadium(a, b, r) -> np.ndarray:
    """(K, 2) the outline of the 2D points within r of the segment a-b: a half circle around each end
    joined by the two straight sides (a == b, a capsule seen end-on: the two halves make a circle)."""
    d = b - a
    heading = math.atan2(d[1], d[0])  # 0 when a == b: any heading gives the circle
    half = heading + np.linspace(-0.5 * np.pi, 0.5 * np.pi, 37)  # 5 degrees apart
    return np.vstack([b + r * np.c_[np.cos(half), np.sin(half)],
                      a + r * np.c_[np.cos(half + np.pi), np.sin(half + np.pi)]])


def _blocked_part_of_box(d, lo, hi) -> np.ndarray:
    """(K, 3) vertices of the scene box [lo, hi] cut by a plane's half-space n.p <= offset (the blocked
    side): the box's corners on that side and the points where the box's edges cross the plane."""
    n, offset = d[:3], d[3]
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    side = corners @ n - offset
    vertices = [corners[side <= 0]]
    for i in range(8):
        for j in range(i + 1, 8):
            is_edge = np.count_nonzero(corners[i] != corners[j]) == 1
            if is_edge and side[i] * side[j] < 0:
                vertices.append([corners[i] + side[i] / (side[i] - side[j]) * (corners[j] - corners[i])])
    return np.vstack(vertices)


def _outline(kind: str, d, axes, lo, hi) -> np.ndarray:
    """(K, 2) the closed outline of one obstacle seen along the axis not in ``axes``: the orthographic
    projection of the solid (a plane's: the blocked part of the scene box [lo, hi])."""
    ax = list(axes)
    if kind == "sphere":  # every projection of a ball is a disk of its radius
        return d[ax] + d[3] * np.c_[np.cos(_CIRCLE), np.sin(_CIRCLE)]
    if kind == "capsule":  # the projected segment swept by a disk
        return _stadium(d[ax], d[[a + 3 for a in ax]], d[6])
    if kind == "box":
        return _hull(_box_corners(d)[:, ax])
    if kind == "plane":
        return _hull(_blocked_part_of_box(d, lo, hi)[:, ax])
    raise ValueError(f"no outline for the obstacle kind {kind!r}")


def scene_outlines(problem, bounds=None) -> list[tuple[str, str, np.ndarray]]:
    """(label, view, (K, 2) closed outline in that view's axes, m) of each obstacle in each of VIEWS, as
    plot_scene draws them; ``bounds``: the scene box (lo, hi) that clips the planes (default
    scene_bounds(problem)). An outline with no area (a plane clear of the box) is left out."""
    lo, hi = scene_bounds(problem) if bounds is None else bounds
    out = []
    for label, kind, d in obstacle_geometry(problem):
        for view, axes in VIEWS.items():
            outline = _outline(kind, d, axes, lo, hi)
            if len(outline):
                out.append((label, view, outline))
    return out


def plot_scene(problem, results, path) -> None:
    """The obstacles (shaded, in their true shape and pose, from the numbers the solver read; a plane as
    the part of the view's box on its blocked side, which fills a view that looks along its normal),
    each result's end-effector path (the first solid, the others dashed), the start and the
    goal, and the link spheres at the start and at the first result's end, seen from above (x-y) and
    from the side (x-z) at equal scale. Without obstacles the views show the path alone (and the link
    spheres, if the problem has any)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    results = results if isinstance(results, (list, tuple)) else [results]
    paths = [problem.ee_positions(r.xs) for r in results]
    radii = np.array([s.radius for s in problem.link_spheres])
    arms = [("arm at the start", link_sphere_centres(problem, results[0].xs[0]), "0.80"),
            ("arm at the end", link_sphere_centres(problem, results[0].xs[-1]), "0.55")]
    goal = [] if problem.goal is None else [problem.goal]
    points = np.vstack(paths + goal + [c for _, c, _ in arms])
    point_radii = np.r_[np.zeros(sum(len(p) for p in paths) + len(goal)), radii, radii]
    lo, hi = scene_bounds(problem, points, point_radii)
    outlines = scene_outlines(problem, (lo, hi))
    colours = {label: f"C{b}" for b, (label, _, _) in enumerate(obstacle_geometry(problem))}  # as the clearance panel's

    # the figure's height follows the taller view at equal scale, so no band of white is left above it
    tall = max(hi[1] - lo[1], hi[2] - lo[2]) / (hi[0] - lo[0])
    fig, axes = plt.subplots(1, 2, figsize=(11, 1.2 + 4.6 * min(max(tall, 0.4), 1.6)))
    styles = ["-", "--", ":", "-."]
    for ax, (view, (i, j)) in zip(axes, VIEWS.items()):
        for label, v, outline in outlines:  # filled beneath the arm, outlined above it: both stay visible
            if v == view:
                fill = 0.15 if label.startswith("plane") else 0.35  # a plane seen face-on shades the whole view
                ax.add_patch(Polygon(outline, facecolor=colours[label], alpha=fill, lw=0, zorder=1, label=label))
                ax.add_patch(Polygon(outline, fill=False, edgecolor=colours[label], lw=1.2, zorder=3))
        for label, centres, grey in arms:
            for k, (c, r) in enumerate(zip(centres, radii)):
                ax.add_patch(Circle(c[[i, j]], r, facecolor=grey, edgecolor="0.4", lw=0.4, alpha=0.4, zorder=2,
                                    label=label if k == 0 else None))
        for n, (result, ee) in enumerate(zip(results, paths)):
            ax.plot(ee[:, i], ee[:, j], color="k", ls=styles[n % 4], lw=1.4, zorder=4,
                    label=f"end effector ({result.method})" if len(results) > 1 else "end effector")
        ax.plot(*paths[0][0, [i, j]], "o", color="white", mec="k", ms=7, zorder=5, label="start")
        if problem.goal is not None:
            ax.plot(*problem.goal[[i, j]], "*", color="gold", mec="k", ms=13, zorder=5, label="goal")
        ax.set_xlim(lo[i], hi[i])
        ax.set_ylim(lo[j], hi[j])
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel(f"{_AXIS_NAMES[i]} (m)")
        ax.set_ylabel(f"{_AXIS_NAMES[j]} (m)")
        ax.set_title(f"{view} view ({_AXIS_NAMES[i]}-{_AXIS_NAMES[j]})", fontsize=10)
        ax.grid(lw=0.3, alpha=0.5)
    scene = "the obstacles as the solver saw them" if problem.obstacles else "no obstacles"
    fig.suptitle(f"{problem.robot.name}: {' vs '.join(f'{r.method} ({r.backend})' for r in results)}; {scene}",
                 fontsize=10)
    axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
