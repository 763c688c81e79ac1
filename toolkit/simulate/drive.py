"""What the simulated drives can follow: a plan's velocity limits from the arm's dynamics.

The planners' model is kinematic (x+ = x + dt u, |u| <= the velocity limit): a plan may step a
joint's velocity from rest to its limit, or reverse it, within one stage. The executed arm
(:func:`toolkit.simulate.execute`) accelerates a joint at most at

    a_j = (effort_j - max_q |g_j(q)|) / max_q M_jj(q)

in its worst configuration (the effort limit less the largest gravity torque, over the largest
inertia about the joint; seeded samples of the joint ranges, continuous joints over one turn), and
an acceleration a_j of joint j needs the torque M_ij a_j at every joint i, which drive i must give
to hold its own motion: a_j = min_i (effort_i - max |g_i|) / max |M_ij|. A plan that changes a
velocity faster saturates a drive, and the executed joints fall behind the plan (in the shelf
experiment: a reversal of Fetch's upper arm roll within two stages asked 96 N m of the shoulder pan,
whose drive gives 33.8 N m, and the pan was dragged 0.08 rad off the plan).
:func:`drive_velocity_limit` gives the velocity limits at which a step from rest to the limit is
followed within ``reach_time``: min(URDF limit, a_j reach_time). Fetch, 0.05 s: shoulder pan 0.31,
shoulder lift 0.94, upper arm roll 1.04, elbow flex 0.86 rad/s (URDF 1.26, 1.45, 1.57, 1.52); the
wrist joints keep their URDF limits.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..checks import positive

__all__ = ["drive_acceleration", "drive_velocity_limit"]


def drive_acceleration(robot, samples: int = 2000, seed: int = 0) -> np.ndarray:
    """a_j = min_i (effort_i - max |g_i|) / max |M_ij| over ``samples`` seeded configurations (rad/s^2
    or m/s^2): the largest acceleration of joint j alone whose torque every drive i it couples into
    can give (i = j: its own drive; Fetch's upper arm roll and elbow flex are bounded by the shoulder
    pan's 33.8 N m, not by their own drives). Drives without an effort limit do not bound it (inf if
    none does); 0 where gravity alone can take a drive's whole effort."""
    if not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f"samples must be a positive integer, got {samples!r}")
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    up = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    data = robot.model.createData()
    inertia, gravity = np.zeros((robot.nq, robot.nq)), np.zeros(robot.nq)
    for q in rng.uniform(lo, up, (samples, robot.nq)):
        qp = robot.to_pinocchio(q)
        M = pin.crba(robot.model, data, qp)
        inertia = np.maximum(inertia, np.abs(np.triu(M) + np.triu(M, 1).T))  # crba fills the upper triangle
        gravity = np.maximum(gravity, np.abs(pin.computeGeneralizedGravity(robot.model, data, qp)))
    effort = np.asarray(robot.effort_limit, dtype=float)
    limited = np.isfinite(effort) & (effort > 0)
    torque = np.where(limited, np.maximum(np.where(limited, effort, 0.0) - gravity, 0.0), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = np.where(inertia > 0, torque[:, None] / inertia, np.inf)  # bound[i, j]: drive i on joint j
    return bound.min(axis=0)


def drive_velocity_limit(robot, reach_time: float = 0.1, samples: int = 2000, seed: int = 0) -> np.ndarray:
    """Per joint, min(URDF velocity limit, a_j reach_time) (:func:`drive_acceleration`): the limits at
    which the drives follow a plan's velocity step within ``reach_time`` s (module docstring).
    For ``Problem(velocity_limits=...)``; a joint that cannot move against gravity keeps 1e-3 of its
    URDF limit rather than 0."""
    reach_time = positive(reach_time, "reach_time")
    vmax = np.asarray(robot.velocity_limit, dtype=float)
    return np.maximum(np.minimum(vmax, drive_acceleration(robot, samples, seed) * reach_time), 1e-3 * vmax)
