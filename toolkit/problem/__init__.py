"""The problem, stated once: cost, dynamics and constraints as named CasADi Functions."""

from .geometry import LinkSphere, Sphere, default_link_spheres
from .problem import Problem, Weights

__all__ = ["LinkSphere", "Problem", "Sphere", "Weights", "default_link_spheres"]
