"""The experiments' scenes: free space (the paper's Table I setting as we reproduced it first) and a
table with a shelf in front of the Fetch robot (the paper's "restrictive environment", its Fig. 1).

All numbers are in the Fetch ``base_link`` frame (x forward, y to the robot's left, z up, m). The
shoulder pan joint sits at (0.03, 0, 0.73), the arm reaches about 1 m from the shoulder lift, and
at home the arm is folded to the robot's left (end effector at (0.40, 0.53, 0.71)).

Shelf scene (``SHELF``):

- a **table top**, a box 4 cm thick whose top is at z = 0.50 m, from x = 0.55 to 1.15 m and
  y = -0.75 to 0.75 m (a desk in front of the robot; a box rather than a plane so that the arm may
  pass beside and in front of it, as over a real desk's edge);
- a **shelf** standing on the table's right half, open towards the robot: two side walls (2 cm)
  at y = -0.17 and y = -0.67 m, a back wall at x = 1.10 m, the walls from the table top to
  z = 1.10 m, and a middle board (2 cm) at z = 0.80 m. Its two compartments (lower: z 0.50-0.79 m,
  upper: 0.81-1.10 m, open at the top) are 0.48 m wide and 0.30 m deep, from x = 0.80 m.

Goals (:func:`make_goals`) are drawn in turn from three regions: inside the lower compartment,
inside the upper one, and above the table's free left half; each is kept only if the problem's own
joint goal (:meth:`toolkit.Problem.joint_goal`, the IK with restarts clear of the obstacles)
reaches it and every link sphere clears every obstacle by ``GOAL_CLEARANCE`` (2 cm) there. The scene is
runtime data for the compiled solvers (the obstacles' numbers are an input), so one compiled solver
serves every goal.
"""

from __future__ import annotations

import warnings

import numpy as np

from .problem.shapes import Box

SCENES = ("free", "shelf")
EXAMPLE_GOAL = (0.81, -0.05, 0.80)  # the paper's example goal (its Fig. 3); clear of the shelf scene

TABLE_TOP = 0.50          # m
BOARD = 0.02              # m, thickness of the shelf's walls and board
SHELF_FRONT, SHELF_BACK = 0.80, 1.10      # x of the open front and of the back wall's inner face
SHELF_RIGHT, SHELF_LEFT = -0.67, -0.17    # y of the side walls' centres
SHELF_TOP, SHELF_MIDDLE = 1.10, 0.80      # z of the walls' top and of the middle board's centre

# m: every link sphere at least this far from every obstacle at a goal's joint goal; as far as the
# experiments' band and sampling margin (reproduce.experiments.SETTINGS), so that a goal is a valid
# state for RRT and EST and outside the optimal methods' potential-field band
GOAL_CLEARANCE = 0.02
# regions goals are drawn from (base_link, m): [[x_lo, x_hi], [y_lo, y_hi], [z_lo, z_hi]]
GOAL_REGIONS = {
    "lower compartment": np.array([[0.84, 0.98], [-0.55, -0.29], [0.58, 0.71]]),
    "upper compartment": np.array([[0.84, 0.98], [-0.55, -0.29], [0.89, 1.00]]),
    "above the table": np.array([[0.60, 0.95], [-0.05, 0.45], [0.62, 0.95]]),
}
# free space: goals "in front of the robot", drawn as FK of random configurations
FREE_GOAL_BOX = np.array([[0.55, 0.95], [-0.45, 0.45], [0.55, 1.05]])


def _box(lo, hi) -> Box:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return Box(center=0.5 * (lo + hi), size=hi - lo)


