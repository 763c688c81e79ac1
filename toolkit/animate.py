"""``toolkit animate``: a self-contained 3D animation (one HTML file) and a PNG keyframe strip of a
trajectory that ``toolkit solve --out`` or ``toolkit reproduce --out`` wrote.

What is drawn: the arm as the planner sees it -- its link spheres (orange, the model every obstacle
row and the sampling planners' validity checker read) joined by the links between the joint origins
(grey) -- the obstacles in their true shape and pose (translucent), the goal (gold) and the
end-effector trace (black). The Fetch URDF of this toolkit carries no visual meshes, so the link
spheres *are* the arm's geometry here.

How: the scene is stated with meshcat's Python geometry and animation classes and encoded by its
own command encoder (msgpack), then written into meshcat's viewer page with its JavaScript
(three.js included) inlined, as meshcat's static HTML export does; the commands are decoded in the
page from base64 text, so the file makes no request of any kind, not even to a local server (the
export's zmq server is not needed: the commands go straight into the page). Open it in any browser;
``FILE.html#t=2.5`` shows the arm paused at 2.5 s (used by the tests' screenshots), without a
fragment it plays in a loop.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ARM_COLOUR, LINK_COLOUR, GOAL_COLOUR, OBSTACLE_COLOUR = 0xFF7F0E, 0x777777, 0xFFC000, 0x4A90D9
FPS = 25
TORSO_TOP = 0.70  # m: the drawn torso column's height, below the shoulder (0.73 m)
WORKSPACE_CENTRE = np.array([0.6, 0.0, 0.75])  # m, base_link: what the camera looks at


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


# -- what a folder holds -------------------------------------------------------------------------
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
            t, xs, ee, goal_p = data["t"], data["xs"], data["ee"], data["goal"]
        if xs.shape[1] != problem.nq:
            raise ValueError(f"{folder}: trajectory.npz has {xs.shape[1]} joints, problem {summary['problem']!r} "
                             f"{problem.nq}")
        title = f"{summary['problem']}: {summary.get('method', '?')} ({summary.get('backend', '?')}), the plan"
        return Clip(t, xs, ee, None if np.isnan(goal_p).any() else goal_p, problem.robot,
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
    """(joint frame, child joint origin in it) of each arm link, the segments the link spheres cover."""
    model = robot.model
    names = set(robot.joint_names)
    out = []
    for j in range(1, model.njoints):
        if model.names[j] not in names:
            continue
        for c in range(j + 1, model.njoints):
            if model.parents[c] == j:
                out.append((model.names[j], np.array(model.jointPlacements[c].translation)))
    return out


def arm_points(clip: Clip, q) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """(link sphere centres (S, 3), link segments [(a, b)]) at configuration q, world."""
    links = _links(clip.robot)
    poses = _frame_poses(clip.robot, {s.frame for s in clip.link_spheres} | {f for f, _ in links}, q)
    centres = np.array([poses[s.frame][0] + poses[s.frame][1] @ s.offset for s in clip.link_spheres]).reshape(-1, 3)
    segments = [(poses[f][0], poses[f][0] + poses[f][1] @ end) for f, end in links]
    return centres, segments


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
    """The pose of meshcat's unit-height cylinder (axis y, centred) spanning a -> b, scaled in y."""
    d = np.asarray(b) - np.asarray(a)
    length = max(float(np.linalg.norm(d)), 1e-9)
    y = d / length
    x = np.cross(y, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(y, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.c_[x, y * length, np.cross(x, y)]
    T[:3, 3] = 0.5 * (np.asarray(a) + np.asarray(b))
    return T


def _obstacle_objects(obstacles):
    """(name, meshcat geometry, pose) of each obstacle: boxes, spheres, capsules (a cylinder and two
    balls) and planes (a 3 m x 3 m slab 1 cm thick, on the blocked side)."""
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
            T = _segment_transform(o.a, o.b)
            T[:3, 1] /= np.linalg.norm(o.b - o.a)  # the geometry has the true height below
            out.append((f"obstacle{b}/body", g.Cylinder(float(np.linalg.norm(o.b - o.a)), o.radius), T))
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


def write_html(clip: Clip, path, fps: int = FPS) -> Path:
    """Write the animation of ``clip`` to ``path`` (one self-contained HTML file)."""
    try:
        import meshcat
        import meshcat.geometry as g
        from meshcat.animation import Animation
    except ImportError:
        raise ValueError("toolkit animate needs meshcat: pip install 'toolkit[animate]' (or pip install meshcat)") from None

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
    centres0, segments0 = arm_points(clip, clip.q[0])
    # the robot's torso, for orientation only (the planner models the arm's links alone)
    scene["torso"].set_object(g.Cylinder(1.0, 0.12), g.MeshLambertMaterial(color=0xBBBBBB, opacity=0.6, transparent=True))
    scene["torso"].set_transform(_segment_transform([-0.05, 0, 0], [-0.05, 0, TORSO_TOP]))
    for k, s in enumerate(clip.link_spheres):
        scene["arm"][f"sphere{k}"].set_object(g.Sphere(s.radius), g.MeshLambertMaterial(color=ARM_COLOUR))
    for k in range(len(segments0)):
        scene["arm"][f"link{k}"].set_object(g.Cylinder(1.0, 0.02), g.MeshLambertMaterial(color=LINK_COLOUR))
    animation = Animation(default_framerate=fps)
    for frame, i in enumerate(index):
        centres, segments = arm_points(clip, clip.q[i])
        with animation.at_frame(vis, frame) as f:
            for k, c in enumerate(centres):
                f["toolkit"]["arm"][f"sphere{k}"].set_transform(_translation(c))
            for k, (a, b) in enumerate(segments):
                f["toolkit"]["arm"][f"link{k}"].set_transform(_segment_transform(a, b))
    for k, c in enumerate(centres0):  # the pose before the animation starts
        scene["arm"][f"sphere{k}"].set_transform(_translation(c))
    for k, (a, b) in enumerate(segments0):
        scene["arm"][f"link{k}"].set_transform(_segment_transform(a, b))
    # camera: meshcat's orbit controls look at the world origin, so the scene is shifted to put the
    # workspace in front of the robot there; the camera is behind the robot's left shoulder and
    # above (the shelf is open towards the robot), given in meshcat's y-up camera frame: (x, z, -y)
    scene.set_transform(_translation(-WORKSPACE_CENTRE))
    vis["/Cameras/default/rotated/<object>"].set_property("position", [-1.0, 0.85, -0.75])
    vis["/Grid"].set_property("visible", False)  # it would cut the scene at the workspace's height
    vis["/Background"].set_property("visible", False)  # the page's white shows through
    vis["/Axes"].set_property("visible", False)
    vis.set_animation(animation, play=True, repetitions=100000)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(_page(rec.commands, clip.title, float(times[-1] - times[0])))
    return path


def _page(commands: list[bytes], title: str, duration: float) -> str:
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
<div id="caption">{safe_title} &mdash; {duration:.2f} s; orange: link spheres, gold: goal, black: end-effector trace</div>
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


def animate(folder, out, keyframes=None, experiment: str = "unconstrained", method: str = "optimal-adapt",
            goal: int = 0) -> list[Path]:
    """Write the HTML animation (and the keyframe strip if ``keyframes``) of what ``folder`` holds."""
    clip = load_clip(folder, experiment, method, goal)
    paths = [write_html(clip, out)]
    if keyframes:
        paths.append(write_keyframes(clip, keyframes))
    return paths
