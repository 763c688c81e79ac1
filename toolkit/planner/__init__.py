"""Constrained iLQR planner: NumPy reference implementation.

Submodules (import them explicitly; this package imports nothing heavy):

- :mod:`toolkit.planner.projection` -- per-stage constraint projection (design §3.3-3.4):
  particular solution Theta, feedback Gamma, orthonormal nullspace basis Z, residual eps.
- :mod:`toolkit.planner.lq` -- the projected (nullspace) equality-constrained LQ solve, i.e. the
  inner linear-quadratic step of the constrained iLQR (design §3.1-3.7).
- :mod:`toolkit.planner.lqr` -- velocity-LQR baseline: closed-form gain and rollout (design §6).
"""
