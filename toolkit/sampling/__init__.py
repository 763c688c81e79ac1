"""Sampling-based baselines (the paper's RRT and EST, from OMPL), time-parametrised for comparison.

- :mod:`toolkit.sampling.ompl_planner` -- :func:`plan_sampling`: OMPL's RRT / EST in joint space,
  ``PathSimplifier`` shortcutting, velocity-limited time parametrisation at the problem's ``dt``.

OMPL is imported lazily: importing this package works without it; planning raises
:class:`OMPLUnavailableError` when it is missing.
"""

from .ompl_planner import (PLANNERS, OMPLUnavailableError, SamplingPlan, available_planners, ompl_version,
                           plan_sampling, time_parametrize)

__all__ = ["PLANNERS", "OMPLUnavailableError", "SamplingPlan", "available_planners", "ompl_version",
           "plan_sampling", "time_parametrize"]
