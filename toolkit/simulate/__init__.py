"""Simulated execution of plans on the arm's forward dynamics (Pinocchio ABA).

- :func:`execute` -- track a kinematic plan (xs, us at dt_plan) with a low-level controller on the true
  dynamics plus unmodelled damping and Coulomb friction; returns an :class:`Execution` with the executed
  trajectory and its metrics.
- :func:`execute_policy` -- a torque- or acceleration-level plan executed with the planner's own
  feedback gains, u_i = ū_i + K_i (x_i - x̄_i); returns a :class:`PolicyExecution`.
- :class:`TrackingController` -- the paper's law gamma Lambda(e) + g(q) plus a PD (ours), default gains.
- :class:`Friction` -- the plant's unmodelled dissipation (URDF damping, 2 % Coulomb by default).
- :func:`drive_velocity_limit` -- velocity limits a plan may use so that the drives can follow its
  velocity steps (:mod:`.drive`).
"""

from .drive import drive_acceleration, drive_velocity_limit
from .execute import Execution, Friction, TrackingController, execute
from .policy import PolicyExecution, execute_policy

__all__ = ["Execution", "Friction", "PolicyExecution", "TrackingController", "drive_acceleration",
           "drive_velocity_limit", "execute", "execute_policy"]
