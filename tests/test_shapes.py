"""Obstacle shapes: signed distances against closed forms, and the smoothness the planner needs.

The rows are linearised (their Jacobians enter the projection), so each distance must have a
continuous gradient outside its shape: checked against central differences (1e-6) in the face, edge
and corner regions of a box, and across the boundaries between those regions.
"""

import math

import casadi as ca
import numpy as np
import pytest

from toolkit import Box, Capsule, Plane, Sphere
from toolkit.problem.shapes import shape


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def functions(obstacle):
    p, d = ca.SX.sym("p", 3), ca.SX.sym("d", obstacle.size)
    dist = obstacle.distance(p, d)
    f = ca.Function("f", [p, d], [dist, ca.gradient(dist, p)])
    return lambda q: tuple(np.array(v).ravel() for v in f(q, obstacle.data()))


def central(f, q, h=1e-6):
    return np.array([(f(q + h * e)[0] - f(q - h * e)[0]) / (2 * h) for e in np.eye(3)]).ravel()


R_BOX = rotation([1, 2, 3], 0.7)
BOX = Box(center=[0.5, -0.2, 0.3], size=[0.4, 0.2, 0.6], rotation=R_BOX)
H = np.array([0.2, 0.1, 0.3])


def box_point(local):
    return BOX.center + R_BOX @ np.asarray(local, float)


def test_distances_match_closed_forms():
    s = Sphere(center=[1, 2, 3], radius=0.5)
    assert s.signed_distance([1, 2, 4]) == pytest.approx(0.5, abs=1e-15)
    plane = Plane(normal=[0, 0, 2], offset=1.0)  # z >= 0.5
    assert plane.signed_distance([3, -1, 0.75]) == pytest.approx(0.25, abs=1e-15)
    assert plane.signed_distance([0, 0, 0.25]) == pytest.approx(-0.25, abs=1e-15)
    cap = Capsule(a=[0, 0, 0], b=[1, 0, 0], radius=0.1)
    assert cap.signed_distance([0.5, 0.3, 0]) == pytest.approx(0.2, abs=1e-15)   # beside the segment
    assert cap.signed_distance([1.3, 0, 0.4]) == pytest.approx(0.4, abs=1e-15)   # beyond the end b
    assert cap.signed_distance([-0.3, 0.4, 0]) == pytest.approx(0.4, abs=1e-15)  # beyond a
    assert cap.signed_distance([0.5, 0.05, 0]) == pytest.approx(-0.05, abs=1e-15)
    # the box: a face, an edge, a corner (exact distances up to BOX_EPS), inside (depth below a face)
    assert BOX.signed_distance(box_point([0.3, 0.0, 0.1])) == pytest.approx(0.1, abs=1e-8)
    assert BOX.signed_distance(box_point([0.3, 0.2, 0.0])) == pytest.approx(math.hypot(0.1, 0.1), abs=1e-8)
    assert BOX.signed_distance(box_point([0.3, 0.2, 0.5])) == pytest.approx(math.sqrt(0.06), abs=1e-8)
    assert BOX.signed_distance(box_point([0.15, 0.0, 0.0])) == pytest.approx(-0.05, abs=1e-12)


@pytest.mark.parametrize("local", [
    [0.35, 0.02, -0.1],    # face region (+x)
    [0.0, -0.25, 0.05],    # face region (-y)
    [0.3, 0.2, 0.1],       # edge region (+x, +y)
    [-0.25, 0.0, -0.45],   # edge region (-x, -z)
    [0.3, -0.15, 0.4],     # corner region
    [-0.21, 0.11, 0.31],   # near a corner, 1 cm out
])
def test_box_gradient_matches_central_differences(local):
    f = functions(BOX)
    q = box_point(local)
    value, grad = f(q)
    assert value > 0
    np.testing.assert_allclose(grad, central(f, q), atol=1e-6)
    assert np.linalg.norm(grad) == pytest.approx(1.0, abs=1e-6)  # a distance: unit gradient outside


@pytest.mark.parametrize("local, axis", [
    ([0.3, 0.1, 0.0], 1),     # face (+x) to edge (+x, +y): crossing e_y = 0
    ([0.3, 0.15, 0.3], 2),    # edge to corner: crossing e_z = 0
    ([0.0, 0.2, 0.3], 0),     # face (+y) ... the x = 0 plane (|l| kinks there, outside the active terms)
])
def test_box_gradient_is_continuous_across_regions(local, axis):
    f = functions(BOX)
    for step in (1e-3, 1e-5, 1e-7):
        a, b = np.array(local, float), np.array(local, float)
        a[axis] -= step
        b[axis] += step
        jump = np.linalg.norm(f(box_point(a))[1] - f(box_point(b))[1])
        assert jump <= 20 * step, (step, jump)  # shrinks with the step: no jump at the boundary


def test_capsule_gradient_is_continuous_at_the_caps():
    cap = Capsule(a=[0, 0, 0], b=[0.5, 0.1, 0], radius=0.05)
    f = functions(cap)
    ab = np.array([0.5, 0.1, 0]) / np.linalg.norm([0.5, 0.1, 0])
    normal = np.array([-ab[1], ab[0], 0])
    for end in (np.zeros(3), np.array([0.5, 0.1, 0])):
        for step in (1e-4, 1e-6):
            inside = end + 0.2 * normal - step * ab * (1 if end.any() else -1)
            outside = end + 0.2 * normal + step * ab * (1 if end.any() else -1)
            assert np.linalg.norm(f(inside)[1] - f(outside)[1]) <= 20 * step
    q = np.array([0.2, 0.3, -0.1])
    np.testing.assert_allclose(f(q)[1], central(f, q), atol=1e-6)


def test_bad_shapes_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="Box size"):
        Box(center=[0, 0, 0], size=[0.1, -0.2, 0.3])
    with pytest.raises(ValueError, match="Box rotation must be a rotation"):
        Box(center=[0, 0, 0], size=[0.1, 0.2, 0.3], rotation=np.diag([1, 1, -1]))
    with pytest.raises(ValueError, match="Plane normal"):
        Plane(normal=[0, 0, 0], offset=1)
    with pytest.raises(ValueError, match="Plane offset"):
        Plane(normal=[0, 0, 1], offset=math.nan)
    with pytest.raises(ValueError, match="Capsule a and b must differ"):
        Capsule(a=[1, 1, 1], b=[1, 1, 1], radius=0.1)
    with pytest.raises(ValueError, match="Sphere radius"):
        Sphere(center=[0, 0, 0], radius=0)
    with pytest.raises(ValueError, match="unknown obstacle kind 'cone'"):
        shape({"kind": "cone", "center": [0, 0, 0]})
    assert shape({"center": [0, 0, 1], "radius": 0.2}) == Sphere([0, 0, 1], 0.2)  # the earlier dict form
    assert shape({"kind": "plane", "normal": [0, 0, 1], "offset": 0.4}) == Plane([0, 0, 1], 0.4)
