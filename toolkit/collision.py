"""coal as the judge: the exact distance between a robot's URDF collision geometry and the obstacles,
and between its own links, over a joint trajectory -- never the planner's link spheres.

What is judged. Pinocchio reads the URDF's <collision> elements (``pin.buildGeomFromUrdf``, meshes
through coal) and the geometry is reduced with the model, so a part on a locked joint (a finger, the
torso) rides on the link it is locked to. The obstacles (toolkit.problem.shapes) become coal shapes
fixed in the world: Sphere, Box (its rotation), Capsule (coal's is centred on its axis z) and Plane
(coal.Halfspace, the blocked side n.p <= offset). The pairs are

- every (robot part, obstacle);
- every pair of robot parts that can touch: parts on different links, minus links adjacent in the
  URDF tree (a joint between them, fixed joints included), minus the SRDF's disabled pairs where
  example-robot-data ships an SRDF for the robot (toolkit.robot.catalog, ``srdf``), minus parts that
  no planned joint moves relative to each other (on one joint of the reduced model: their distance is
  constant, e.g. the Panda's hand and its locked fingers, which touch by design).

Signed distances. coal's distance between two convex solids (primitives, or a convex mesh) is signed:
GJK/EPA gives the penetration depth as a negative distance. A collision mesh is a BVH of triangles, and
coal's distance to it is measured between surfaces: exact while the two are apart; once the surfaces
meet, 0 between two meshes and the deepest triangle's penetration between a mesh and a primitive,
neither of them the depth of the solids; and a part wholly inside a mesh reads as clear (measured:
+3.8 cm for a 1 cm sphere at the centre of the Panda's link 3, where the link's convex hull gives
-5.8 cm). So each mesh's convex hull (coal's ConvexBase, built by qhull from its vertices) is kept
beside it, and a pair with a mesh is reported as

- apart (coal's mesh distance > 0): coal's distance to the mesh itself, exact -- the URDF's geometry,
  not an approximation;
- surfaces met (<= 0): the hulls' signed distance, negative by the hulls' penetration depth, which
  bounds the meshes' (the hulls hold the meshes, so what separates the hulls separates the meshes).

The hulls also skip stages: a hull's distance is a lower bound of its mesh's, so the mesh is measured
only at the stages whose hull distance is below the smallest found so far, and the minimum over the
trajectory is exact at a fraction of the cost (a mesh distance costs 7-150 ms a stage on the catalogue
robots when every pair is measured, the hulls 0.1-3 ms). A part wholly inside a mesh is reached only
by crossing its surface, which the judge sees at the stages in between when it judges every stage of a
motion that starts clear; a trajectory that starts with a part inside another is not seen colliding
there.

Robots without collision geometry (the bundled Fetch) are judged on the planner's default link
spheres (toolkit.problem.geometry) as coal spheres, and the report says so (``geometry: "spheres"``);
their self-collision is not judged (neighbouring spheres of a chain overlap by construction).
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

PENETRATION_TOLERANCE = 1e-4
"""m: a pair is in collision when its signed distance is below minus this (the planner's own
tolerance on obstacle rows, ILQROptions.tol_obstacle, and the experiments' COLLISION_TOLERANCE)."""


@dataclass(frozen=True)
class PairDistance:
    """The smallest signed distance (m, negative: penetration depth) of one pair over a trajectory,
    at ``stage`` (an index into the trajectory's rows); ``kind`` "obstacle" (``b`` names the obstacle)
    or "self" (``b`` is another part of the robot)."""

    a: str
    b: str
    kind: str
    distance: float
    stage: int

    def to_json(self) -> dict:
        return {"a": self.a, "b": self.b, "kind": self.kind, "distance": self.distance, "stage": self.stage}


@dataclass
class CollisionReport:
    """The judgement of a trajectory: every pair's smallest distance (``pairs``, closest first), which
    geometry was judged (``geometry``: "urdf" or "spheres", ``note`` says why and how), the stages
    judged (every ``stride``-th of ``stages`` rows, the last one always) and the tolerance."""

    robot: str
    geometry: str
    note: str
    stages: int
    stride: int
    pairs: list[PairDistance]
    tolerance: float = PENETRATION_TOLERANCE
    seconds: float = 0.0
    judged: list[int] = field(default_factory=list)

    @property
    def closest(self) -> PairDistance | None:
        return self.pairs[0] if self.pairs else None

    @property
    def min_distance(self) -> float | None:
        return self.pairs[0].distance if self.pairs else None

    @property
    def in_collision(self) -> list[PairDistance]:
        """The pairs that penetrate by more than ``tolerance`` somewhere on the trajectory."""
        return [p for p in self.pairs if p.distance < -self.tolerance]

    @property
    def collided(self) -> bool:
        return bool(self.in_collision)

    def min_of(self, kind: str) -> float | None:
        values = [p.distance for p in self.pairs if p.kind == kind]
        return min(values) if values else None

    def to_json(self, all_pairs: bool = False) -> dict:
        """The report as JSON: the minimum, the closest pair and its stage, the pairs in collision and
        (``all_pairs``) every pair's minimum."""
        closest = self.closest
        out = {"judge": "coal", "robot": self.robot, "geometry": self.geometry, "note": self.note,
               "stages": self.stages, "stride": self.stride, "tolerance_m": self.tolerance,
               "min_distance_m": self.min_distance, "closest": closest.to_json() if closest else None,
               "min_obstacle_distance_m": self.min_of("obstacle"), "min_self_distance_m": self.min_of("self"),
               "collided": self.collided, "pairs_in_collision": [p.to_json() for p in self.in_collision],
               "seconds": self.seconds}
        if all_pairs:
            out["pairs"] = [p.to_json() for p in self.pairs]
        return out


class CollisionJudge:
    """The robot's judged geometry, the obstacles and the pairs, ready to measure configurations.

    ``distances(q)`` is the signed distance of every pair (``pair_names``) at q (planning
    coordinates); ``judge(qs)`` the report of a trajectory. ``srdf``: the SRDF whose disabled pairs are
    left out (default: the one example-robot-data ships for a catalogue robot, toolkit.robot.catalog)."""

    def __init__(self, robot, obstacles=(), srdf: str | Path | None = None):
        from .problem.shapes import shape
        from .robot.model import _configuration

        if srdf is not None and not Path(srdf).is_file():
            raise ValueError(f"srdf: no such file {srdf}")
        self.robot = robot
        self.obstacles = [shape(o) for o in obstacles]
        full = robot.full_model
        locked = [j for j in range(1, full.njoints) if full.names[j] not in robot.joint_names]
        geometry = _urdf_collision_geometry(robot)
        if geometry.ngeoms:
            self.geometry_kind = "urdf"
            self.model, self.geometry = pin.buildReducedModel(full, geometry, locked,
                                                               _configuration(full, robot.locked))
            self.meshes = _hulls(self.geometry)
            self.srdf = _srdf_path(robot) if srdf is None else Path(srdf)
            self.note = (f"the URDF's collision geometry ({self.geometry.ngeoms} parts"
                         + (f", {len(self.meshes)} of them meshes, measured where their convex hulls come close"
                            if self.meshes else "") + "); "
                         + (f"self pairs minus adjacent links and the disabled pairs of {self.srdf.name}"
                            if self.srdf else "self pairs minus adjacent links and, without an SRDF, the pairs "
                            "in contact at home"))
        else:
            from .problem.geometry import default_link_spheres

            self.geometry_kind = "spheres"
            self.model = robot.model
            self.geometry = _sphere_geometry(robot, default_link_spheres(robot))
            self.meshes, self.srdf = {}, None
            self.note = (f"{robot.urdf.name} has no collision geometry: the planner's {self.geometry.ngeoms} link "
                         "spheres are judged against the obstacles, self-collision is not judged")
        self.parts = [g.name for g in self.geometry.geometryObjects]
        self.links = [self.model.frames[g.parentFrame].name for g in self.geometry.geometryObjects]
        self.home_contacts: list[tuple[str, str]] = []
        self.self_pairs = self._self_pairs(full) if self.geometry_kind == "urdf" else []
        if self.home_contacts:
            self.note += ": " + ", ".join(f"{a} / {b}" for a, b in self.home_contacts)
        n_parts = len(self.parts)
        for k, obstacle in enumerate(self.obstacles):
            self.geometry.addGeometryObject(_obstacle_object(f"obstacle {k} ({obstacle.kind})", obstacle))
        self.obstacle_pairs = [(i, n_parts + k) for i in range(n_parts) for k in range(len(self.obstacles))]
        for i, j in self.obstacle_pairs + self.self_pairs:
            self.geometry.addCollisionPair(pin.CollisionPair(i, j))
        self.pairs = self.obstacle_pairs + self.self_pairs
        self.pair_names = [(self.geometry.geometryObjects[i].name, self.geometry.geometryObjects[j].name,
                            "obstacle" if j >= n_parts else "self") for i, j in self.pairs]
        self._data = self.model.createData()
        self._geometry_data = pin.GeometryData(self.geometry)

    def _self_pairs(self, full) -> list[tuple[int, int]]:
        """Pairs of parts that can touch: on different joints of the reduced model (pin's
        addAllCollisionPairs), minus the SRDF's disabled pairs (pin.removeCollisionPairs), minus
        adjacent links of the URDF tree; without an SRDF, also minus the pairs whose parts meet at the
        robot's home configuration (``home_contacts``: the rule by which an SRDF disables a pair as
        "Default", in contact by design)."""
        self.geometry.addAllCollisionPairs()
        if self.srdf:
            pin.removeCollisionPairs(self.model, self.geometry, str(self.srdf))
        adjacent = _adjacent_links(full)
        pairs = []
        for cp in self.geometry.collisionPairs:
            i, j = sorted((cp.first, cp.second))
            if self.links[i] != self.links[j] and frozenset((self.links[i], self.links[j])) not in adjacent:
                pairs.append((i, j))
        self.geometry.removeAllCollisionPairs()
        if not self.srdf:
            data, geometry_data = self.model.createData(), pin.GeometryData(self.geometry)
            pin.framesForwardKinematics(self.model, data, self.robot.to_pinocchio(self.robot.home))
            pin.updateGeometryPlacements(self.model, data, self.geometry, geometry_data)
            at_home = {(i, j): self._coal_distance((i, j), geometry_data) for i, j in pairs}
            self.home_contacts = [(self.parts[i], self.parts[j]) for (i, j), d in at_home.items() if d <= 0]
            pairs = [pair for pair, d in at_home.items() if d > 0]
        return pairs

    def bounds(self, q) -> np.ndarray:
        """The signed distance (m) of every pair (``pair_names``) at q (planning coordinates) with the
        meshes' convex hulls: exact for pairs without a mesh, a lower bound for the others."""
        pin.computeDistances(self.model, self._data, self.geometry, self._geometry_data, self.robot.to_pinocchio(q))
        return np.array([r.min_distance for r in self._geometry_data.distanceResults])

    def _place(self, q) -> None:
        """The parts' placements at q (``_geometry_data.oMg``), without measuring."""
        pin.forwardKinematics(self.model, self._data, self.robot.to_pinocchio(q))
        pin.updateGeometryPlacements(self.model, self._data, self.geometry, self._geometry_data)

    def distances(self, q) -> np.ndarray:
        """coal's distance (m) of every pair (``pair_names``) at q, the meshes measured as they are."""
        bounds = self.bounds(q)
        return np.array([self._mesh_distance(p, bounds[p]) if self._has_mesh(p) else bounds[p]
                         for p in range(len(self.pairs))])

    def _has_mesh(self, p: int) -> bool:
        return any(k in self.meshes for k in self.pairs[p])

    def _mesh_distance(self, p: int, bound: float) -> float:
        """Pair ``p``'s distance with its meshes as they are, at the placements of the last bounds() or
        _place(); where the surfaces meet, its hulls' signed distance ``bound`` (the module docstring)."""
        d = self._coal_distance(self.pairs[p], self._geometry_data)
        return d if d > 0 else min(d, bound)

    def _coal_distance(self, pair: tuple[int, int], geometry_data) -> float:
        """coal's distance between the two parts of ``pair`` (meshes as they are) at the placements of
        ``geometry_data``."""
        import coal

        solids = [self.meshes.get(k, self.geometry.geometryObjects[k].geometry) for k in pair]
        places = [geometry_data.oMg[k] for k in pair]
        return float(coal.distance(solids[0], coal.Transform3s(places[0].rotation, places[0].translation),
                                   solids[1], coal.Transform3s(places[1].rotation, places[1].translation),
                                   coal.DistanceRequest(), coal.DistanceResult()))

    def judge(self, qs, stride: int = 1, tolerance: float = PENETRATION_TOLERANCE) -> CollisionReport:
        """The report of the trajectory ``qs`` (K, nq), every ``stride``-th row and the last one."""
        import time

        qs = np.asarray(qs, dtype=float)
        if qs.ndim != 2 or qs.shape[1] != self.robot.nq or not len(qs):
            raise ValueError(f"qs must be a (K, nq = {self.robot.nq}) joint trajectory of robot "
                             f"{self.robot.name!r}, got the shape {qs.shape}")
        if not np.isfinite(qs).all():
            raise ValueError("qs holds a NaN or an infinite joint value")
        if int(stride) != stride or stride < 1:
            raise ValueError(f"stride must be a whole number >= 1, got {stride!r}")
        judged = sorted(set(range(0, len(qs), int(stride))) | {len(qs) - 1})
        t0 = time.perf_counter()
        table = np.array([self.bounds(qs[k]) for k in judged]).reshape(len(judged), len(self.pairs))
        where = np.argmin(table, axis=0) if len(self.pairs) else np.zeros(0, int)
        minima = table[where, np.arange(len(self.pairs))]
        for p in (p for p in range(len(self.pairs)) if self._has_mesh(p)):
            # the mesh's distance is at least its hull's: only stages whose bound is below the best so far can lower it
            best, at = np.inf, where[p]
            for s in np.argsort(table[:, p], kind="stable"):
                if table[s, p] >= best:
                    break
                self._place(qs[judged[s]])
                d = self._mesh_distance(p, table[s, p])
                if d < best:
                    best, at = d, s
            minima[p], where[p] = best, at
        seconds = time.perf_counter() - t0
        pairs = sorted((PairDistance(a, b, kind, float(minima[p]), int(judged[where[p]]))
                        for p, (a, b, kind) in enumerate(self.pair_names)), key=lambda p: p.distance)
        return CollisionReport(self.robot.name, self.geometry_kind, self.note, len(qs), int(stride), pairs,
                               float(tolerance), seconds, judged)


@functools.lru_cache(maxsize=8)
def collision_judge(robot, obstacles: tuple = ()) -> CollisionJudge:
    """The CollisionJudge of ``robot`` among ``obstacles`` (a tuple of shapes), built once per pair."""
    return CollisionJudge(robot, obstacles)


def judge(robot, obstacles, qs, stride: int = 1, tolerance: float = PENETRATION_TOLERANCE) -> CollisionReport:
    """coal's judgement of the joint trajectory ``qs`` (K, nq; e.g. (N + 1, nq), a plan's or an
    execution's) of ``robot`` among ``obstacles`` (shapes or their dicts): every pair's smallest signed
    distance over the rows judged (every ``stride``-th and the last)."""
    from .problem.shapes import shape

    return collision_judge(robot, tuple(shape(o) for o in obstacles)).judge(qs, stride, tolerance)


def judge_folder(folder, stride: int = 1) -> dict:
    """coal's judgement of what ``toolkit solve --out`` (the plan, trajectory.npz; its problem rebuilt
    from result.json's problem name, as ``toolkit animate`` does) or ``toolkit reproduce --out`` (each
    kept trajectory: the executed motion at 1 ms and its plan) wrote in ``folder``: one entry per
    trajectory judged, and the closest of them (``closest``: the trajectory, the pair, the stage, the
    time)."""
    folder = Path(folder)
    entries = []
    if (folder / "trials.jsonl").exists() or (folder / "trajectories").is_dir():
        from . import scene as scenes
        from .reproduce.run import TRAJECTORIES, load_trajectory

        paths = sorted((folder / TRAJECTORIES).glob("*.npz"))
        if not paths:
            raise ValueError(f"{folder / TRAJECTORIES} holds no trajectory to judge")
        judges = {}
        for path in paths:
            traj = load_trajectory(path)
            problem = scenes.make_problem(traj["goal"], traj["dt"], traj["scene"])
            key = (traj["scene"], tuple(problem.obstacles))
            judges.setdefault(key, CollisionJudge(problem.robot, problem.obstacles))
            plan_times = traj["dt"] * np.arange(len(traj["q_plan"]))
            for motion, qs, times in (("executed", traj["q"], traj["t"]), ("plan", traj["q_plan"], plan_times)):
                entries.append(_entry(path.stem, motion, judges[key].judge(qs, stride), times))
    elif (folder / "trajectory.npz").exists() and (folder / "result.json").exists():
        import json

        from .problem.registry import load_checked

        summary = json.loads((folder / "result.json").read_text())
        problem = load_checked(summary["problem"], {})
        with np.load(folder / "trajectory.npz") as data:
            t, xs, joints = data["t"], data["xs"], [str(n) for n in data["joint_names"]]
        if joints != problem.robot.joint_names:
            raise ValueError(f"{folder}: trajectory.npz's joints are {', '.join(joints)}; problem "
                             f"{summary['problem']!r}'s robot has {', '.join(problem.robot.joint_names)}")
        report = CollisionJudge(problem.robot, problem.obstacles).judge(xs[:, :problem.nq], stride)
        entries.append(_entry(summary["problem"], "plan", report, t))
    else:
        raise ValueError(f"{folder} holds neither a `toolkit solve --out` folder (trajectory.npz, result.json) "
                         "nor a `toolkit reproduce --out` folder (trials.jsonl, trajectories/)")
    judged = [e for e in entries if e["min_distance_m"] is not None]
    closest = min(judged, key=lambda e: e["min_distance_m"]) if judged else None
    return {"folder": str(folder), "stride": int(stride), "trajectories": entries,
            "collided": [f"{e['trajectory']} ({e['motion']})" for e in entries if e["collided"]],
            "min_distance_m": closest["min_distance_m"] if closest else None,
            "closest": None if closest is None else {"trajectory": closest["trajectory"], "motion": closest["motion"],
                                                     **closest["closest"], "time_s": closest["closest_time_s"]}}


def _entry(name: str, motion: str, report: CollisionReport, times) -> dict:
    """One trajectory's judgement in judge_folder's JSON (``motion``: "plan" or "executed"), with the
    time of its closest stage."""
    closest = report.closest
    return {"trajectory": name, "motion": motion, **report.to_json(),
            "closest_time_s": None if closest is None else float(np.asarray(times)[closest.stage])}


# -- the geometry ------------------------------------------------------------------------------------------
def _urdf_collision_geometry(robot) -> pin.GeometryModel:
    """The URDF's collision geometry on the full model (empty when the URDF has none or a mesh is missing)."""
    from .robot.visual import _package_dirs

    try:
        return pin.buildGeomFromUrdf(robot.full_model, str(robot.urdf), pin.COLLISION,
                                     package_dirs=_package_dirs(robot.urdf))
    except (RuntimeError, ValueError) as err:  # a mesh file that is not there: judged on the spheres
        warnings.warn(f"{robot.urdf}: its collision geometry could not be read ({err}); judged on the link spheres",
                      stacklevel=3)
        return pin.GeometryModel()


def _hulls(geometry: pin.GeometryModel) -> dict[int, object]:
    """Replace every mesh of ``geometry`` by its convex hull (the lower bound that skips stages: the
    module docstring); returns the meshes by the index of their part."""
    import coal

    meshes = {}
    for k, obj in enumerate(geometry.geometryObjects):
        if isinstance(obj.geometry, coal.BVHModelBase):
            meshes[k] = obj.geometry
            meshes[k].buildConvexHull(True, "Qt")
            obj.geometry = meshes[k].convex
    return meshes


def _sphere_geometry(robot, spheres) -> pin.GeometryModel:
    """The link spheres as coal spheres on their frames (a robot without collision geometry)."""
    import coal

    geometry, model = pin.GeometryModel(), robot.model
    for k, s in enumerate(spheres):
        frame_id = model.getFrameId(s.frame)
        frame = model.frames[frame_id]
        placement = frame.placement * pin.SE3(np.eye(3), np.asarray(s.offset))
        geometry.addGeometryObject(pin.GeometryObject(f"link sphere {k} on {s.frame}", frame.parentJoint, frame_id,
                                                      placement, coal.Sphere(s.radius)))
    return geometry


def _obstacle_object(name: str, obstacle) -> pin.GeometryObject:
    """An obstacle as a coal shape fixed in the world (joint 0) at its placement."""
    import coal

    if obstacle.kind == "sphere":
        solid, placement = coal.Sphere(obstacle.radius), pin.SE3(np.eye(3), obstacle.center)
    elif obstacle.kind == "box":
        solid, placement = coal.Box(*obstacle.edges), pin.SE3(obstacle.rotation, obstacle.center)
    elif obstacle.kind == "capsule":
        axis = obstacle.b - obstacle.a
        length = float(np.linalg.norm(axis))
        rotation = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), axis / length).matrix()
        solid, placement = coal.Capsule(obstacle.radius, length), pin.SE3(rotation, 0.5 * (obstacle.a + obstacle.b))
    elif obstacle.kind == "plane":  # free side normal.p >= offset: the solid is the other half-space
        solid, placement = coal.Halfspace(obstacle.normal, obstacle.offset), pin.SE3.Identity()
    else:
        raise ValueError(f"obstacle {name}: the judge has no coal shape for kind {obstacle.kind!r}")
    return pin.GeometryObject(name, 0, 0, placement, solid)


def _adjacent_links(model: pin.Model) -> set[frozenset]:
    """{link, parent link} for every link (BODY frame) of ``model``: a joint, movable or fixed, between them."""
    bodies = {k for k, f in enumerate(model.frames) if f.type == pin.FrameType.BODY}
    adjacent = set()
    for k in bodies:
        parent = model.frames[k].parentFrame
        while parent not in bodies and parent != model.frames[parent].parentFrame:
            parent = model.frames[parent].parentFrame
        if parent in bodies and parent != k:
            adjacent.add(frozenset((model.frames[k].name, model.frames[parent].name)))
    return adjacent


def _srdf_path(robot) -> Path | None:
    """The SRDF example-robot-data ships for a catalogue robot (toolkit.robot.catalog's ``srdf``), or None."""
    from .robot.catalog import CATALOG, example_robot_data_dir, urdf_path

    entry = CATALOG.get(robot.name)
    if entry is None or not entry.srdf or robot.urdf != urdf_path(entry):
        return None
    path = example_robot_data_dir() / entry.srdf
    return path if path.is_file() else None
