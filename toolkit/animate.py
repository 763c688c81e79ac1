"""``toolkit animate`` and ``toolkit.animate``: a self-contained 3D animation (one HTML file) and a PNG
keyframe strip of a trajectory: of a Result and its Problem (built in Python or loaded), or of what
``toolkit solve --out`` or ``toolkit reproduce --out`` wrote; at every dynamics level (a second-order
state (q, v) and a remembered control are drawn by their joint positions q).

What is drawn: the robot's URDF visual meshes where it has them (orange on the planned joints' links,
grey on the rest: base, torso; simplified, toolkit.robot.visual), else the arm as the planner sees it
-- its link spheres (orange, the model every obstacle row and the sampling planners' validity checker
read) joined by the links between the joint origins (grey) on a column from the floor to the first
joint (the bundled Fetch URDF carries no meshes); with meshes the link spheres are there too, hidden
(meshcat's controls show them). Then the obstacles in their true shape and pose (translucent), the
goal (gold) and the end-effector trace (black). The camera looks at the middle of the box holding
the robot over the motion and the scene, from behind the robot's left shoulder and above, far
enough for that box to fit.

How: the scene is stated with meshcat's Python geometry and animation classes and encoded by its
own command encoder (msgpack), then written into meshcat's viewer page with its JavaScript
(three.js included) inlined, as meshcat's static HTML export does; the commands (meshes included)
are decoded in the page from base64 text, so the file makes no request of any kind, not even to a
local server (the export's zmq server is not needed: the commands go straight into the page). Open
it in any browser; ``FILE.html#t=2.5`` shows the arm paused at 2.5 s (used by the tests'
screenshots), without a fragment it plays in a loop.
"""

from __future__ import annotations

import base64
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ARM_COLOUR, LINK_COLOUR, GOAL_COLOUR, OBSTACLE_COLOUR = 0xFF7F0E, 0x777777, 0xFFC000, 0x4A90D9
BODY_COLOUR = 0xBBBBBB  # the robot's parts no planned joint moves
FPS = 25
PEDESTAL_RADIUS = 0.06  # m: the column drawn under a robot without meshes, for orientation only
CAMERA_FOV = 75.0  # degrees, vertical: meshcat's default camera
CAMERA_DIRECTION = np.array([-1.0, 0.75, 0.85]) / np.linalg.norm([-1.0, 0.75, 0.85])  # world: behind, left, above


@dataclass
class Clip:
    """A trajectory to animate: times t (K,) s, joint positions q (K, nq), end effector ee (K, 3),
    goal (3,) or None, the robot, its link spheres and the obstacles, and a title."""

    t: np.ndarray
    q: np.ndarray
    ee: np.ndarray
    goal: np.ndarray | None
    robot: object
    link_spheres: list
    obstacles: list
    title: str


# -- what is animated ----------------------------------------------------------------------------
def clip_of(problem, xs, title: str) -> Clip:
    """The clip of states ``xs`` (N+1, nx) of ``problem``, at any dynamics level: the joint positions
    are the first nq entries of the state (q; then v at the torque and acceleration levels, then a
    remembered control, Problem.n_memory)."""
    from .problem.geometry import default_link_spheres

    xs = np.asarray(xs, float)
    if xs.ndim != 2 or xs.shape != (problem.N + 1, problem.nx):
        raise ValueError(f"the states have the shape {xs.shape}, the problem's are (N + 1, nx) = "
                         f"({problem.N + 1}, {problem.nx})")
    return Clip(problem.times, xs[:, :problem.nq], problem.ee_positions(xs), problem.goal, problem.robot,
                problem.link_spheres or default_link_spheres(problem.robot), problem.obstacles, title)


