"""Spheres attached to the arm's links, which obstacle rows keep out of the obstacles (:mod:`.shapes`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..checks import array, positive


@dataclass(frozen=True)
class LinkSphere:
    """A sphere fixed to a robot frame: centre at ``offset`` in that frame's coordinates."""

    frame: str
    offset: np.ndarray
    radius: float

    def __init__(self, frame: str, offset, radius):
        object.__setattr__(self, "frame", str(frame))
        object.__setattr__(self, "offset", array(offset, (3,), f"LinkSphere offset on {frame!r}"))
        object.__setattr__(self, "radius", positive(radius, f"LinkSphere radius on {frame!r}"))


# radius of the default link spheres per catalogue robot (m): the arms' link radii, rounded up
LINK_RADIUS = {"fetch": 0.06, "panda": 0.06, "xarm7": 0.06, "talos_arm": 0.06, "tiago": 0.05,
               "kinova": 0.05, "ur5": 0.06}


def default_link_spheres(robot, radius: float | None = None) -> list[LinkSphere]:
    """Spheres along the arm's segments: joint origin to the next joint origin (or the end effector).

    Spheres are spaced at most one radius apart so the chain of spheres covers the segment.
    Spheres that no planned joint can move (e.g. on the first joint's axis) are left out: their
    rows would have a zero gradient.
    """
    radius = LINK_RADIUS.get(robot.name, 0.05) if radius is None else positive(radius, "link sphere radius")
    model = robot.model
    ee = model.frames[robot.frame_id(None)]
    spheres = []
    for j in range(1, model.njoints):
        children = [c for c in range(j + 1, model.njoints) if model.parents[c] == j]
        ends = [np.array(model.jointPlacements[c].translation) for c in children]
        if ee.parentJoint == j:
            ends.append(np.array(ee.placement.translation))
        for end in ends:
            length = float(np.linalg.norm(end))
            if length < 1e-6:
                continue
            n = max(1, math.ceil(length / radius))
            for k in range(1, n + 1):
                spheres.append(LinkSphere(model.names[j], end * k / n, radius))
    return [s for s in spheres if _moves(robot, s)]


def _moves(robot, sphere: LinkSphere) -> bool:
    """True if some planned joint moves the sphere's centre (central differences at home)."""
    fk, h = robot.fk(sphere.frame), 1e-6

    def centre(q):
        p, R = fk(q)
        return np.array(p).ravel() + np.array(R) @ sphere.offset

    return any(np.linalg.norm(centre(robot.home + h * e) - centre(robot.home - h * e)) > 2e-9 * h
               for e in np.eye(robot.nq))
