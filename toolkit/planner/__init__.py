"""The paper's planner, NumPy reference implementation (the generated C backend mirrors it).

Submodules (import them explicitly; this package imports nothing heavy):

- :mod:`toolkit.planner.methods` -- the methods by name (optimal-adapt, optimal-lqr, adapt) and their
  initial paths; the methods over both backends are :func:`toolkit.methods.plan`.
- :mod:`toolkit.planner.coarse` -- the coarse start: solve on a coarser grid first (our addition).
- :mod:`toolkit.planner.ik` -- damped least-squares IK for the joint goal (design §2.3).
- :mod:`toolkit.planner.adapt` -- the adaptive initial path (design §2.1-2.2).
- :mod:`toolkit.planner.lqr` -- velocity-LQR baseline: closed-form gain and rollout (design §6).
- :mod:`toolkit.planner.ilqr` -- the projected constrained iLQR loop (design §3.10).
- :mod:`toolkit.planner.linearize` -- Gauss-Newton local model from the problem's Functions (§3.1).
- :mod:`toolkit.planner.active_set` -- potential-field targets and the active-set rule (§4).
- :mod:`toolkit.planner.lq` -- the projected (nullspace) equality-constrained LQ solve (§3.1-3.7).
- :mod:`toolkit.planner.projection` -- per-stage constraint projection (§3.3-3.4): particular
  solution Theta, feedback Gamma, orthonormal nullspace basis Z, residual eps.
"""
