"""Simulated execution of plans on the arm's forward dynamics (Pinocchio ABA at 1 ms).

- :func:`execute` -- track a plan (xs, us at dt_plan) with a low-level controller on the true dynamics
  plus unmodelled damping and Coulomb friction; returns an :class:`Execution` with the executed
  trajectory and its metrics.
- :class:`TrackingController` -- the paper's law gamma Lambda(e) + g(q) plus a PD (ours), default gains.
- :class:`Friction` -- the plant's unmodelled dissipation (URDF damping, 2 % Coulomb by default).
- :func:`drive_velocity_limit` -- velocity limits a plan may use so that the drives can follow its
  velocity steps (:mod:`.drive`).
"""

from .drive import drive_acceleration, drive_velocity_limit
from .execute import Execution, Friction, TrackingController, execute

__all__ = ["Execution", "Friction", "TrackingController", "drive_acceleration", "drive_velocity_limit", "execute"]