def load_clip(folder, experiment: str = "unconstrained", method: str = "optimal-adapt", goal: int = 0) -> Clip:
    """The trajectory in ``folder``: a ``toolkit reproduce --out`` folder (the executed trajectory of
    ``experiment``, ``method``, goal index ``goal``; kept for the first KEEP_GOALS goals) or a
    ``toolkit solve --out`` folder (the plan, its problem rebuilt from result.json's problem name)."""
    from .problem.geometry import default_link_spheres

    folder = Path(folder)
    if (folder / "trials.jsonl").exists() or (folder / "trajectories").is_dir():
        from . import scene as scenes
        from .reproduce.run import load_trajectory, trajectory_path

        path = trajectory_path(folder, experiment, method, goal)
        if not path.exists():
            kept = sorted(p.stem for p in (folder / "trajectories").glob("*.npz"))
            raise ValueError(f"{path} does not exist; kept trajectories: {', '.join(kept) or 'none'}")
        traj = load_trajectory(path)
        problem = scenes.make_problem(traj["goal"], traj["dt"], traj["scene"])
        window = "" if traj["restricted_joint"] is None else f", joint {traj['restricted_joint'] + 1} held to ±0.1 rad"
        title = f"{method}, {experiment}{window}, goal {goal}, scene {traj['scene']} (executed, 1 ms)"
        return Clip(traj["t"], traj["q"], traj["ee"], np.asarray(traj["goal"]), problem.robot,
                    problem.link_spheres or default_link_spheres(problem.robot), problem.obstacles, title)
    if (folder / "trajectory.npz").exists() and (folder / "result.json").exists():
        from .problem.registry import load_checked

        summary = json.loads((folder / "result.json").read_text())
        problem = load_checked(summary["problem"], {})
        with np.load(folder / "trajectory.npz") as data:
            t, xs, ee, goal_p, joints = data["t"], data["xs"], data["ee"], data["goal"], list(data["joint_names"])
        if joints != problem.robot.joint_names:
            raise ValueError(f"{folder}: trajectory.npz's joints are {', '.join(joints)}; problem "
                             f"{summary['problem']!r}'s robot has {', '.join(problem.robot.joint_names)}")
        title = f"{summary['problem']}: {summary.get('method', '?')} ({summary.get('backend', '?')}), the plan"
        # the stored times and end effector: a solve with --set T=... or dt=... has its own grid
        return Clip(t, xs[:, :problem.nq], ee, None if np.isnan(goal_p).any() else goal_p, problem.robot,
                    problem.link_spheres or default_link_spheres(problem.robot), problem.obstacles, title)
    raise ValueError(f"{folder} holds neither a `toolkit reproduce --out` folder (trials.jsonl, trajectories/) "
                     "nor a `toolkit solve --out` folder (trajectory.npz, result.json)")


# -- geometry of the arm ------------------------------------------------------------------------------
def _sampled(clip: Clip, fps: int = FPS):
    """(times, indices) of the samples shown: about ``fps`` a second over the clip."""
    duration = float(clip.t[-1] - clip.t[0])
    times = clip.t[0] + np.arange(int(np.floor(duration * fps)) + 1) / fps
    return times, np.minimum(np.searchsorted(clip.t, times), len(clip.t) - 1)


def _frame_poses(robot, frames, q) -> dict:
    """frame name -> (p (3,), R (3, 3)) at configuration q."""
    out = {}
    for name in frames:
        p, R = robot.fk(name)(q)
        out[name] = (np.array(p).ravel(), np.array(R))
    return out


def _links(robot) -> list[tuple[str, np.ndarray]]:
    """(joint frame, child joint origin in it) of each arm link, the segments the link spheres cover;
    a child on its parent's origin (the Panda's joints 1-2 and 5-6) spans no segment and is left out."""
    model = robot.model
    names = set(robot.joint_names)
    out = []
    for j in range(1, model.njoints):
        if model.names[j] not in names:
            continue
        for c in range(j + 1, model.njoints):
            end = np.array(model.jointPlacements[c].translation)
            if model.parents[c] == j and np.linalg.norm(end) > 1e-6:
                out.append((model.names[j], end))
    return out


def arm_points(clip: Clip, q) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """(link sphere centres (S, 3), link segments [(a, b)]) at configuration q, world."""
    links = _links(clip.robot)
    poses = _frame_poses(clip.robot, {s.frame for s in clip.link_spheres} | {f for f, _ in links}, q)
    centres = np.array([poses[s.frame][0] + poses[s.frame][1] @ s.offset for s in clip.link_spheres]).reshape(-1, 3)
    segments = [(poses[f][0], poses[f][0] + poses[f][1] @ end) for f, end in links]
    return centres, segments


