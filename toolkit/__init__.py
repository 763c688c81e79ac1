"""CasADi trajectory-optimisation toolkit for redundant manipulators."""

from .robot import Robot

__all__ = ["Robot"]
__version__ = "0.1.0"
