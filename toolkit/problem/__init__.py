"""The problem, stated once: cost terms, dynamics, constraints and obstacles as named CasADi Functions."""

from . import terms
from .geometry import LinkSphere, default_link_spheres
from .problem import Problem, Weights
from .shapes import Box, Capsule, Plane, Shape, Sphere

__all__ = ["Box", "Capsule", "LinkSphere", "Plane", "Problem", "Shape", "Sphere", "Weights", "default_link_spheres",
           "terms"]
