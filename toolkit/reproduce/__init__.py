"""Reproduction of the paper's experiments: goals, five methods, simulated execution, table, figures."""

from .experiments import METHODS, make_goals, run_trial, summarise
from .run import reproduce

__all__ = ["METHODS", "make_goals", "reproduce", "run_trial", "summarise"]
