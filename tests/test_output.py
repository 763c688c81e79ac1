"""The scene plot: each obstacle's outline in the top (x-y) and side (x-z) views is the orthographic
projection of its true shape and pose, read from the numbers the solver reads (obstacle_data); the
link spheres are where the clearance rows put them; write_solution writes and lists scene.png."""

from __future__ import annotations

import math
from types import SimpleNamespace

import matplotlib.figure
import numpy as np
import pytest

from toolkit import Box, Capsule, Plane, Problem, Robot, Sphere, terms
from toolkit.cli import main
from toolkit.output import (VIEWS, link_sphere_centres, motion_panels, obstacle_geometry, plot_scene,
                            plot_trajectory, scene_bounds, scene_outlines, solution_names, write_solution)


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


R_BOX = rotation([1, 1, 1], 0.6)  # no symmetry: a transposed rotation draws another box
SPHERE = Sphere([0.2, -0.45, 0.55], 0.07)
BOX = Box([0.55, -0.05, 0.12], [0.12, 0.25, 0.1], rotation=R_BOX)
CAPSULE = Capsule([0.45, 0.25, 0.1], [0.6, 0.05, 0.7], 0.05)
PLANE = Plane([0.15, 0.0, 1.0], -0.02)  # a tilted floor, seen edge-on from the side


@pytest.fixture(scope="module")
def problem():
    robot = Robot.load("panda")
    return Problem(robot, goal=[0.45, -0.35, 0.35], T=1.0, dt=0.1, obstacles=[SPHERE, BOX, CAPSULE, PLANE])


def outline(problem, label, view, bounds=None):
    found = [o for lab, v, o in scene_outlines(problem, bounds) if (lab, v) == (label, view)]
    assert len(found) == 1, (label, view)
    return found[0]


def project(points, view):
    return np.asarray(points)[..., list(VIEWS[view])]


def segment_distance(points, a, b):
    t = np.clip((points - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return np.linalg.norm(points - a - t[:, None] * (b - a), axis=1)


def fake_result(problem, method="planner"):
    """A result that stays at the start: the plot needs its arrays and names, not a solve."""
    return SimpleNamespace(xs=np.tile(problem.q0, (problem.N + 1, 1)), us=np.zeros((problem.N, problem.nq)),
                           method=method, backend="test", status="converged", ee_error=0.0)


def test_geometry_is_sliced_from_the_solvers_obstacle_data(problem):
    geometry = obstacle_geometry(problem)
    assert [label for label, _, _ in geometry] == ["sphere 0", "box 1", "capsule 2", "plane 3"]
    np.testing.assert_array_equal(np.concatenate([d for _, _, d in geometry]), problem.obstacle_data)
    moved = Problem(problem.robot, goal=problem.goal, T=1.0, dt=0.1,
                    obstacles=[SPHERE, Box(BOX.center + [0.0, 0.1, 0.05], BOX.edges, rotation=R_BOX), CAPSULE, PLANE])
    for view in VIEWS:  # the moved box is drawn moved by the projected shift
        np.testing.assert_allclose(outline(moved, "box 1", view), outline(problem, "box 1", view)
                                   + project([0.0, 0.1, 0.05], view), atol=1e-12)


def test_sphere_outline_is_a_circle_of_its_radius(problem):
    for view in VIEWS:
        points = outline(problem, "sphere 0", view)
        np.testing.assert_allclose(np.linalg.norm(points - project(SPHERE.center, view), axis=1), 0.07, atol=1e-12)
        assert len(points) >= 36


def test_box_outline_is_the_hull_of_its_rotated_corners(problem):
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)])
    corners = BOX.center + (signs * 0.5 * BOX.edges) @ R_BOX.T  # corner = c + R (s * h)
    half_extent = np.abs(R_BOX) @ (0.5 * BOX.edges)  # a rotated box's half width along each world axis
    for view in VIEWS:
        points, projected = outline(problem, "box 1", view), project(corners, view)
        for p in points:  # every outline vertex is a projected corner
            assert np.min(np.linalg.norm(projected - p, axis=1)) < 1e-12
        np.testing.assert_allclose(points.min(axis=0), project(BOX.center - half_extent, view), atol=1e-12)
        np.testing.assert_allclose(points.max(axis=0), project(BOX.center + half_extent, view), atol=1e-12)
        assert len(points) == 6  # a box turned about a diagonal shows a hexagon


def test_capsule_outline_is_a_stadium(problem):
    for view in VIEWS:
        points = outline(problem, "capsule 2", view)
        a, b = project(CAPSULE.a, view), project(CAPSULE.b, view)
        np.testing.assert_allclose(segment_distance(points, a, b), 0.05, atol=1e-12)  # all on the boundary
        axis = (b - a) / np.linalg.norm(b - a)
        along = (points - a) @ axis
        np.testing.assert_allclose([along.min(), along.max()], [-0.05, np.linalg.norm(b - a) + 0.05], atol=1e-12)
        across = (points - a) @ np.array([-axis[1], axis[0]])
        np.testing.assert_allclose([across.min(), across.max()], [-0.05, 0.05], atol=1e-12)
    end_on = Capsule([0.3, 0.3, 0.9], [0.3, 0.3, 1.1], 0.04)  # along z: a circle from above
    pb = Problem(problem.robot, T=1.0, dt=0.1, obstacles=[end_on])
    np.testing.assert_allclose(np.linalg.norm(outline(pb, "capsule 0", "top") - 0.3, axis=1), 0.04, atol=1e-12)