def _pedestal(robot) -> tuple[np.ndarray, np.ndarray] | None:
    """(bottom, top) of the column drawn under a robot without meshes: from the floor (z = 0) to just
    below its first planned joint, which no planned joint moves; None if that joint is near the floor."""
    top = np.array(robot.model.jointPlacements[1].translation) - [0.0, 0.0, 0.03]
    return (np.array([top[0], top[1], 0.0]), top) if top[2] > 0.05 else None


# -- the HTML ------------------------------------------------------------------------------------------
class _Recorder:
    """A meshcat window that keeps the commands (msgpack bytes) instead of sending them to a server."""

    def __init__(self):
        self.commands: list[bytes] = []

    def send(self, command):
        import umsgpack

        self.commands.append(umsgpack.packb(command.lower()))


def _translation(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _segment_transform(a, b) -> np.ndarray:
    """The rigid pose of meshcat's cylinder (axis y, centred) of the length |b - a| spanning a -> b."""
    d = np.asarray(b, float) - np.asarray(a, float)
    length = float(np.linalg.norm(d))
    if length < 1e-9:
        raise ValueError(f"a segment from {a} to itself has no direction")
    y = d / length
    x = np.cross(y, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:  # along z: any perpendicular will do
        x = np.cross(y, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.c_[x, y, np.cross(x, y)]
    T[:3, 3] = 0.5 * (np.asarray(a) + np.asarray(b))
    return T


_Z_FROM_Y = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])  # meshcat's y axis onto z


def _part_geometry(part):
    """(meshcat geometry, its pose in the part's frame) of a VisualPart (toolkit.robot.visual)."""
    import meshcat.geometry as g

    if part.kind == "mesh":
        return g.TriangularMeshGeometry(part.vertices, part.faces), np.eye(4)
    if part.kind == "box":
        return g.Box(list(part.size)), np.eye(4)
    if part.kind == "sphere":
        return g.Sphere(part.size[0]), np.eye(4)
    radius, length = part.size  # a URDF cylinder's axis is z, meshcat's y
    return g.Cylinder(length, radius), _Z_FROM_Y


def _part_box(part) -> np.ndarray:
    """(8, 3) corners of a box around a VisualPart, in its frame."""
    if part.kind == "mesh":
        lo, hi = part.vertices.min(axis=0), part.vertices.max(axis=0)
    else:
        half = {"box": lambda s: 0.5 * np.asarray(s), "sphere": lambda s: np.full(3, s[0]),
                "cylinder": lambda s: np.array([s[0], s[0], 0.5 * s[1]])}[part.kind](part.size)
        lo, hi = -half, half
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _obstacle_objects(obstacles):
    """(name, meshcat geometry, pose) of each obstacle: boxes, spheres, capsules (a cylinder and two
    balls; a capsule of zero length: its ball) and planes (a 3 m x 3 m slab 1 cm thick, on the blocked
    side)."""
    import meshcat.geometry as g

    out = []
    for b, o in enumerate(obstacles):
        if o.kind == "box":
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = o.rotation, o.center
            out.append((f"obstacle{b}", g.Box(list(o.edges)), T))
        elif o.kind == "sphere":
            out.append((f"obstacle{b}", g.Sphere(o.radius), _translation(o.center)))
        elif o.kind == "capsule":
            length = float(np.linalg.norm(o.b - o.a))
            if length > 1e-9:
                out.append((f"obstacle{b}/body", g.Cylinder(length, o.radius), _segment_transform(o.a, o.b)))
            out.append((f"obstacle{b}/a", g.Sphere(o.radius), _translation(o.a)))
            out.append((f"obstacle{b}/b", g.Sphere(o.radius), _translation(o.b)))
        elif o.kind == "plane":
            n = o.normal
            x = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
            x /= np.linalg.norm(x)
            T = np.eye(4)
            T[:3, :3] = np.c_[x, np.cross(n, x), n]
            T[:3, 3] = (o.offset - 0.005) * n  # the slab's top face on the plane
            out.append((f"obstacle{b}", g.Box([3.0, 3.0, 0.01]), T))
    return out


def _obstacle_points(obstacles) -> np.ndarray:
    """(K, 3) points whose box holds every finite obstacle (a plane has no extent: left out)."""
    out = [np.zeros((0, 3))]
    for o in obstacles:
        if o.kind == "sphere":
            out.append(o.center + o.radius * np.vstack([np.eye(3), -np.eye(3)]))
        elif o.kind == "capsule":
            out.extend(p + o.radius * np.vstack([np.eye(3), -np.eye(3)]) for p in (o.a, o.b))
        elif o.kind == "box":
            signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
            out.append(o.center + (signs * 0.5 * o.edges) @ o.rotation.T)
    return np.vstack(out)


def scene_box(clip: Clip, index=None) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (3,): the world box holding the robot as drawn at the samples ``index`` (default: every
    sample shown), the finite obstacles, the goal and the end-effector trace."""
    from .robot.visual import visual_model

    index = _sampled(clip)[1] if index is None else index
    visual = visual_model(clip.robot)
    radii = np.array([s.radius for s in clip.link_spheres]).reshape(-1, 1)
    points = [clip.ee, _obstacle_points(clip.obstacles)] + ([clip.goal[None]] if clip.goal is not None else [])
    pedestal = _pedestal(clip.robot)
    if visual.parts:
        boxes = [_part_box(part) for part in visual.parts]
        for i in index:
            points.extend(box @ T[:3, :3].T + T[:3, 3] for T, box in zip(visual.poses(clip.q[i]), boxes))
    else:
        for i in index:
            centres, segments = arm_points(clip, clip.q[i])
            points.extend([centres - radii, centres + radii] + [np.array(s) for s in segments])
        if pedestal is not None:
            points.extend(np.array(pedestal) + r for r in (-PEDESTAL_RADIUS, PEDESTAL_RADIUS))
    points = np.vstack(points)
    return points.min(axis=0), points.max(axis=0)


def write_html(clip: Clip, path, fps: int = FPS) -> Path:
    """Write the animation of ``clip`` to ``path`` (one self-contained HTML file)."""
    try:
        import meshcat
        import meshcat.geometry as g
        from meshcat.animation import Animation
    except ImportError:
        raise ValueError("toolkit animate needs meshcat: pip install 'toolkit[animate]' (or pip install meshcat)") from None
    from .robot.visual import visual_model

    rec = _Recorder()
    vis = meshcat.Visualizer(window=rec)
    scene = vis["toolkit"]
    for name, geometry, T in _obstacle_objects(clip.obstacles):
        scene["obstacles"][name].set_object(geometry, g.MeshLambertMaterial(color=OBSTACLE_COLOUR, opacity=0.45,
                                                                            transparent=True))
        scene["obstacles"][name].set_transform(T)
    if clip.goal is not None:
        scene["goal"].set_object(g.Sphere(0.025), g.MeshLambertMaterial(color=GOAL_COLOUR))
        scene["goal"].set_transform(_translation(clip.goal))
    trace = np.ascontiguousarray(clip.ee[:: max(1, len(clip.ee) // 2000)].T, dtype=np.float32)
    scene["trace"].set_object(g.Line(g.PointsGeometry(trace), g.LineBasicMaterial(color=0x000000, linewidth=2)))
    times, index = _sampled(clip, fps)

    # the planner's model: link spheres and the links between the joint origins (constant lengths)
    planner, links = scene["planner"], _links(clip.robot)
    for k, s in enumerate(clip.link_spheres):
        planner[f"sphere{k}"].set_object(g.Sphere(s.radius), g.MeshLambertMaterial(color=ARM_COLOUR))
    for k, (_, end) in enumerate(links):
        planner[f"link{k}"].set_object(g.Cylinder(float(np.linalg.norm(end)), 0.02),
                                       g.MeshLambertMaterial(color=LINK_COLOUR))
    # the robot's own visual parts, where its URDF has them
    visual = visual_model(clip.robot)
    for k, part in enumerate(visual.parts):
        geometry, offset = _part_geometry(part)
        # the part's frame is the node the animation moves; its shape sits in it at ``offset``
        scene["robot"][f"part{k}"]["shape"].set_object(geometry, g.MeshLambertMaterial(
            color=ARM_COLOUR if part.moves else BODY_COLOUR))
        scene["robot"][f"part{k}"]["shape"].set_transform(offset)
    if visual.parts:
        planner.set_property("visible", False)  # the meshes show the robot; the controls show the spheres
    elif (pedestal := _pedestal(clip.robot)) is not None:  # for orientation only: no row models it
        scene["pedestal"].set_object(g.Cylinder(float(pedestal[1][2]), PEDESTAL_RADIUS),
                                     g.MeshLambertMaterial(color=BODY_COLOUR, opacity=0.6, transparent=True))
        scene["pedestal"].set_transform(_segment_transform(*pedestal))

    def pose(at, q):
        """Set every moving object's pose at q on ``at`` (the scene, or an animation frame's)."""
        centres, segments = arm_points(clip, q)
        for k, c in enumerate(centres):
            at["planner"][f"sphere{k}"].set_transform(_translation(c))
        for k, (a, b) in enumerate(segments):
            at["planner"][f"link{k}"].set_transform(_segment_transform(a, b))
        for k, (part, T) in enumerate(zip(visual.parts, visual.poses(q))):
            if part.moves or at is scene:
                at["robot"][f"part{k}"].set_transform(T)

    animation = Animation(default_framerate=fps)
    for frame, i in enumerate(index):
        with animation.at_frame(vis, frame) as f:
            pose(f["toolkit"], clip.q[i])
    pose(scene, clip.q[0])  # the pose before the animation starts
    # camera: meshcat's orbit controls look at the world origin, so the scene is shifted to put the
    # middle of the box holding everything drawn there; the camera is behind the robot's left
    # shoulder and above, at the distance where the box's bounding ball fills the vertical field of
    # view, given in meshcat's y-up camera frame: (x, z, -y)
    lo, hi = scene_box(clip, index)
    distance = 0.5 * float(np.linalg.norm(hi - lo)) / math.sin(math.radians(0.5 * CAMERA_FOV))
    camera = distance * CAMERA_DIRECTION
    scene.set_transform(_translation(-0.5 * (lo + hi)))
    vis["/Cameras/default/rotated/<object>"].set_property("position", [camera[0], camera[2], -camera[1]])
    vis["/Grid"].set_property("visible", False)  # it would cut the scene at the workspace's height
    vis["/Background"].set_property("visible", False)  # the page's white shows through
    vis["/Axes"].set_property("visible", False)
    vis.set_animation(animation, play=True, repetitions=100000)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    legend = ("orange: the robot's meshes on the planned joints (its link spheres: toolkit/planner in the controls)"
              if visual.parts else "orange: link spheres")
    path.write_text(_page(rec.commands, clip.title, float(times[-1] - times[0]), legend))
    return path


def _page(commands: list[bytes], title: str, duration: float, legend: str) -> str:
    """meshcat's viewer page with its JavaScript inlined and the commands decoded from base64 text."""
    from importlib.resources import files

    viewer_js = (files("meshcat") / "viewer" / "dist" / "main.min.js").read_text()
    blobs = ",\n".join(f'"{base64.b64encode(c).decode()}"' for c in commands)
    safe_title = title.replace("&", "&amp;").replace("<", "&lt;")
    return f"""<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{safe_title}</title>
<style>body {{ margin: 0; background: #ffffff; }} #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#caption {{ position: absolute; left: 8px; bottom: 6px; font: 13px sans-serif; color: #222;
            background: rgba(255,255,255,0.7); padding: 2px 6px; }}</style></head>
<body>
<div id="meshcat-pane"></div>
<div id="caption">{safe_title} &mdash; {duration:.2f} s; {legend}, gold: goal, black: end-effector trace</div>
<script>
{viewer_js}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
var commands = [
{blobs}
];
for (var k = 0; k < commands.length; k++) {{
  var text = atob(commands[k]), bytes = new Uint8Array(text.length);
  for (var i = 0; i < text.length; i++) bytes[i] = text.charCodeAt(i);
  viewer.handle_command_bytearray(bytes);
}}
// "#t=SECONDS": paused at that time of the animation (for screenshots); else it plays in a loop
var match = /t=([0-9.eE+-]+)/.exec(window.location.hash);
if (match) {{
  viewer.animator.pause();
  viewer.animator.seek(parseFloat(match[1]));
}}
</script>
</body>
</html>
"""


