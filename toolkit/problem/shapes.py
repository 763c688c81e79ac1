"""Obstacle shapes, each kept away from the robot's link spheres by a signed distance.

An obstacle row keeps one link sphere (centre p(q), radius r_s) away from one obstacle:

    rho(q) = d(p(q)) - r_s        (rho >= 0 is safe)

with d the signed distance from a point to the shape (negative inside). One row per (link sphere,
obstacle) pair, no min over pairs: a min is not smooth and would hide rank information
(docs/method.md, 'Projection'). Every shape's numbers (centre, size, pose) are runtime data, ``data()``, read by the compiled
solvers as an input: one compiled solver serves every placement of the same kinds of shapes.

Smoothness. The planner linearises the rows (their Jacobians enter the projection and the elastic
QP; their curvature enters nowhere), so a row needs a continuous gradient where it can be active,
that is outside the shape (rho = 0 at d = r_s > 0). The Euclidean distance to a convex set is C^1
outside it (the nearest-point map is continuous), and so are the formulas below, evaluated exactly:

- Sphere: d = |p - c| - r.
- Plane (free side n.p >= offset): d = n.p - offset, affine.
- Capsule (segment a-b, radius r): d = |p - a - t (b - a)| - r with t the projection clamped to
  [0, 1]; the clamp switches where the gradient is continuous (at the end caps' equators).
- Box (centre c, half sizes h, rotation R; local point l = R^T (p - c), e = |l| - h):
  d = sqrt(sum max(e, 0)^2 + eps^2) - eps + min(max(e), 0). Outside, this is the exact distance up
  to eps (1e-9 m, which keeps the square root's derivative finite on the box's surface) and its
  gradient is continuous across the face, edge and corner regions: near a face it is that face's
  normal, and it turns continuously into the edge's and the corner's radial direction (tests check
  it at faces, edges and corners against central differences). Its second derivative jumps
  between those regions, which a Gauss-Newton model of the rows does not read. Inside (a violated
  row) it is the depth below the nearest face, whose normal restores the row.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from .. import checks
from ..checks import array, positive

BOX_EPS = 1e-9
"""m: the box distance's smoothing of the square root on the surface (see the module docstring)."""

CAPSULE_LENGTH_MIN = 1e-9
"""m: a capsule's ends a and b at least this far apart (closer, its axis has no direction)."""


class Shape:
    """An obstacle: ``kind``, its runtime numbers ``data()`` (``size`` of them) and the signed
    distance ``distance(p, d)`` of a point p to it, d the CasADi symbols of its data."""

    kind = ""
    size = 0

    def data(self) -> np.ndarray:
        raise NotImplementedError

    @staticmethod
    def distance(p, d):
        raise NotImplementedError

    def clearance(self, p, d, radius):
        """The row of a link sphere (centre p, ``radius``): distance(p, d) - radius."""
        return self.distance(p, d) - radius

    def describe(self) -> dict:
        raise NotImplementedError

    def signed_distance(self, point) -> float:
        """The signed distance of a numeric point (m), from the same expression the solvers read."""
        p, d = ca.SX.sym("p", 3), ca.SX.sym("d", self.size)
        return float(ca.Function("d", [p, d], [self.distance(p, d)])(array(point, (3,), "point"), self.data()))

    def __eq__(self, other):
        return type(self) is type(other) and np.array_equal(self.data(), other.data())

    def __hash__(self):
        return hash((self.kind, self.data().tobytes()))

    def __repr__(self):
        fields = ", ".join(f"{k}={v!r}" for k, v in self.describe().items() if k != "kind")
        return f"{type(self).__name__}({fields})"


class Sphere(Shape):
    """A sphere: ``center`` (3, world, m), ``radius`` (m, > 0)."""

    kind, size = "sphere", 4

    def __init__(self, center, radius):
        self.center = array(center, (3,), "Sphere center")
        self.radius = positive(radius, "Sphere radius")

    def data(self):
        return np.r_[self.center, self.radius]

    @staticmethod
    def distance(p, d):
        return ca.sqrt(ca.sumsqr(p - d[:3])) - d[3]

    def clearance(self, p, d, radius):
        return ca.sqrt(ca.sumsqr(p - d[:3])) - radius - d[3]  # the order of the sphere-only releases

    def describe(self):
        return {"kind": self.kind, "center": self.center.tolist(), "radius": self.radius}


