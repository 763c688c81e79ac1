"""CasADi trajectory-optimisation toolkit for redundant manipulators."""

from .animate import animate  # the function (the module stays importable as toolkit.animate's home)
from .problem import Box, Capsule, LinkSphere, Plane, Problem, Sphere, terms
from .result import Result
from .robot import Robot
from .solve import solve
from .validate import validate  # the function (the module stays importable as toolkit.validate's home)

__all__ = ["animate", "Box", "Capsule", "LinkSphere", "Plane", "Problem", "Result", "Robot", "Sphere", "solve", "terms",
           "validate"]
__version__ = "0.1.0"