# -- the keyframe strip ---------------------------------------------------------------------------------
def write_keyframes(clip: Clip, path, frames: int = 5) -> Path:
    """A PNG strip of ``frames`` moments (evenly spaced over the clip) in 3D: the arm's link spheres
    and links, the obstacles' edges, the goal, the trace so far."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    moments = np.linspace(0, len(clip.t) - 1, frames).round().astype(int)
    fig = plt.figure(figsize=(3.6 * frames, 4.0))
    edges = _obstacle_edges(clip.obstacles)
    arms = [arm_points(clip, clip.q[i])[0] for i in moments]
    everything = np.vstack([clip.ee] + edges + arms + ([clip.goal[None]] if clip.goal is not None else []))
    lo, hi = everything.min(axis=0), everything.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.55 * float(np.max(hi - lo)) + 0.05
    for n, i in enumerate(moments):
        ax = fig.add_subplot(1, frames, n + 1, projection="3d")
        for e in edges:
            ax.plot(*e.T, color="#4A90D9", lw=0.8, alpha=0.8)
        centres, segments = arm_points(clip, clip.q[i])
        for a, b in segments:
            ax.plot(*np.c_[a, b], color="0.45", lw=2)
        ax.scatter(*centres.T, s=40, color="#FF7F0E", depthshade=True)
        ax.plot(*clip.ee[: i + 1].T, color="k", lw=1)
        if clip.goal is not None:
            ax.scatter(*clip.goal, s=90, marker="*", color="gold", edgecolor="k")
        for k, axis in enumerate("xyz"):
            getattr(ax, f"set_{axis}lim")(centre[k] - half, centre[k] + half)
        ax.set_box_aspect((1, 1, 1), zoom=1.25)
        ax.view_init(elev=30, azim=145)  # from behind the robot's left shoulder, as the HTML
        ax.set_title(f"t = {clip.t[i] - clip.t[0]:.2f} s", fontsize=9)
        ax.tick_params(labelsize=6)
    fig.suptitle(clip.title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _obstacle_edges(obstacles) -> list[np.ndarray]:
    """(2, 3) segments outlining each finite obstacle (box edges; a sphere or capsule's axis-aligned
    circles are left to the HTML) for the 3D strip."""
    out = []
    for o in obstacles:
        if o.kind != "box":
            continue
        signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        corners = o.center + (signs * 0.5 * o.edges) @ o.rotation.T
        for a in range(8):
            for b in range(a + 1, 8):
                if np.count_nonzero(signs[a] != signs[b]) == 1:
                    out.append(np.array([corners[a], corners[b]]))
    return out


def animate(source, problem=None, *, out, keyframes=None, experiment: str = "unconstrained",
            method: str = "optimal-adapt", goal: int = 0) -> list[Path]:
    """Write the HTML animation ``out`` (and the keyframe strip ``keyframes`` if given) of ``source``:
    a Result with its ``problem`` (default: the problem the planner's result carries), at any
    dynamics level; or a folder written by ``toolkit solve --out`` or ``toolkit reproduce --out``
    (``experiment``, ``method``, ``goal``: which of a reproduce folder's kept trajectories)."""
    from .result import Result

    if isinstance(source, Result):
        problem = source.problem if problem is None else problem
        if problem is None:
            raise ValueError(f"animate: the {source.method} result carries no problem; pass the problem it solved")
        clip = clip_of(problem, source.xs, f"{problem.robot.name}: {source.method} ({source.backend}), {source.status}")
    elif problem is not None:
        raise ValueError("animate: a problem goes with a Result; a folder says its own problem")
    elif not isinstance(source, (str, os.PathLike)):
        raise TypeError(f"animate: source is a Result or a folder path, got {type(source).__name__}")
    else:
        clip = load_clip(source, experiment, method, goal)
    paths = [write_html(clip, out)]
    if keyframes:
        paths.append(write_keyframes(clip, keyframes))
    return paths
