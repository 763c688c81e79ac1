"""The projected constrained iLQR (design §3.10), NumPy reference implementation.

One iteration:

1. linearise the problem along the nominal (x̄, ū) (Gauss-Newton, :mod:`.linearize`);
2. choose the active clearance rows and their targets (:mod:`.active_set`);
3. solve the equality-constrained LQ by projection + Riccati (:mod:`.lq`), re-solving while the
   primal-dual active-set rule changes the rows (add predicted crossings, release rows whose
   multiplier pulls, design §3.7);
4. line search on the merit (design §3.8) with the nonlinear rollout
   u_i = ū_i + α k_i + K_i (x_i - x̄_i), clipped at the velocity limits;
5. stop when the merit no longer changes, the hard rows hold and the active set is settled (§3.9).

A failed line search or a singular step ends with a status and the best iterate; the
solver never returns NaN.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import active_set
from .. import checks
from .linearize import Linearizer
from .lq import LQProblem, solve_lq_regularised
from ..result import CONVERGED, INFEASIBLE_START, LINE_SEARCH_FAILED, MAX_ITERATIONS, Result


@dataclass
class ILQROptions:
    """Solver settings; defaults follow the design reference."""

    constraint_mode: str = "pin"     # "pin" (mode B) or "field" (mode F, the paper's literal reading)
    max_iter: int = 50
    tol: float = 1e-6                # relative merit change |dPhi| <= tol (1 + |Phi|)   (§3.9 a)
    tol_joint: float = 1e-6          # hard violation allowed on joint rows, rad           (§3.9 b)
    tol_obstacle: float = 1e-4       # ... on obstacle rows, m
    rho_b: float = 0.0               # pin margin (mode B)
    rho_0_joint: float = 0.02        # potential-field band, rad (mode F target, look-ahead)
    rho_0_obstacle: float = 0.05     # ... m
    w_h: float = 1e3                 # merit weight of hard violations
    w_c: float = 1e3                 # merit weight of the active rows' distance to their target
    w_U: float = 1e-6                # merit weight of Khatib's potential (mode F), eta = 1
    mu0: float = 1e-6                # regularisation schedule (§3.6)
    mu_min: float = 1e-8
    mu_max: float = 1e6
    max_inner: int = 40              # active-set re-solves per iteration
    tau_mu: float = 1e-9             # release threshold on multipliers
    tau_rank: float = 5e-2           # relative singular-value cut of the row projection (§3.3): rows
                                     # within ~3 deg of dependence are merged (least squares)
    alpha_min: float = 2.0 ** -10
    c1: float = 1e-4                 # Armijo constant
    max_mu_increases: int = 5        # per failed line search
    clip_velocity: bool = True

    def __post_init__(self):
        if self.constraint_mode not in active_set.MODES:
            raise ValueError(f"constraint_mode must be one of {', '.join(active_set.MODES)}, "
                             f"got {self.constraint_mode!r}")
        for name, lowest in (("max_iter", 0), ("max_inner", 1), ("max_mu_increases", 0)):
            value = getattr(self, name)
            if not checks.is_integer(value):
                raise ValueError(f"{name} must be an integer, got {value!r}")
            if value < lowest:
                raise ValueError(f"{name} must be >= {lowest}, got {value}")
        for name, kind in self.__annotations__.items():
            if kind == "float":
                value = getattr(self, name)
                if not checks.is_number(value):
                    raise ValueError(f"{name} must be a finite number, got {value!r}")

    @classmethod
    def from_options(cls, options: dict, what: str = "the planner") -> "ILQROptions":
        """Settings from keyword options; an unknown name is a TypeError listing the known ones."""
        unknown = set(options) - set(cls.__dataclass_fields__)
        if unknown:
            raise TypeError(f"unknown option(s) for {what}: {', '.join(sorted(unknown))}; "
                            f"options are: {', '.join(cls.__dataclass_fields__)}")
        return cls(**options)


@dataclass
class _Timer:
    totals: dict = field(default_factory=lambda: {"linearize": 0.0, "project": 0.0, "backward": 0.0,
                                                  "forward": 0.0})

    def add(self, key: str, t0: float) -> float:
        now = time.perf_counter()
        self.totals[key] += now - t0
        return now


class ProjectedILQR:
    """The solver for one problem (the linearisation Functions are built once)."""

    def __init__(self, problem, options: ILQROptions | None = None):
        self.problem = problem
        self.options = options or ILQROptions()
        self.linearize = Linearizer(problem)
        o, kinds = self.options, np.array(problem.constraint_kinds)
        joint = kinds == "joint"
        self.row_tol = np.where(joint, o.tol_joint, o.tol_obstacle)
        self.rho_0 = np.where(joint, o.rho_0_joint, o.rho_0_obstacle)
        self.rho_b = np.full(problem.nc, o.rho_b)
        self.eps_rho = self.rho_0 / 10
        self.bound = active_set.boundary(o.constraint_mode, self.rho_b, self.rho_0)

    # -- pieces ----------------------------------------------------------------------------------
    def rollout(self, xs, us, K=None, k=None, alpha: float = 0.0):
        """Nonlinear rollout of u_i = ū_i + α k_i + K_i (x_i - x̄_i) from q0 (x+ = x + dt u)."""
        pb = self.problem
        vmax = pb.velocity_limit if self.options.clip_velocity else np.full(pb.nq, np.inf)
        xs_new, us_new = np.empty_like(xs), np.empty_like(us)
        x = pb.q0.copy()
        xs_new[0] = x
        for i in range(pb.N):
            u = us[i] if K is None else us[i] + alpha * k[i] + K[i] @ (x - xs[i])
            u = np.clip(u, -vmax, vmax)
            us_new[i] = u
            x = x + pb.dt * u  # the problem's dynamics, f(x, u) = x + dt u
            xs_new[i + 1] = x
        return xs_new, us_new

    def violation(self, rho) -> float:
        """Largest hard violation over stages 1..N, each row against zero."""
        return float(np.max(-rho[1:], initial=0.0))

    def merit(self, cost, rho, active, rho_target) -> float:
        """Phi = J + w_c sum_active |rho - target| + w_h sum max(0, -rho) (+ w_U sum U, mode F)."""
        o = self.options
        phi = cost + o.w_h * float(np.sum(np.maximum(0.0, -rho[1:])))
        if active.any():
            phi += o.w_c * float(np.sum(np.abs(rho - rho_target)[active]))
        if o.constraint_mode == "field":
            phi += o.w_U * float(np.sum(active_set.khatib_potential(rho[1:], self.rho_0, 1.0, self.eps_rho)))
        return phi

    def _lq_problem(self, model, active, delta) -> LQProblem:
        pb = self.problem
        N = pb.N
        C = [model.drho[i][active[i]] for i in range(N + 1)]
        d = [delta[i][active[i]] for i in range(N + 1)]
        return LQProblem(A=model.A, B=model.B, b=np.zeros((N, pb.nq)), q=model.q, Q=model.Q, r=model.r,
                         R=model.R, P=model.P, q_terminal=model.q_terminal, Q_terminal=model.Q_terminal, C=C, d=d)

    def _solve_lq(self, lq: LQProblem, mu: float, timer: _Timer):
        o = self.options
        sol = solve_lq_regularised(lq, mu, mu_min=o.mu_min, mu_max=o.mu_max, tau_rank=o.tau_rank,
                                   timings=timer.totals)
        return sol, sol.mu

    # -- the loop ----------------------------------------------------------------------------------
    def step(self, model, active, delta, mu, timer):
        """LQ step with primal-dual active-set re-solves (design §3.3-3.7, §4.4).

        Returns (solution, active rows of the solution, proposed rows, settled, mu, inner solves):
        ``settled`` says the primal-dual rule kept the rows; when the ``max_inner`` re-solves run
        out first, ``proposed`` holds the rule's next rows, where the next iteration starts.
        solution.success is False if no mu up to mu_max gave a positive definite reduced Hessian.
        """
        o, rho = self.options, model.rho
        violated = rho < self.bound - self.row_tol
        samples = []  # the junctions' secant samples (active_set.update_active)
        for inner in range(1, o.max_inner + 1):
            sol, mu = self._solve_lq(self._lq_problem(model, active, delta), mu, timer)
            if not sol.success:
                break
            predicted = rho + np.einsum("icn,in->ic", model.drho, sol.dx)
            lam = np.zeros_like(rho)  # holding multipliers of the active rows, lambda = -nu (§3.7)
            for i in np.flatnonzero(active.any(axis=1)):
                lam[i, active[i]] = -np.nan_to_num(sol.nu_state[i], nan=0.0)
            proposed, samples = active_set.update_active(active, lam, predicted, self.bound, self.row_tol,
                                                         o.tau_mu, violated, samples)
            if np.array_equal(proposed, active):
                return sol, active, active, True, mu, inner
            if inner == o.max_inner:
                break  # out of re-solves: the step keeps the rows it was computed with
            active = proposed
        return sol, active, proposed if sol.success else active, False, mu, inner

    def line_search(self, xs, us, sol, phi, active, delta, rho_target):
        """Armijo backtracking on the merit (design §3.8). Returns (alpha, xs, us, cost, rho, phi) or None."""
        o, pb = self.options, self.problem
        push = o.w_c * float(np.sum(np.abs(delta[active])))
        alpha = 1.0
        while alpha >= o.alpha_min:
            xs_new, us_new = self.rollout(xs, us, sol.K, sol.k, alpha)
            if np.all(np.isfinite(xs_new)):
                cost = pb.cost(xs_new, us_new)
                rho = pb.clearances(xs_new) if pb.nc else np.zeros((pb.N + 1, 0))
                phi_new = self.merit(cost, rho, active, rho_target)
                predicted = alpha * sol.d1 + alpha ** 2 * sol.d2 - alpha * push
                if np.isfinite(phi_new) and phi_new <= phi + o.c1 * min(0.0, predicted):
                    return alpha, xs_new, us_new, cost, rho, phi_new
            alpha /= 2
        return None

    def solve(self, xs_init, us_init) -> Result:
        """Iterate from the rollout of (xs_init, us_init) (design §3.10)."""
        pb, o = self.problem, self.options
        t_start = time.perf_counter()
        timer = _Timer()
        xs, us = self.rollout(np.asarray(xs_init, float), np.asarray(us_init, float))
        t0 = time.perf_counter()
        model = self.linearize(xs, us)
        timer.add("linearize", t0)
        active = active_set.initial_active(o.constraint_mode, model.rho, self.rho_b, self.rho_0, self.row_tol)
        mu, K, history, status = o.mu0, np.zeros((pb.N, pb.nq, pb.nq)), [], MAX_ITERATIONS
        for it in range(o.max_iter):
            rho = model.rho
            delta = active_set.targets(o.constraint_mode, rho, self.rho_b, self.rho_0, self.eps_rho)
            rho_target = rho + delta
            previous_active = active
            sol, active, proposed, rows_settled, mu, inner = self.step(model, active, delta, mu, timer)
            # Phi(0) with the rows the step was computed with: the line search's predicted change
            # counts their distance to target, so Phi(0) must count it too (§3.8)
            phi = self.merit(model.cost, rho, active, rho_target)
            found = None
            for _ in range(o.max_mu_increases + 1):  # on a failed search: more regularisation (§3.8)
                if not sol.success:
                    break
                t0 = time.perf_counter()
                found = self.line_search(xs, us, sol, phi, active, delta, rho_target)
                timer.add("forward", t0)
                if found:
                    break
                mu = min(max(10 * mu, o.mu_min), o.mu_max)
                sol, mu = self._solve_lq(self._lq_problem(model, active, delta), mu, timer)
            history.append({"iteration": it, "cost": model.cost, "merit": phi, "violation": self.violation(rho),
                            "active_rows": int(active.sum()), "step": found[0] if found else 0.0,
                            "regularization": mu, "inner_solves": inner,
                            "d1": float(sol.d1) if sol.success else float("nan")})
            feasible = bool(np.all(np.maximum(0.0, -rho[1:]) <= self.row_tol))
            if not found:
                # no descent left: a stationary, feasible nominal is converged, anything else failed
                stationary = sol.success and abs(sol.d1) <= o.tol * (1 + abs(model.cost))
                status = CONVERGED if feasible and stationary and rows_settled else LINE_SEARCH_FAILED
                break
            alpha, xs, us, _, rho_new, phi_new = found
            K, mu = sol.K, max(mu / 10, o.mu_min)
            settled = rows_settled and np.array_equal(active, previous_active)
            active = proposed
            small_change = abs(phi - phi_new) <= o.tol * (1 + abs(phi)) or abs(sol.d1) < 1e-12
            if settled and small_change and np.all(np.maximum(0.0, -rho_new[1:]) <= self.row_tol):
                status = CONVERGED
                break
            if it + 1 < o.max_iter:  # the model of the next iteration (none after the last)
                t0 = time.perf_counter()
                model = self.linearize(xs, us)
                timer.add("linearize", t0)

        if pb.nc and np.any(pb.clearances(pb.q0) < -self.row_tol):
            status = INFEASIBLE_START  # rows at x_0 cannot be influenced (design §3.2)
        info = {"constraint_mode": o.constraint_mode, "active_rows": int(active.sum()),
                **{f"time_{k}_s": v for k, v in timer.totals.items()}}
        result = Result(xs=xs, us=us, cost=pb.cost(xs, us), status=status, iterations=len(history),
                        solve_time=time.perf_counter() - t_start, max_violation=pb.max_violation(xs, us),
                        ee_error=pb.ee_error(xs), method="ilqr", backend="python", history=history, info=info)
        result.gains = K
        return result

