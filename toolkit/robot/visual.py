"""The robot's visual geometry as its URDF states it: meshes and primitives, and where each one is at
a configuration of the planned joints (for pictures only: no row of any problem reads it).

Pinocchio reads the URDF's <visual> elements (``pin.buildGeomFromUrdf``, its meshes through coal), and
the geometry is reduced with the model, so a part on a locked joint (a finger, the torso) rides on
the link it is locked to. Meshes are simplified by vertex clustering (vertices within one grid cell
merged, the triangles that collapse dropped) to at most MAX_TRIANGLES over the robot: the Panda's
URDF meshes hold 135 000 triangles (10.6 MB of COLLADA), more than a page should carry for a picture.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

MAX_TRIANGLES = 40_000  # over the whole robot, after simplification
FIRST_CELL = 0.002  # m: the finest clustering grid tried; doubled until the robot fits MAX_TRIANGLES


@dataclass(frozen=True)
class VisualPart:
    """One visual element: ``kind`` "mesh" (``vertices`` (V, 3) m and ``faces`` (F, 3) in the part's
    frame), "box" (``size``: the edges), "sphere" (``size``: (radius,)) or "cylinder" (``size``: (radius,
    length), axis z, centred); ``moves``: whether a planned joint carries it."""

    name: str
    kind: str
    size: tuple = ()
    vertices: np.ndarray | None = None
    faces: np.ndarray | None = None
    moves: bool = False


class VisualModel:
    """The visual parts of ``robot`` and their world poses at a configuration q (planning coordinates)."""

    def __init__(self, robot):
        from .model import _configuration

        self.robot = robot
        full = robot.full_model
        try:
            geometry = pin.buildGeomFromUrdf(full, str(robot.urdf), pin.VISUAL, package_dirs=_package_dirs(robot.urdf))
        except (RuntimeError, ValueError) as err:  # a mesh file that is not there: the picture goes without
            warnings.warn(f"{robot.urdf}: its visual meshes could not be read ({err}); drawn without them",
                          stacklevel=2)
            geometry = pin.GeometryModel()
        locked = [j for j in range(1, full.njoints) if full.names[j] not in robot.joint_names]
        self.model, self.geometry = pin.buildReducedModel(full, geometry, locked, _configuration(full, robot.locked))
        self._data, self._geometry_data = self.model.createData(), pin.GeometryData(self.geometry)
        self.parts, self._objects = _parts(self.geometry)

    def poses(self, q) -> list[np.ndarray]:
        """(4, 4) world pose of each of ``parts`` at q."""
        pin.forwardKinematics(self.model, self._data, self.robot.to_pinocchio(q))
        pin.updateGeometryPlacements(self.model, self._data, self.geometry, self._geometry_data)
        return [self._geometry_data.oMg[k].homogeneous for k in self._objects]


@functools.lru_cache(maxsize=None)
def visual_model(robot) -> VisualModel:
    """The robot's VisualModel, read once per Robot object."""
    return VisualModel(robot)


def _package_dirs(urdf: Path) -> list[str]:
    """Where package:// URIs resolve: example-robot-data's share folder (its meshes are
    package://example-robot-data/robots/...) and the folders above the URDF (a ROS package's layout)."""
    from .catalog import example_robot_data_dir

    dirs = [str(p) for p in Path(urdf).resolve().parents]
    try:
        dirs.insert(0, str(example_robot_data_dir().parent.parent))
    except FileNotFoundError:
        pass
    return dirs


def _parts(geometry) -> tuple[list[VisualPart], list[int]]:
    """The drawable parts of a GeometryModel and their indices in it (meshes simplified together, to
    MAX_TRIANGLES over the robot); a shape meshcat has no counterpart for (a cone, a height field) is
    left out."""
    import coal

    found, meshes = [], []
    for k, obj in enumerate(geometry.geometryObjects):
        shape, moves = obj.geometry, obj.parentJoint > 0
        if isinstance(shape, coal.BVHModelBase):
            triangles = [shape.tri_indices(i) for i in range(shape.num_tris)]
            vertices = np.array(shape.vertices())
            faces = np.array([(t[0], t[1], t[2]) for t in triangles], dtype=np.int64).reshape(-1, 3)
            meshes.append(len(found))
            found.append((k, VisualPart(obj.name, "mesh", vertices=vertices, faces=faces, moves=moves)))
        elif isinstance(shape, coal.Box):
            found.append((k, VisualPart(obj.name, "box", tuple(2.0 * np.asarray(shape.halfSide)), moves=moves)))
        elif isinstance(shape, coal.Sphere):
            found.append((k, VisualPart(obj.name, "sphere", (float(shape.radius),), moves=moves)))
        elif isinstance(shape, coal.Cylinder):
            found.append((k, VisualPart(obj.name, "cylinder", (float(shape.radius), 2.0 * float(shape.halfLength)),
                                        moves=moves)))
    cell = FIRST_CELL
    while True:
        simplified = {n: _clustered(found[n][1].vertices, found[n][1].faces, cell) for n in meshes}
        if sum(len(f) for _, f in simplified.values()) <= MAX_TRIANGLES:
            break
        cell *= 2.0
    for n, (vertices, faces) in simplified.items():
        k, part = found[n]
        found[n] = (k, VisualPart(part.name, "mesh", vertices=vertices, faces=faces, moves=part.moves))
    return [part for _, part in found], [k for k, _ in found]


def _clustered(vertices, faces, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """The mesh with its vertices merged on a grid of ``cell`` (m): each cell's vertices become their
    mean, triangles with two corners in one cell are dropped, and so are repeats of a triangle."""
    keys = np.floor(vertices / cell).astype(np.int64)
    _, cluster, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    cluster = cluster.ravel()
    means = np.zeros((len(counts), 3))
    np.add.at(means, cluster, vertices)
    means /= counts[:, None]
    f = cluster[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)  # one of each, its winding kept
    f = f[np.sort(first)]
    used, f = np.unique(f, return_inverse=True)  # drop the vertices no triangle uses
    return means[used], f.reshape(-1, 3)
