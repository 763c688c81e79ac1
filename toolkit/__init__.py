"""CasADi trajectory-optimisation toolkit for redundant manipulators."""

from .problem import Box, Capsule, LinkSphere, Plane, Problem, Sphere, terms
from .result import Result
from .robot import Robot
from .solve import solve

__all__ = ["Box", "Capsule", "LinkSphere", "Plane", "Problem", "Result", "Robot", "Sphere", "solve", "terms"]
__version__ = "0.1.0"