class Plane(Shape):
    """A half-space boundary, a table top: free space is normal . p >= offset (``normal`` need not be
    a unit vector: it is normalised, and ``offset`` with it)."""

    kind, size = "plane", 4

    def __init__(self, normal, offset):
        normal = array(normal, (3,), "Plane normal")
        length = float(np.linalg.norm(normal))
        if length < 1e-12:
            raise ValueError(f"Plane normal must be a non-zero vector, got {normal.tolist()}")
        offset = float(offset)
        if not math.isfinite(offset):
            raise ValueError(f"Plane offset must be a finite number, got {offset}")
        self.normal, self.offset = normal / length, offset / length

    def data(self):
        return np.r_[self.normal, self.offset]

    @staticmethod
    def distance(p, d):
        return ca.dot(d[:3], p) - d[3]

    def describe(self):
        return {"kind": self.kind, "normal": self.normal.tolist(), "offset": self.offset}


class Capsule(Shape):
    """The points within ``radius`` of the segment from ``a`` to ``b`` (world, m; a != b)."""

    kind, size = "capsule", 7

    def __init__(self, a, b, radius):
        self.a, self.b = array(a, (3,), "Capsule a"), array(b, (3,), "Capsule b")
        if np.linalg.norm(self.b - self.a) < CAPSULE_LENGTH_MIN:
            raise ValueError(f"Capsule a and b must differ (a sphere is a Sphere), got {self.a.tolist()} twice")
        self.radius = positive(radius, "Capsule radius")

    def data(self):
        return np.r_[self.a, self.b, self.radius]

    @staticmethod
    def distance(p, d):
        a, b, r = d[:3], d[3:6], d[6]
        ab = b - a
        t = ca.fmin(ca.fmax(ca.dot(p - a, ab) / ca.sumsqr(ab), 0), 1)
        return ca.sqrt(ca.sumsqr(p - a - t * ab)) - r

    def describe(self):
        return {"kind": self.kind, "a": self.a.tolist(), "b": self.b.tolist(), "radius": self.radius}


class Box(Shape):
    """An oriented box: ``center`` (3, world, m), ``size`` (3 full edge lengths, m, > 0) along the
    columns of ``rotation`` (3x3 rotation matrix, box to world; default identity)."""

    kind, size = "box", 15

    def __init__(self, center, size, rotation=None):
        self.center = array(center, (3,), "Box center")
        self.edges = array(size, (3,), "Box size")
        if np.any(self.edges <= 0):
            raise ValueError(f"Box size must be three positive edge lengths, got {self.edges.tolist()}")
        self.rotation = np.eye(3) if rotation is None else checks.rotation(rotation, "Box rotation")

    def data(self):
        return np.r_[self.center, 0.5 * self.edges, self.rotation.ravel()]  # rotation row-major

    @staticmethod
    def distance(p, d):
        c, h, R = d[:3], d[3:6], ca.reshape(d[6:15], 3, 3).T  # reshape is column-major: transpose
        e = ca.fabs(R.T @ (p - c)) - h
        outside = ca.sqrt(ca.sumsqr(ca.fmax(e, 0)) + BOX_EPS ** 2) - BOX_EPS
        inside = ca.fmin(ca.fmax(ca.fmax(e[0], e[1]), e[2]), 0)
        return outside + inside

    def describe(self):
        return {"kind": self.kind, "center": self.center.tolist(), "size": self.edges.tolist(),
                "rotation": self.rotation.tolist()}


SHAPES = {cls.kind: cls for cls in (Sphere, Plane, Capsule, Box)}


def shape(value) -> Shape:
    """A Shape, or one stated as a dict: {"kind": "box", "center": ..., "size": ...}; a dict without
    "kind" with "center" and "radius" is a sphere (the earlier form)."""
    if isinstance(value, Shape):
        return value
    if isinstance(value, dict):
        fields = dict(value)
        kind = fields.pop("kind", "sphere")
        if kind not in SHAPES:
            raise ValueError(f"unknown obstacle kind {kind!r}; kinds are: {', '.join(SHAPES)}")
        try:
            return SHAPES[kind](**fields)
        except TypeError as err:
            raise ValueError(f"obstacle {value!r}: {err}") from None
    raise ValueError(f"an obstacle must be a Sphere, Box, Plane or Capsule (or a dict stating one), got {value!r}")
