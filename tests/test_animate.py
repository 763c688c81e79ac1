"""`toolkit animate` and `toolkit.animate`: a self-contained HTML animation that opens offline and shows
the robot moving, framed in the view (checked in headless Chromium: Fetch kinematic, Panda torque,
UR5 pose), and a PNG keyframe strip; from reproduce folders, solve folders and Results of problems
built in Python, at every dynamics level; the URDF's visual meshes, embedded, where it has them."""

import base64
import os
import re
import shutil
import subprocess
import tempfile

import numpy as np
import pytest

import toolkit
from toolkit import Problem, Result, Robot, terms
from toolkit.animate import _links, _segment_transform
from toolkit.cli import main
from toolkit.robot.visual import MAX_TRIANGLES, _clustered, visual_model

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# flags for a closed network: without the background-networking ones Chromium's own connections
# are refused and it stalls; swiftshader is its software WebGL (no GPU here)
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-quic",
         "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=800,600", "--virtual-time-budget=4000", "--hide-scrollbars"]
# XML namespace names in three.js's source: identifiers, never fetched
NAMESPACES = {"http://www.w3.org/1999/xhtml", "http://www.w3.org/2000/svg"}


@pytest.fixture(scope="module")
def shelf_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("shelf")
    assert main(["reproduce", "--scene", "shelf", "--goals", "1", "--methods", "optimal-adapt", "--out", str(out),
                 "--json"]) == 0
    return out


def _need_chromium():
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing: .ci/run installs it (apt-get install chromium)")
        pytest.skip("chromium is not installed")


def _screenshot(html, moment, path):
    with tempfile.TemporaryDirectory() as profile:  # a new empty profile every time
        run = subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", f"--screenshot={path}",
                              f"file://{html}#t={moment}"], capture_output=True, timeout=120)
    assert path.exists(), run.stderr.decode()[-2000:]
    import matplotlib.image as mpimg

    return mpimg.imread(path)[..., :3]


def _orange(image):
    """Pixels of the link spheres' orange (0xFF7F0E, shaded by the lights)."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return (r > 0.55) & (g > 0.2) & (g < 0.75 * r) & (b < 0.35 * r)


def test_html_is_offline_and_shows_the_arm_moving_in_chromium(shelf_run, tmp_path, capsys):
    html = tmp_path / "shelf.html"
    strip = tmp_path / "strip.png"
    assert main(["animate", str(shelf_run), "--out", str(html), "--keyframes", str(strip)]) == 0
    assert f"wrote {html}" in capsys.readouterr().out
    text = html.read_text()
    urls = set(re.findall(r"https?://[^\s\"'<>)\\]+", text))
    assert urls <= NAMESPACES, urls - NAMESPACES  # nothing to fetch: the viewer's JavaScript is inlined
    assert "<script src" not in text and "<link" not in text
    assert strip.stat().st_size > 10_000
    _assert_shown_moving(html, 0.0, 5.9, tmp_path)


def _assert_shown_moving(html, start_time, end_time, tmp_path, moved_share=0.2):
    """The arm (orange: its meshes or its link spheres) is drawn at both moments, inside the picture
    with a margin and over a good part of it (the camera framed on it), and it has moved between them."""
    _need_chromium()
    start = _screenshot(html, start_time, tmp_path / "start.png")
    end = _screenshot(html, end_time, tmp_path / "end.png")
    arm_start, arm_end = _orange(start), _orange(end)
    assert arm_start.sum() > 800 and arm_end.sum() > 800  # the arm is drawn at both moments
    for arm in (arm_start, arm_end):
        rows, cols = np.nonzero(arm)
        h, w = arm.shape
        assert rows.min() > 0.02 * h and rows.max() < 0.93 * h, (rows.min(), rows.max())  # above the caption
        assert cols.min() > 0.02 * w and cols.max() < 0.98 * w, (cols.min(), cols.max())
        assert rows.max() - rows.min() > 0.2 * h or cols.max() - cols.min() > 0.2 * w  # not a speck
    moved = np.logical_xor(arm_start, arm_end).sum()
    assert moved > moved_share * min(arm_start.sum(), arm_end.sum())  # and it has moved between them
    assert not np.array_equal(start, end)


def test_animate_a_solve_folder_and_bad_folders(tmp_path, capsys):
    solved = tmp_path / "solved"
    assert main(["solve", "fetch_table", "--out", str(solved), "--json"]) in (0, 1)
    capsys.readouterr()
    html = tmp_path / "table.html"
    assert main(["animate", str(solved), "--out", str(html)]) == 0
    text = html.read_text()
    assert "fetch_table: optimal-adapt" in text and text.count('"') > 100
    assert main(["animate", str(tmp_path / "empty"), "--out", str(tmp_path / "x.html")]) == 2
    assert "holds neither" in capsys.readouterr().err


def test_animate_a_trajectory_that_was_not_kept(shelf_run, tmp_path, capsys):
    assert main(["animate", str(shelf_run), "--method", "rrt", "--out", str(tmp_path / "x.html")]) == 2
    err = capsys.readouterr().err
    assert "unconstrained_rrt_goal0.npz does not exist" in err and "unconstrained_optimal-adapt_goal0" in err


# -- what the page holds: meshcat's commands, decoded ---------------------------------------------------
def _commands(html) -> list[dict]:
    import umsgpack

    blobs = re.search(r"var commands = \[(.*?)\];", html.read_text(), re.S).group(1)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in re.findall(r'"([A-Za-z0-9+/=]+)"', blobs)]


def _objects(commands) -> dict[str, dict]:
    """path -> the set_object command's object, of every object drawn."""
    return {c["path"]: c["object"] for c in commands if c["type"] == "set_object"}