def test_plane_is_its_blocked_side_clipped_to_the_view(problem):
    lo, hi = scene_bounds(problem)
    n, offset = PLANE.normal, PLANE.offset
    side = outline(problem, "plane 3", "side", (lo, hi))  # the normal has no y: the side view sees it edge-on
    value = side @ n[[0, 2]]
    assert np.all(value <= offset + 1e-12)  # every vertex on the blocked side
    assert np.count_nonzero(np.abs(value - offset) < 1e-12) == 2  # the boundary: a line across the view
    # the same region clipped in 2D: the view's corners on the blocked side and the line's crossings
    # of the view's edges (x = lo, x = hi, z = lo, z = hi)
    (x0, z0), (x1, z1) = (lo[0], lo[2]), (hi[0], hi[2])
    corners = np.array([[x0, z0], [x1, z0], [x1, z1], [x0, z1]])
    crossings = [[x, (offset - n[0] * x) / n[2]] for x in (x0, x1)] + [[(offset - n[2] * z) / n[0], z] for z in (z0, z1)]
    expected = [p for p in np.vstack([corners, crossings]) if p @ n[[0, 2]] <= offset + 1e-12
                and x0 - 1e-12 <= p[0] <= x1 + 1e-12 and z0 - 1e-12 <= p[1] <= z1 + 1e-12]
    assert len(side) == len(expected)
    for p in expected:
        assert np.min(np.linalg.norm(side - p, axis=1)) < 1e-12
    top = outline(problem, "plane 3", "top", (lo, hi))  # from above: where the floor lies under the view
    assert np.allclose(top[:, 1].min(), lo[1]) and np.allclose(top[:, 1].max(), hi[1])
    np.testing.assert_allclose(top[:, 0].max(), (offset - n[2] * lo[2]) / n[0], atol=1e-12)
    flat = Problem(problem.robot, T=1.0, dt=0.1, obstacles=[Plane([0, 0, 1], -0.5)])
    far = (np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0]))  # a box clear of the plane: nothing drawn
    assert scene_outlines(flat, far) == []


def test_bounds_hold_the_obstacles_and_each_planes_boundary(problem):
    lo, hi = scene_bounds(problem)
    corners = BOX.center + np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]) \
        * (0.5 * BOX.edges) @ R_BOX.T
    for points in (corners, SPHERE.center + 0.07 * np.eye(3), SPHERE.center - 0.07 * np.eye(3),
                   np.array([CAPSULE.a - 0.05, CAPSULE.b + 0.05])):
        assert np.all(points >= lo) and np.all(points <= hi)
    centre = 0.5 * (lo + hi)
    assert PLANE.normal @ lo < PLANE.offset < PLANE.normal @ centre  # the boundary runs through the view
    far = np.array([[2.0, -1.0, 1.5]])
    lo, hi = scene_bounds(problem, far, 0.1)
    assert np.all(far[0] + 0.1 <= hi) and np.all(lo <= BOX.center)


def test_link_sphere_centres_are_the_clearance_rows(problem):
    q = problem.q0 + 0.1 * np.random.default_rng(0).standard_normal(problem.nq)
    centres = link_sphere_centres(problem, q)
    assert centres.shape == (len(problem.link_spheres), 3)
    rows = [k for k, name in enumerate(problem.constraint_names) if name.endswith("~obstacle0")]  # the sphere's
    radii = np.array([s.radius for s in problem.link_spheres])
    expected = np.linalg.norm(centres - SPHERE.center, axis=1) - radii - SPHERE.radius
    np.testing.assert_allclose(problem.clearances(q)[rows], expected, atol=1e-12)


def test_scene_draws_the_outlines_and_the_link_spheres(problem, tmp_path, monkeypatch):
    figures = []
    save = matplotlib.figure.Figure.savefig
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda fig, *a, **k: (figures.append(fig), save(fig, *a, **k)))
    plot_scene(problem, [fake_result(problem), fake_result(problem, "other")], tmp_path / "scene.png")
    axes = dict(zip(VIEWS, figures[0].axes))
    path = problem.ee_positions(problem.q0[None])
    points = np.vstack([path, problem.goal[None], link_sphere_centres(problem, problem.q0)])
    radii = np.r_[0.0, 0.0, [s.radius for s in problem.link_spheres]]
    for label, view, points2 in scene_outlines(problem, scene_bounds(problem, points, radii)):
        drawn = [p for p in axes[view].patches if p.get_label() == label]
        assert len(drawn) == 1
        np.testing.assert_allclose(drawn[0].get_xy()[:-1], points2)  # a Polygon repeats its first vertex
    for view, ax in axes.items():
        circles = [p for p in ax.patches if type(p).__name__ == "Circle"]
        assert len(circles) == 2 * len(problem.link_spheres)  # the arm at the start and at the end
        np.testing.assert_allclose(circles[0].center, project(link_sphere_centres(problem, problem.q0)[0], view))
        assert [line.get_linestyle() for line in ax.lines[:2]] == ["-", "--"]
        assert ax.get_aspect() == 1.0