def shelf_obstacles() -> list[Box]:
    """The table top and the shelf's four boards, as axis-aligned boxes (see the module docstring)."""
    half = 0.5 * BOARD
    depth = (SHELF_FRONT, SHELF_BACK)
    return [
        _box([0.55, -0.75, TABLE_TOP - 0.04], [1.15, 0.75, TABLE_TOP]),                       # table top
        _box([depth[0], SHELF_RIGHT - half, TABLE_TOP], [depth[1], SHELF_RIGHT + half, SHELF_TOP]),  # right wall
        _box([depth[0], SHELF_LEFT - half, TABLE_TOP], [depth[1], SHELF_LEFT + half, SHELF_TOP]),    # left wall
        _box([depth[0], SHELF_RIGHT - half, SHELF_MIDDLE - half],
             [depth[1], SHELF_LEFT + half, SHELF_MIDDLE + half]),                              # middle board
        _box([SHELF_BACK, SHELF_RIGHT - half, TABLE_TOP], [SHELF_BACK + BOARD, SHELF_LEFT + half, SHELF_TOP]),  # back
    ]


OBSTACLE_NAMES = {"shelf": ["table top", "right wall", "left wall", "middle board", "back wall"], "free": []}


def obstacles(scene: str) -> list:
    """The obstacles of ``scene`` ("free": none, "shelf": :func:`shelf_obstacles`)."""
    check(scene)
    return shelf_obstacles() if scene == "shelf" else []


def check(scene: str) -> str:
    if scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r}; scenes are: {', '.join(SCENES)}")
    return scene


def make_problem(goal, dt: float, scene: str = "free", T: float = 5.0, **kwargs):
    """The paper's reaching problem for the Fetch arm toward ``goal`` in ``scene``."""
    from .problem import Problem
    from .robot import Robot

    return Problem(Robot.load("fetch"), goal=goal, T=T, dt=dt, obstacles=obstacles(scene), **kwargs)


def goal_is_clear(goal, scene: str, dt: float = 0.01) -> tuple[bool, np.ndarray | None]:
    """(usable, joint goal): the problem's joint goal reaches ``goal`` (1e-6 m) with every link
    sphere at least GOAL_CLEARANCE from every obstacle (the obstacle rows of the problem)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # an unreachable draw warns; it is simply not kept
        try:
            problem = make_problem(goal, dt, scene)
            q, info = problem.joint_goal()
        except ValueError:  # out of reach of the model's limits
            return False, None
    if not (info["reached"] and info["clear"]):
        return False, None
    rows = np.array(problem.constraint_kinds) == "obstacle"
    if rows.any() and np.min(problem.clearances(q)[rows]) < GOAL_CLEARANCE:
        return False, None
    return True, q


def make_goals(n: int, seed: int, scene: str = "free", robot=None) -> np.ndarray:
    """n seeded goals of ``scene``, the paper's example goal first.

    free: FK of seeded random configurations inside the limits, kept when inside FREE_GOAL_BOX and
    reached by the IK from home (so every method is asked something possible).
    shelf: uniform draws in the GOAL_REGIONS in turn (lower compartment, upper, table), kept when
    :func:`goal_is_clear`.
    """
    from .planner.ik import solve_ik
    from .robot import Robot

    check(scene)
    if n < 1:
        raise ValueError(f"goals must be >= 1, got {n}")
    robot = robot or Robot.load("fetch")
    rng = np.random.default_rng(seed)
    goals = [np.array(EXAMPLE_GOAL)]
    if scene == "free":
        fk = robot.fk()
        lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
        up = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
        while len(goals) < n:
            p = np.array(fk(rng.uniform(lo, up))[0]).ravel()
            if np.all((FREE_GOAL_BOX[:, 0] <= p) & (p <= FREE_GOAL_BOX[:, 1])) and \
                    solve_ik(robot, p, robot.home, strict=False).converged:
                goals.append(p)
        return np.array(goals[:n])
    regions = list(GOAL_REGIONS.values())
    while len(goals) < n:
        box = regions[(len(goals) - 1) % len(regions)]
        p = rng.uniform(box[:, 0], box[:, 1])
        if goal_is_clear(p, scene)[0]:
            goals.append(p)
    return np.array(goals[:n])


def region_of(goal) -> str:
    """The name of the GOAL_REGIONS box holding ``goal`` ("other" for none, e.g. the example goal)."""
    for name, box in GOAL_REGIONS.items():
        if np.all((box[:, 0] <= goal) & (goal <= box[:, 1])):
            return name
    return "other"