def _animated_positions(commands) -> dict[str, list]:
    """animated path -> [(time, position)] of its position track."""
    animation = next(c for c in commands if c["type"] == "set_animation")["animations"]
    out = {}
    for entry in animation:
        for track in entry["clip"]["tracks"]:
            if track["name"] == ".position":
                out[entry["path"]] = [(key["time"], np.array(key["value"])) for key in track["keys"]]
    return out


def _numbers(value):
    """Every number in a decoded command (float32 arrays arrive as bytes in ext types: their floats)."""
    import umsgpack

    if isinstance(value, dict):
        for v in value.values():
            yield from _numbers(v)
    elif isinstance(value, (list, tuple)):
        for v in value:
            yield from _numbers(v)
    elif isinstance(value, umsgpack.Ext) and value.type == 0x17:  # meshcat's Float32Array
        yield from np.frombuffer(value.data, dtype=np.float32)
    elif isinstance(value, float):
        yield value


def _result(problem, xs, method="test"):
    """A result holding the states xs (what the animation reads), without a solve."""
    return Result(xs=xs, us=np.zeros((problem.N, problem.nu)), cost=0.0, status="converged", iterations=0,
                  solve_time=0.0, max_violation=0.0, ee_error=0.0, method=method, backend="none")


@pytest.mark.parametrize("dynamics, memory", [("kinematic", False), ("acceleration", False), ("torque", False),
                                              ("torque", True)])
def test_a_result_of_a_problem_built_in_python_is_animated_by_its_joint_positions(dynamics, memory, tmp_path):
    robot = Robot.load("panda")
    problem = Problem(robot, T=0.2, dt=0.05, dynamics=dynamics)
    problem.add_cost(terms.control(), weight=1e-2)
    if memory:
        problem.add_cost(terms.control_change(), weight=1e-2)
        assert problem.n_memory == robot.nq
    q_end = robot.home + 0.4
    xs = np.tile(problem.x0, (problem.N + 1, 1))
    xs[:, :robot.nq] = np.linspace(robot.home, q_end, problem.N + 1)
    xs[:, robot.nq:] = 7.0  # velocities and a remembered control far from any angle: they must not be drawn
    html = tmp_path / "python.html"
    assert toolkit.animate(_result(problem, xs), problem, out=html) == [html]
    commands = _commands(html)
    tracks = _animated_positions(commands)
    visual = visual_model(robot)
    for k, (part, pose) in enumerate(zip(visual.parts, visual.poses(q_end))):
        if part.moves:
            np.testing.assert_allclose(tracks[f"/meshcat/toolkit/robot/part{k}"][-1][1], pose[:3, 3], atol=1e-6)
    assert "panda: test (none)" in html.read_text()


def test_animate_takes_a_result_with_its_problem_or_a_folder(tmp_path):
    problem = Problem(Robot.load("ur5"), T=0.1, dt=0.05)
    result = _result(problem, np.tile(problem.x0, (problem.N + 1, 1)), method="ipopt")
    with pytest.raises(ValueError, match="carries no problem"):
        toolkit.animate(result, out=tmp_path / "x.html")
    result.problem = problem  # the planner's results carry the problem they solved
    assert toolkit.animate(result, out=tmp_path / "carried.html")[0].stat().st_size > 0
    with pytest.raises(ValueError, match="a problem goes with a Result"):
        toolkit.animate(tmp_path, problem, out=tmp_path / "x.html")
    with pytest.raises(TypeError, match="source is a Result or a folder path, got dict"):
        toolkit.animate({"xs": result.xs}, out=tmp_path / "x.html")
    with pytest.raises(ValueError, match=r"the states have the shape \(2, 6\)"):
        toolkit.animate(_result(problem, np.zeros((2, 6))), problem, out=tmp_path / "x.html")


def test_a_zero_length_link_segment_is_not_drawn_and_no_pose_is_nan(tmp_path, capsys):
    """The Panda's joints 1-2 and 5-6 share their origins: that segment has no direction (its NaN pose
    made meshcat's quaternion fail: 'Eigenvalues did not converge')."""
    panda = Robot.load("panda")
    assert all(np.linalg.norm(end) > 1e-6 for _, end in _links(panda)) and len(_links(panda)) == 4
    with pytest.raises(ValueError, match="no direction"):
        _segment_transform([0.1, 0.2, 0.3], [0.1, 0.2, 0.3])
    solved = tmp_path / "solved"
    assert main(["solve", "panda_obstacle", "--set", "T=0.3", "--set", "dt=0.02", "--backend", "python",
                 "--out", str(solved), "--json"]) in (0, 1)
    html = tmp_path / "obstacle.html"
    assert main(["animate", str(solved), "--out", str(html)]) == 0
    numbers = np.array(list(_numbers(_commands(html))))
    assert numbers.size > 10_000 and np.isfinite(numbers).all()