def test_write_solution_writes_and_lists_the_scene(problem, tmp_path):
    files = write_solution(problem, fake_result(problem), tmp_path, summary={"status": "converged"},
                           compare=fake_result(problem, "ipopt"))
    assert [f.name for f in files] == solution_names("ipopt") and "scene.png" in solution_names()
    for f in files:
        assert f.is_file() and f.stat().st_size > 0
    assert (tmp_path / "scene.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_scene_without_obstacles_or_goal(problem, tmp_path):
    bare = Problem(problem.robot, T=1.0, dt=0.1)
    assert bare.link_spheres == [] and scene_outlines(bare) == []
    write_solution(bare, fake_result(bare), tmp_path, summary={})
    assert (tmp_path / "scene.png").stat().st_size > 0


def test_cli_solve_writes_the_scene(capsys, tmp_path):
    code = main(["solve", "fetch_table", "--set", "T=0.5", "--set", "dt=0.025", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code in (0, 1) and f"wrote {tmp_path / 'scene.png'}" in out
    assert (tmp_path / "scene.png").stat().st_size > 0


# -- trajectory.png: the velocity, torque and orientation panels ----------------------------------------
def _moving(problem, seed=0):
    """States and controls of the problem's sizes that move (no solve: the panels read the arrays)."""
    rng = np.random.default_rng(seed)
    xs = np.tile(problem.x0, (problem.N + 1, 1)) + 0.1 * rng.standard_normal((problem.N + 1, problem.nx))
    return xs, rng.standard_normal((problem.N, problem.nu))


def _panel_labels(problem, xs, us, tmp_path, monkeypatch) -> list[str]:
    figures = []
    save = matplotlib.figure.Figure.savefig
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", lambda fig, *a, **k: (figures.append(fig), save(fig, *a, **k)))
    plot_trajectory(problem, [SimpleNamespace(xs=xs, us=us, method="planner", backend="test", status="converged",
                                              ee_error=0.0)], tmp_path / "trajectory.png")
    return [ax.get_ylabel() for ax in figures[0].axes if ax.get_ylabel()]


@pytest.mark.parametrize("dynamics", ["torque", "acceleration"])
def test_second_order_results_plot_their_velocities_and_torques(dynamics, tmp_path, monkeypatch):
    robot = Robot.load("panda")
    problem = Problem(robot, T=0.3, dt=0.05, dynamics=dynamics)
    xs, us = _moving(problem)
    velocity, torque = motion_panels(problem, xs, us)
    np.testing.assert_array_equal(velocity.values, xs[:, robot.nq:])
    np.testing.assert_array_equal(velocity.limit, robot.velocity_limit)
    if dynamics == "torque":  # the controls are the torques, against the URDF's efforts
        np.testing.assert_array_equal(torque.values, us)
        np.testing.assert_array_equal(torque.limit, robot.effort_limit)
    else:  # what the drives give for the accelerations: inverse dynamics at each stage
        k = 3
        expected = np.array(robot.rnea()(xs[k, :robot.nq], xs[k, robot.nq:], us[k])).ravel()
        np.testing.assert_allclose(torque.values[k], expected, rtol=1e-12)
        assert torque.limit is None
    assert len(torque.t) == problem.N and torque.labels == robot.joint_names
    assert _panel_labels(problem, xs, us, tmp_path, monkeypatch) == [
        "end-effector position (m)", "joint angle (rad)", "joint velocity (rad/s)", "joint torque (N m)",
        "smallest clearance"]  # the velocity limits' rows


def test_a_pose_goal_plots_its_orientation_error(tmp_path, monkeypatch):
    robot = Robot.load("panda")
    R_home = np.array(robot.fk()(robot.home)[1])
    problem = Problem(robot, T=0.2, dt=0.1)
    problem.add_cost(terms.control())
    problem.add_cost(terms.ee_orientation(R_home @ rotation([0, 0, 1], math.radians(30.0))), weight=1.0,
                     stage="terminal")
    xs = np.tile(robot.home, (problem.N + 1, 1))
    xs[-1, -1] += math.radians(30.0)  # the last joint turns the hand about its own z axis by 30 degrees
    (panel,) = motion_panels(problem, xs, np.zeros((problem.N, problem.nu)))
    np.testing.assert_allclose(panel.values[:, 0], [30.0, 30.0, 0.0], atol=1e-6)
    assert panel.labels == [robot.ee_frame]
    assert _panel_labels(problem, xs, np.zeros((problem.N, problem.nu)), tmp_path, monkeypatch)[-1] == \
        "orientation error (deg)"


def test_a_kinematic_position_goal_has_no_further_panels(problem):
    assert motion_panels(problem, *_moving(problem)) == []
