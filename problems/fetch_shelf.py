"""Fetch reaches into the upper compartment of the shelf of the experiments' scene (toolkit.scene):
a table top and a shelf of four boards in front of the robot, the paper's "restrictive environment".

The goal is 8 cm inside the compartment's open front, between its side walls and above the middle
board; the cost is the paper's. `toolkit solve fetch_shelf --out out/ && toolkit animate out/ --out
shelf.html` shows the plan among the boards.
"""

from toolkit import scene

GOAL = (0.88, -0.42, 0.93)  # m, base_link: inside the upper compartment


def make_problem(goal=GOAL, T=5.0, dt=0.01, **overrides):
    return scene.make_problem(goal, dt, "shelf", T=T, **overrides)