def test_the_urdfs_meshes_are_embedded_and_only_a_robot_without_them_stands_on_a_column(tmp_path):
    """Panda: its 11 visual meshes in the page (no file beside it), simplified to at most MAX_TRIANGLES,
    and no column under it (Fetch's torso was drawn under every robot); the bundled Fetch has no
    meshes: its link spheres and a column. Each part sits where the CasADi forward kinematics puts its
    frame."""
    for name, meshes in (("panda", 11), ("fetch", 0)):
        robot = Robot.load(name)
        problem = Problem(robot, T=0.1, dt=0.05)
        html = toolkit.animate(_result(problem, np.tile(problem.x0, (3, 1))), problem, out=tmp_path / f"{name}.html")[0]
        objects = _objects(_commands(html))
        parts = {p: o for p, o in objects.items() if p.startswith("/meshcat/toolkit/robot/")}
        assert len(parts) == meshes and all(o["geometries"][0]["type"] == "BufferGeometry" for o in parts.values())
        triangles = sum(len(o["geometries"][0]["data"]["index"]["array"].data) // 12 for o in parts.values())
        assert triangles <= MAX_TRIANGLES and (triangles > 10_000) == (name == "panda")
        drawn = {p.split("/")[3] for p in objects}
        assert drawn == ({"robot", "planner", "trace"} if meshes else {"planner", "trace", "pedestal"})
        assert html.stat().st_size < 3_000_000  # the viewer's JavaScript is 0.85 MB of it
    panda = Robot.load("panda")
    visual = visual_model(panda)
    q = panda.home + 0.3
    for part, pose, k in zip(visual.parts, visual.poses(q), visual._objects):
        obj = visual.geometry.geometryObjects[k]  # its placement is in its parent joint's frame
        joint = np.eye(4)
        if obj.parentJoint:
            p, R = panda.fk(visual.model.names[obj.parentJoint])(q)
            joint[:3, :3], joint[:3, 3] = np.array(R), np.array(p).ravel()
        np.testing.assert_allclose(pose, joint @ obj.placement.homogeneous, atol=1e-9)


def test_a_simplified_mesh_stays_within_its_cell_of_the_original():
    rng = np.random.default_rng(0)
    # a finely triangulated unit square in z = 0 (a 40 x 40 grid, 3200 triangles)
    u, v = np.meshgrid(np.linspace(0, 1, 41), np.linspace(0, 1, 41))
    vertices = np.c_[u.ravel(), v.ravel(), 1e-3 * rng.standard_normal(u.size)]
    k = np.arange(40 * 40).reshape(40, 40) + np.arange(40)[:, None]
    faces = np.vstack([np.c_[k.ravel(), k.ravel() + 1, k.ravel() + 42], np.c_[k.ravel(), k.ravel() + 42, k.ravel() + 41]])
    simplified, small = _clustered(vertices, faces, 0.1)
    assert 50 < len(small) < 800 and small.max() < len(simplified)
    assert np.abs(simplified[:, 2]).max() < 5e-3  # still the square
    assert simplified[:, :2].min() < 0.1 and simplified[:, :2].max() > 0.9  # all of it


def test_panda_torque_is_shown_moving_in_chromium(tmp_path):
    """Panda at the torque level (x = (q, v)): a solve folder (the bundled problem on a short grid)."""
    solved = tmp_path / "solved"
    assert main(["solve", "panda_torque", "--set", "T=0.4", "--set", "dt=0.02", "--backend", "python",
                 "--out", str(solved), "--json"]) in (0, 1)
    html = tmp_path / "torque.html"
    assert main(["animate", str(solved), "--out", str(html)]) == 0
    _assert_shown_moving(html, 0.0, 0.4, tmp_path, moved_share=0.1)


def test_ur5_pose_is_shown_moving_in_chromium(tmp_path):
    """UR5 placing its tool at a pose (a position and an orientation goal), built in Python."""
    robot = Robot.load("ur5")
    q_goal = robot.home + np.array([0.8, 0.3, -0.4, 0.2, 0.5, 0.0])
    p_goal, R_goal = (np.array(v) for v in robot.fk()(q_goal))
    problem = Problem(robot, T=0.4, dt=0.02)
    problem.add_cost(terms.control(), weight=1e-1)
    problem.add_cost(terms.ee_position(p_goal.ravel()), weight=1e4, stage="terminal")
    problem.add_cost(terms.ee_orientation(R_goal), weight=1e4, stage="terminal")
    problem.add_cost(terms.posture(), weight=1e-2, stage="terminal")
    result = toolkit.solve(problem, backend="python")
    assert result.ee_error < 0.01
    html = tmp_path / "ur5.html"
    toolkit.animate(result, problem, out=html)
    _assert_shown_moving(html, 0.0, 0.4, tmp_path)
