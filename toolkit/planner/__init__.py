"""The paper's planner, NumPy reference implementation (the generated C backend mirrors it).

Submodules (import them explicitly; this package imports nothing heavy):

- :mod:`toolkit.planner.methods` -- the methods by name (optimal-adapt, optimal-lqr, adapt) and their
  initial paths; the methods over both backends are :func:`toolkit.methods.plan`.
- :mod:`toolkit.planner.coarse` -- the coarse start: solve on a coarser grid first (our addition).
- :mod:`toolkit.planner.ik` -- damped least-squares IK for the joint goal (docs/method.md, 'The problem').
- :mod:`toolkit.planner.adapt` -- the adaptive initial path (docs/method.md, 'The initial paths').
- :mod:`toolkit.planner.lqr` -- velocity-LQR baseline: closed-form gain, rollout (method.md, 'The initial paths').
- :mod:`toolkit.planner.ilqr` -- the projected constrained iLQR loop (docs/method.md, 'One iteration').
- :mod:`toolkit.planner.linearize` -- Gauss-Newton local model from the problem's Functions ('Local model').
- :mod:`toolkit.planner.active_set` -- potential-field targets and the active-set rule ('Potential fields').
- :mod:`toolkit.planner.lq` -- the projected (nullspace) equality-constrained LQ solve ('Riccati recursion').
- :mod:`toolkit.planner.projection` -- per-stage constraint projection (docs/method.md, 'Projection'): particular
  solution Theta, feedback Gamma, orthonormal nullspace basis Z, residual eps.
"""
