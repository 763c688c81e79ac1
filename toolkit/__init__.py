"""CasADi trajectory-optimisation toolkit for redundant manipulators."""

from .problem import LinkSphere, Problem, Sphere
from .result import Result
from .robot import Robot
from .solve import solve

__all__ = ["LinkSphere", "Problem", "Result", "Robot", "Sphere", "solve"]
__version__ = "0.1.0"
