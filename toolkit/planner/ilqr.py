"""The projected constrained iLQR (docs/method.md, 'One iteration'), NumPy reference implementation.

One iteration:

1. linearise the problem along the nominal (x̄, ū) (Gauss-Newton, :mod:`.linearize`);
2. choose the active clearance rows and their targets (:mod:`.active_set`);
3. solve the equality-constrained LQ by projection + Riccati (:mod:`.lq`), re-solving while the
   primal-dual active-set rule changes the rows (add predicted crossings, release rows whose
   multiplier pulls, docs/method.md, 'Multipliers'); where the rule does not settle, or its step is no descent
   direction, the step is that of the elastic QP of the merit's model (:mod:`.l1qp`);
4. line search on the merit (docs/method.md, 'Line search') with the rollout u_i = ū_i + α k_i + K_i (x_i - x̄_i), a
   full step that a curved row fails first corrected to second order (second_order);
5. stop when the merit no longer changes, the hard rows hold and the active set is settled, or the
   step has no first-order decrease left (docs/method.md, 'Stopping rule').

A failed line search or a singular step ends with a status and the best iterate; the
solver never returns NaN.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, make_dataclass

import numpy as np

from . import active_set, constants, l1qp, options
from .linearize import Linearizer, cost_change
from .lq import LQProblem, solve_lq_regularised
from ..result import CONVERGED, FAILED, INFEASIBLE_START, LINE_SEARCH_FAILED, MAX_ITERATIONS, Result

NUMERIC_ERRORS = (np.linalg.LinAlgError, ValueError, FloatingPointError)
"""What a factorisation of non-finite or degenerate blocks raises (scipy's cho_factor: ValueError
"array must not contain infs or NaNs"; an SVD that does not converge: LinAlgError): caught around
the step, which then fails (_FailedStep) and the solve ends with a status and its best iterate."""


def _finite_step(sol) -> bool:
    """The step's dx, du and policy K, k are finite numbers."""
    return all(np.all(np.isfinite(getattr(sol, f))) for f in ("dx", "du", "K", "k"))


def _finite_model(model) -> bool:
    """Every block of the local model is finite (the derivatives of a torque rollout that ran to
    huge velocities can overflow)."""
    return np.isfinite(model.cost) and all(
        np.all(np.isfinite(getattr(model, f))) for f in ("q", "Q", "r", "R", "P", "q_terminal", "Q_terminal",
                                                          "A", "B", "rho", "drho", "input_rho", "input_F", "input_E"))


@dataclass
class _FailedStep:
    """A step that could not be computed (a factorisation raised, or its blocks are not finite)."""

    mu: float
    error: str
    success: bool = False


ELASTIC = 1.0
"""Weight of a violated row's quadratic penalty in the LQ, relative to the merit's (_lq_problem);
10 restores faster but loses the descent property and failed more fuzz cases."""


# the constants of the loop, from the one table the C core's constants.h is written from
# (their meanings are there: W_MAX, the largest penalty weight of the steering rule, ...)
(ELASTIC_FLOOR, W_MAX, STEER_GAIN, W_STEER_MIN, RATIO, TAIL_RATE, SOC_MAX, SOC_SHRINK, CURVED_FLOOR,
 CROSS_TOL) = constants.values("ELASTIC_FLOOR", "W_MAX", "STEER_GAIN", "W_STEER_MIN", "RATIO", "TAIL_RATE",
                               "SOC_MAX", "SOC_SHRINK", "CURVED_FLOOR", "CROSS_TOL")


def tail_rate(changes) -> float:
    """r = the last step's merit change over the one before, capped at TAIL_RATE; 0 before two steps."""
    before, last = changes
    return min(last / before, TAIL_RATE) if before and last is not None else 0.0


def clearance_tolerances(problem, options) -> np.ndarray:
    """Each clearance row's hard-violation tolerance: options.tol_joint (rad) for a joint window row,
    options.tol_obstacle (m) for an obstacle row."""
    joint = np.array(problem.constraint_kinds) == "joint"
    return np.where(joint, options.tol_joint, options.tol_obstacle).astype(float)


def input_row_tolerances(problem, options) -> np.ndarray:
    """Each mixed constraint's input row's hard-violation tolerance: a custom state row's,
    options.tol_obstacle (in the row's own units)."""
    return np.full(problem.ni, options.tol_obstacle)


def terminal_curvature(problem, options) -> bool:
    """Whether Q_N gets the terminal residual's curvature (linearize.convexify).

    Gauss-Newton is Newton's method at a solution of zero residual: where the goal is reached it
    converges fastest (fetch_reach: 3 iterations, against 7 with the curvature). Where the windows
    keep the goal out of reach the terminal residual stays at centimetres, and w_T sum r_k d2p_k
    (about 160 d2p for 1.6 cm) is what curves the cost along the end effector's nullspace, which
    Gauss-Newton sees flat (steps there overshot 60-fold). So do the obstacles and the constraints
    where every configuration that reaches the goal violates them (panda_custom: an elbow held above
    0.6 m leaves the goal 2.2 cm away; without the curvature the steps crept to max_iterations).
    "auto" reads the joint goal's report: on where it is not reached, or reached only outside the rows."""
    if options.curvature != "auto":
        return options.curvature == "on"
    info = getattr(problem, "joint_goal_info", None) or {}
    return info.get("source") == "ik" and not (info.get("reached", True) and info.get("clear", True))


def _check_options(self):
    options.check(self)


def _from_options(cls, values: dict, what: str = "the planner") -> "ILQROptions":
    """Settings from keyword options; an unknown name is a TypeError listing the known ones."""
    unknown = set(values) - set(cls.__dataclass_fields__)
    if unknown:
        raise TypeError(f"unknown option(s) for {what}: {', '.join(sorted(unknown))}; "
                        f"options are: {', '.join(cls.__dataclass_fields__)}")
    return cls(**values)


# the fields, defaults and checks are those of the one table of options (toolkit.planner.options),
# which also writes the exported C API's options struct, defaults and checks
ILQROptions = make_dataclass(
    "ILQROptions", options.python_fields(),
    namespace={"__post_init__": _check_options, "from_options": classmethod(_from_options),
               "__doc__": "Solver settings: the fields of toolkit.planner.options.OPTIONS (defaults, ranges).\n\n"
                          + "\n".join(f"{o.name} = {o.default!r}: {o.doc}" for o in options.OPTIONS if o.python)})
ILQROptions.__module__ = __name__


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
        self.linearize = Linearizer(problem, curvature=terminal_curvature(problem, self.options))
        # rows: the problem's clearances (nc, stages 0..N), then the input rows, which act on u_{i-1}
        # at row stage i = 1..N (the stage whose state rows are also moved onto u_{i-1}, docs/method.md, 'Moving rows'),
        # pinned in both modes: two velocity rows per joint with a finite limit, vmax - u_{i-1} >= 0
        # and vmax + u_{i-1} >= 0 (constant gradients), then the ni rows of the mixed constraints,
        # rho(x_{i-1}, u_{i-1}) >= 0 (gradients F on dx_{i-1}, E on du_{i-1} from the model)
        o, kinds = self.options, np.array(problem.constraint_kinds)
        self.nc, self.ni = problem.nc, problem.ni
        # the velocity rows: the control's bound rows |u| <= control_limit (a kinematic problem's
        # velocity limits, a torque-level one's efforts)
        self.velocity_joints = np.flatnonzero(np.isfinite(problem.control_limit))
        nv = self.nv = 2 * self.velocity_joints.size
        self.velocity_gradient = np.zeros((nv, problem.nu))  # d rho / d u of the velocity rows
        self.velocity_gradient[0::2, self.velocity_joints] = -np.eye(self.velocity_joints.size)
        self.velocity_gradient[1::2, self.velocity_joints] = np.eye(self.velocity_joints.size)
        # a window row and a velocity row of one joint at one stage both act on the same input
        # u_{i-1,j}: parallel rows, never both active (_one_per_input). Only where B = dt I: at the
        # torque level the window row of q_j reaches u_{i-1} through dt^2 M^-1, not along e_j
        joints = np.asarray(problem.constraint_joints, dtype=int)
        if not problem.kinematic:
            joints = np.full(joints.shape, -1)
        self.parallel = [(self.nc + 2 * k + side, np.flatnonzero(joints == j).tolist())
                         for k, j in enumerate(self.velocity_joints) for side in (0, 1)]
        self.parallel = [(v, w) for v, w in self.parallel if w]
        joint = kinds == "joint"
        self.row_tol = np.r_[clearance_tolerances(problem, o), np.full(nv, o.tol_joint), input_row_tolerances(problem, o)]
        # a free row predicted past its boundary by more than this is added: the LQ step keeps the
        # rows on the safe side to first order, and the merit tolerates (row_tol) what the rows'
        # curvature leaves inside after the nonlinear step
        self.cross_tol = np.full(self.row_tol.size, CROSS_TOL)
        self.rho_0 = np.where(joint, o.rho_0_joint, o.rho_0_obstacle)
        self.rho_b = np.full(self.nc, o.rho_b)
        self.eps_rho = self.rho_0 / 10
        self.bound = np.r_[active_set.boundary(o.constraint_mode, self.rho_b, self.rho_0), np.zeros(nv + self.ni)]

    # -- pieces ----------------------------------------------------------------------------------
    def rollout(self, xs, us, K=None, k=None, alpha: float = 0.0):
        """Nonlinear rollout of u_i = ū_i + α k_i + K_i (x_i - x̄_i) from x0 through the problem's
        dynamics (x+ = x + dt u for a kinematic problem, its CasADi Function otherwise).

        Without a policy (the initial path) the velocities are clipped at their limits; a step's
        rollout is not: the velocity rows hold it (clipping would bend the step off the model)."""
        pb = self.problem
        clip = K is None and self.options.clip_velocity
        vmax = pb.control_limit if clip else np.full(pb.nu, np.inf)
        xs_new, us_new = np.empty_like(xs), np.empty_like(us)
        x = pb.x0.copy()
        xs_new[0] = x
        kinematic = pb.kinematic
        for i in range(pb.N):
            u = us[i] if K is None else us[i] + alpha * k[i] + K[i] @ (x - xs[i])
            u = np.clip(u, -vmax, vmax) if clip else u
            us_new[i] = u
            x = x + pb.dt * u if kinematic else np.array(pb.dynamics(x, u)).ravel()
            xs_new[i + 1] = x
            if not np.all(np.isfinite(x)):  # diverged (a torque rollout can): the rest is NaN too
                xs_new[i + 2:], us_new[i + 1:] = np.nan, np.nan
                break
        return xs_new, us_new

    def rows(self, rho_state, us, rho_input) -> np.ndarray:
        """Every row at stages 0..N: the clearances, then the input rows at row stage i of u_{i-1} (+inf
        at stage 0): the velocity rows, then the mixed rows (``rho_input``, (N, ni))."""
        vmax = self.problem.control_limit[self.velocity_joints]
        u = us[:, self.velocity_joints]
        inputs = np.empty((us.shape[0] + 1, 2 * vmax.size + self.ni))
        inputs[0] = np.inf
        inputs[1:, 0:self.nv:2], inputs[1:, 1:self.nv:2] = vmax - u, vmax + u
        inputs[1:, self.nv:] = rho_input
        return np.hstack([np.asarray(rho_state).reshape(us.shape[0] + 1, self.nc), inputs])

    def trial_rows(self, xs, us) -> np.ndarray:
        """rows() of a trajectory (the line search's trial)."""
        pb = self.problem
        rho_state = pb.clearances(xs) if pb.nc else np.zeros((pb.N + 1, 0))
        return self.rows(rho_state, us, pb.input_row_values(xs, us) if self.ni else np.zeros((pb.N, 0)))

    def row_change(self, model, dx, du) -> np.ndarray:
        """The rows' first-order change along (dx, du), stages 0..N: drho dx_i for the clearances,
        E du_{i-1} + F dx_{i-1} for the input rows of row stage i (velocity rows: E = -+e_j, F = 0)."""
        inputs = np.zeros((du.shape[0] + 1, self.nv + self.ni))
        inputs[1:, :self.nv] = du @ self.velocity_gradient.T
        if self.ni:
            inputs[1:, self.nv:] = (np.einsum("ikm,im->ik", model.input_E, du)
                                    + np.einsum("ikn,in->ik", model.input_F, dx[:-1]))
        return np.hstack([np.einsum("icn,in->ic", model.drho, dx), inputs])

    def targets(self, rho) -> np.ndarray:
        """delta for every row: the mode's target for the clearances, the pin for the input rows."""
        o = self.options
        return np.hstack([active_set.targets(o.constraint_mode, rho[:, :self.nc], self.rho_b, self.rho_0,
                                             self.eps_rho), -rho[:, self.nc:]])

    def violation(self, rho) -> float:
        """Largest hard violation over stages 1..N, each row against zero."""
        return float(np.max(-rho[1:], initial=0.0))

    def merit(self, cost, rho, w) -> float:
        """Exact-penalty merit Phi = J + w sum_{i>=1} max(0, -rho - tol) (+ w_U sum U in mode F), 'Line search'.

        It depends on the iterate only (not on which rows are active), so the iterates' merits
        can be compared from one iteration to the next. It counts violations past each row's
        tolerance: a pinned obstacle row that the distance's curvature leaves 1e-5 m inside (within
        the 1e-4 m tolerance) does not block the next step."""
        o = self.options
        phi = cost + w * float(np.sum(np.maximum(0.0, -rho[1:] - self.row_tol)))
        if o.constraint_mode == "field":
            phi += o.w_U * float(np.sum(active_set.khatib_potential(rho[1:, :self.nc], self.rho_0, 1.0, self.eps_rho)))
        return phi

    def model_decrease(self, model, sol, w) -> tuple[float, float]:
        """(pred, slope) of the merit along the LQ step d = (dx, du) (docs/method.md, 'Line search', our globalisation).

        pred = m(0) - m(d) is the decrease of the merit's local model
            m(d) = J + g.d + 1/2 d^T H d + w sum max(0, -(rho + tol + drho d)) (+ w_U sum U' drho d),
        H the Gauss-Newton Hessian; slope is the merit's directional derivative along d,
            g.d + w [sum_{rho < -tol} -drho d + sum_{kink} -drho d] (+ w_U sum U' drho d),
        where the kink rows are those that a step of alpha_min pushes past their tolerance,
        which is negative for a descent direction, whichever rows d was computed with. m is convex,
        so slope <= -pred: a step the model says decreases the merit is a descent direction."""
        o = self.options
        linear, quadratic = cost_change(model, sol.dx, sol.du)
        rho, change_rho = model.rows[1:], self.row_change(model, sol.dx, sol.du)[1:]
        past = rho + self.row_tol  # the merit counts what lies past the tolerance
        penalty = w * float(np.sum(np.maximum(0.0, -(past + change_rho)) - np.maximum(0.0, -past)))
        # rows past the tolerance count their change; so does a row that the shortest step tried
        # (alpha_min) already pushes past it (a clipped velocity row, 1e-16 inside its limit)
        kink = (past >= 0) & (past + o.alpha_min * change_rho < 0)
        penalty_slope = w * float(np.sum(np.where(past < 0, -change_rho, 0.0)) + np.sum(np.where(kink, -change_rho, 0.0)))
        potential = 0.0
        if o.constraint_mode == "field":
            slope = active_set.khatib_slope(rho[:, :self.nc], self.rho_0, 1.0, self.eps_rho)
            potential = o.w_U * float(np.sum(slope * change_rho[:, :self.nc]))
        return -float(linear + quadratic + penalty + potential), float(linear + penalty_slope + potential)

    def elastic_depth(self, model, sol) -> float:
        """sum max(0, -(rho + drho d)) over the elastic rows: their violation after the step, to first order."""
        rho = model.rows[model.elastic]
        change = self.row_change(model, sol.dx, sol.du)[model.elastic]
        return float(np.sum(np.maximum(0.0, -(rho + change))))

    def deepens(self, model, sol) -> bool:
        """The step does not reduce the elastic rows' violation to first order: sum max(0, -(rho + drho d))
        >= sum -rho over them."""
        return self.elastic_depth(model, sol) >= float(np.sum(-model.rows[model.elastic]))

    def _lq_problem(self, model, active, delta, w) -> LQProblem:
        """The LQ of the step: the local model, the active rows pinned at their targets, and the
        rows violated at the nominal (``elastic``) as the quadratic model of their exact penalty,
        1/2 beta (rho + drho d)^2 with beta = ELASTIC w / max(|rho|, ELASTIC_FLOOR) (with ELASTIC = 1
        its slope at d = 0 is the penalty's, -w drho, below the floor a fraction of it, so the step of
        the penalised LQ is a descent direction of the merit):
        a deep violation is reduced over several iterations, instead of pinning the row at the
        boundary in one stage, which velocity limits and neighbouring rows can make impossible."""
        pb = self.problem
        N = pb.N
        nc = self.nc
        C = [model.drho[i][active[i, :nc]] for i in range(N + 1)]
        d = [delta[i, :nc][active[i, :nc]] for i in range(N + 1)]
        # the input rows of row stage i + 1 on stage i, Eu du_i + D dx_i = eu ('Moving rows': state-input
        # rows): the velocity rows (D = 0) above the mixed rows, in column order (their multipliers
        # nu_input come back in that order, step())
        velocity, mixed = slice(nc, nc + self.nv), slice(nc + self.nv, None)
        Eu = [self.velocity_gradient[active[i + 1, velocity]] for i in range(N)]
        D = [np.zeros((e.shape[0], pb.nx)) for e in Eu]
        if self.ni:
            Eu = [np.vstack([Eu[i], model.input_E[i][active[i + 1, mixed]]]) for i in range(N)]
            D = [np.vstack([D[i], model.input_F[i][active[i + 1, mixed]]]) for i in range(N)]
        eu = [delta[i + 1, nc:][active[i + 1, nc:]] for i in range(N)]
        q, Q, qN, QN = model.q, model.Q, model.q_terminal, model.Q_terminal
        if model.elastic.any():  # clearance rows of x_i only (_model)
            q, Q, qN, QN = q.copy(), Q.copy(), qN.copy(), QN.copy()
            for i, c in np.argwhere(model.elastic):
                rho, g = model.rows[i, c], model.drho[i, c]
                beta = ELASTIC * w / max(abs(rho), ELASTIC_FLOOR)
                if i < N:
                    Q[i] += beta * np.outer(g, g)
                    q[i] += beta * rho * g
                else:
                    QN += beta * np.outer(g, g)
                    qN += beta * rho * g
        return LQProblem(A=model.A, B=model.B, b=np.zeros((N, pb.nx)), q=q, Q=Q, r=model.r,
                         R=model.R, P=model.P, q_terminal=qN, Q_terminal=QN, C=C, d=d, D=D, Eu=Eu, eu=eu)

    def _model(self, xs, us, lam_input=None):
        """The local model with every row (``rows``) and the rows violated at the nominal (``elastic``,
        while one of them lies deeper than ELASTIC_FLOOR).

        With the mixed rows' multipliers of the last step (``lam_input``, (N, ni)), and where no row is
        violated by more than CURVED_FLOOR, the stage blocks take the positive semidefinite part of the
        rows' curvature -sum lam d2rho (linearize.Linearizer.add_input_curvature): the Gauss-Newton
        model sees a curved row only through its tangent, and along a speed limit ||J(q) u||^2 <= v^2
        held on many stages, whose multipliers' curvature 2 lam J^T J dwarfs the control effort's
        (R = 2e-3), its steps ran far along the tangent, off the rows, and were cut to a fraction
        (speed-limit cases of the statement fuzz at 4.5 and 124 times Ipopt's cost at max_iter)."""
        model = self.linearize(xs, us)
        model.rows = self.rows(model.rho, us, model.input_rho)
        if lam_input is not None and self.violation(model.rows) <= CURVED_FLOOR:
            self.linearize.add_input_curvature(model, xs, us, lam_input)
        model.elastic = model.rows < -self.row_tol
        # an input row acts on u_{i-1} directly: pinned, it is met (a velocity row always; a mixed row
        # as far as its E has rank), so it is never elastic
        model.elastic[:, self.nc:] = False
        model.elastic[0] = False
        if not np.any(model.rows[model.elastic] < -ELASTIC_FLOOR):
            # near feasibility the violated rows are pinned: the penalty's slope w |rho| / floor
            # balances a multiplier lambda at |rho| = lambda floor / w (2e-4 m, stuck past tol)
            model.elastic[:] = False
        return model

    def input_multipliers(self, sol, active) -> np.ndarray:
        """(N, ni) the mixed rows' multipliers in a solution, at least 0: lambda = -nu of the held rows of a
        projected step (0 for the free ones), the elastic QP's lambda."""
        nc, nv, N = self.nc, self.nv, self.problem.N
        if isinstance(sol, l1qp.L1QPSolution):
            return np.maximum(sol.lam[1:, nc + nv:], 0.0)
        lam = np.zeros((N, nv + self.ni))
        for i in range(N):
            held = active[i + 1, nc:]
            if held.any():
                lam[i, held] = -sol.nu_input[i]
        return np.maximum(lam[:, nv:], 0.0)

    def _solve_lq(self, lq: LQProblem, mu: float, timer: _Timer):
        o = self.options
        try:
            sol = solve_lq_regularised(lq, mu, mu_min=o.mu_min, mu_max=o.mu_max, tau_rank=o.tau_rank,
                                       timings=timer.totals)
        except NUMERIC_ERRORS as err:  # non-finite blocks: no step (the solve ends with a status)
            sol = _FailedStep(mu=mu, error=f"LQ: {err}")
        if sol.success and not _finite_step(sol):
            sol = _FailedStep(mu=sol.mu, error="LQ: non-finite step")
        return sol, sol.mu

    # -- the loop ----------------------------------------------------------------------------------
    def step(self, model, active, delta, mu, w, timer):
        """LQ step with primal-dual active-set re-solves (docs/method.md, 'Potential fields').

        The loop ends when the primal-dual rule keeps the rows (``settled``); when it proposes rows
        it proposed before in this iteration (a cycle: the rule alone would not settle) or after
        ``max_inner`` solves, the step is that of the elastic QP (elastic_step), whose rows at their
        boundary start the rule of the next iteration.
        Returns (solution, its rows, the rows proposed from it, settled, mu, inner solves, its largest
        holding multiplier, and for a settled projected solution lambda . delta over its rows).
        solution.success is False if no mu up to mu_max gave a positive definite reduced Hessian
        (or the elastic QP was not solved).
        """
        o, rho, nc = self.options, model.rows, self.nc
        violated = rho < self.bound - self.row_tol
        active = active & ~model.elastic  # violated rows enter as penalties (_lq_problem), not rows
        samples = []  # the junctions' secant samples (active_set.update_active)
        seen = {active.tobytes()}
        for inner in range(1, o.max_inner + 1):
            sol, mu = self._solve_lq(self._lq_problem(model, active, delta, w), mu, timer)
            if not sol.success:
                return sol, active, active, False, mu, inner, 0.0, 0.0
            lam = np.zeros_like(rho)  # holding multipliers of the active rows, lambda = -nu ('Multipliers')
            for i in np.flatnonzero(active.any(axis=1)):
                lam[i, :nc][active[i, :nc]] = -np.nan_to_num(sol.nu_state[i], nan=0.0)
                if i:
                    lam[i, nc:][active[i, nc:]] = -sol.nu_input[i - 1]
            lam_max = float(np.max(lam[active], initial=0.0))
            predicted = np.where(model.elastic, np.inf, rho + self.row_change(model, sol.dx, sol.du))
            proposed, samples = active_set.update_active(active, lam, predicted, self.bound, self.cross_tol,
                                                         o.tau_mu, violated, samples)
            proposed = self._one_per_input(active, proposed)
            if np.array_equal(proposed, active):
                # the linear cost change that moving the rows to their targets costs (lambda . delta)
                restore = float(np.sum(lam[active] * delta[active]))
                return sol, active, active, True, mu, inner, lam_max, restore
            if proposed.tobytes() in seen or inner == o.max_inner:
                break
            seen.add(proposed.tobytes())
            active = proposed
        sol, proposed, lam_max = self.elastic_step(model, mu, w)
        return sol, proposed, proposed, sol.success, mu, inner + 1, lam_max, 0.0

    def elastic_step(self, model, mu, w, shift=None):
        """The S-l1QP step (l1qp.solve) with the merit's weight w: (solution, the rows at their
        boundary in it, the largest multiplier of a row it meets). ``shift``: added to the rows' values
        at the nominal (the second-order correction, second_order)."""
        h = model.rows - self.bound
        # a row short of its boundary but within its tolerance is one the merit does not count: the
        # QP keeps it from going deeper (h0 = 0), and neither pays cost to restore it nor earns w for
        # it (where it did, its step raised the merit and no bound certified the point: a kinova
        # case stopped 7e-6 m inside a sphere, 1e-4 m allowed, at Ipopt's cost)
        h0 = np.where((h < 0) & (model.rows + self.row_tol >= 0), 0.0, h)
        if shift is not None:
            h0 = h0 + shift
        try:
            sol = l1qp.solve(model, h0, model.drho, self.velocity_gradient, w, mu, model.input_F, model.input_E)
        except NUMERIC_ERRORS as err:
            return _FailedStep(mu=mu, error=f"elastic QP: {err}"), np.zeros_like(h, dtype=bool), 0.0
        if not _finite_step(sol):
            return _FailedStep(mu=mu, error="elastic QP: non-finite step"), np.zeros_like(h, dtype=bool), 0.0
        predicted = h + self.row_change(model, sol.dx, sol.du)
        proposed = predicted <= self.cross_tol
        proposed[0] = False
        proposed = self._one_per_input(np.zeros_like(proposed), proposed)
        lam_max = float(np.max(sol.lam[sol.t <= self.cross_tol], initial=0.0))
        return sol, proposed, lam_max

    def _one_per_input(self, active, proposed):
        """Of a window row and a velocity row of the same joint and stage (parallel rows: pinned
        together they conflict, and their least-squares compromise meets neither), keep one: the
        window row when the rule proposes both, unless the velocity row alone was active before."""
        for v, windows in self.parallel:
            window_new, window_old = proposed[:, windows].any(axis=1), active[:, windows].any(axis=1)
            both = proposed[:, v] & window_new
            incumbent = both & active[:, v] & ~window_old
            proposed[both & ~incumbent, v] = False
            for c in windows:
                proposed[incumbent, c] = False
        return proposed

    def line_search(self, xs, us, sol, phi, slope, w, correct=None):
        """Armijo backtracking on the merit, Phi(alpha) <= Phi(0) + c1 alpha slope (docs/method.md, 'Line search').

        Where the full step fails, ``correct(rho_new, trial)`` (the rows of the full step of the solution
        ``trial``) may return the solution of its second-order correction (second_order), whose full
        step is tested the same way; up to SOC_MAX corrections, each from the last one's rows, while
        each lowers the largest violation by SOC_SHRINK, before the step is cut. Returns (alpha, xs,
        us, cost, rho, phi, the solution whose step it took) or None."""
        o, pb = self.options, self.problem
        alpha = 1.0
        while alpha >= o.alpha_min:
            xs_new, us_new = self.rollout(xs, us, sol.K, sol.k, alpha)
            if np.all(np.isfinite(xs_new)):
                cost = pb.cost(xs_new, us_new)
                rho = self.trial_rows(xs_new, us_new)
                phi_new = self.merit(cost, rho, w)
                if np.isfinite(phi_new) and phi_new <= phi + o.c1 * alpha * slope:
                    return alpha, xs_new, us_new, cost, rho, phi_new, sol
                if alpha == 1.0 and correct is not None:
                    # second-order corrections of the full step, each from the rows of the last trial,
                    # while they lower its largest violation (Ipopt's loop: max_soc 4, kappa_soc 0.99)
                    trial, rho_c, viol = sol, rho, self.violation(rho)
                    for _ in range(SOC_MAX):
                        trial = correct(rho_c, trial)
                        if trial is None:
                            break
                        xs_c, us_c = self.rollout(xs, us, trial.K, trial.k, 1.0)
                        if not np.all(np.isfinite(xs_c)):
                            break
                        cost_c = pb.cost(xs_c, us_c)
                        rho_c = self.trial_rows(xs_c, us_c)
                        phi_c = self.merit(cost_c, rho_c, w)
                        if np.isfinite(phi_c) and phi_c <= phi + o.c1 * slope:
                            return 1.0, xs_c, us_c, cost_c, rho_c, phi_c, trial
                        viol, before = self.violation(rho_c), viol
                        if not viol <= SOC_SHRINK * before:
                            break
            alpha /= 2
        return None

    def second_order(self, model, sol, active, delta, mu, w, timer, rho_new):
        """The second-order correction of a full step that failed its line search (Nocedal and Wright
        §15.6), or None where it does not apply.

        The step meets its rows to first order, rho + drho d; a curved row (an end effector's speed
        ||J(q) u||^2, a distance) misses that by its curvature, e = rho(x + d) - rho - drho d. Where
        e leaves a row past its tolerance that the model kept within it, the merit refuses the full
        step however good it is otherwise: the steps were cut to what the rows' curvature allows, the
        Levenberg-Marquardt schedule read the cut steps as an overshooting model and raised mu, and
        the steps crawled (speed limits held on 100 stages: alpha = 1/8 and 1, mu 4..40, 4.5 times
        Ipopt's cost at max_iter). The correction solves the same model once more with the rows
        moved by e, so that its step lands on them to second order: the projected step's held rows
        with the targets delta - e (the same rows, mu and w), the elastic QP with every row's value
        h0 + e. It applies only where such a row exists, and for the projected step only if it is a
        held row: linear rows (joint windows, velocity limits) have e = 0 and never call it."""
        predicted = model.rows + self.row_change(model, sol.dx, sol.du)
        missed = (rho_new < -self.row_tol) & (predicted >= -self.row_tol)
        missed[0] = False
        with np.errstate(invalid="ignore"):  # the +inf rows (stage 0, joints without a limit) have none
            e = np.where(np.isfinite(rho_new) & np.isfinite(predicted), rho_new - predicted, 0.0)
        if isinstance(sol, l1qp.L1QPSolution):
            if not missed.any():
                return None
            corrected, _, _ = self.elastic_step(model, mu, w, shift=e)
        else:
            if not np.any(missed & active):
                return None
            corrected, _ = self._solve_lq(self._lq_problem(model, active, np.where(active, delta - e, delta), w),
                                          mu, timer)
        return corrected if corrected.success else None

    def solve(self, xs_init, us_init) -> Result:
        """Iterate from the rollout of (xs_init, us_init) (docs/method.md, 'One iteration')."""
        pb, o = self.problem, self.options
        t_start = time.perf_counter()
        timer = _Timer()
        xs_init, us_init = np.asarray(xs_init, float), np.asarray(us_init, float)
        xs, us = self.rollout(xs_init, us_init)
        start_info = {}
        if not np.all(np.isfinite(xs)) and self.options.clip_velocity:
            # the clipped controls diverge (fetch_torque_limited's Adapt path by computed torque,
            # 2.1x the pan's effort at the start, went to NaN): the controls as given, their bound
            # rows violated at the first nominal (pinned and restored by the LQ's step)
            bad = int(np.argmax(~np.all(np.isfinite(xs), axis=1)))
            start_info["initial_rollout"] = f"the clipped rollout is not finite from stage {bad}: the controls unclipped"
            xs, us = self.rollout(xs_init, us_init, np.zeros((pb.N, pb.nu, pb.nx)), np.zeros((pb.N, pb.nu)))
        if not np.all(np.isfinite(xs)):
            return self._failed_start(xs, t_start, start_info)
        t0 = time.perf_counter()
        model = self._model(xs, us)
        timer.add("linearize", t0)
        active = model.rows < self.bound + self.row_tol  # rows at or past their boundary ('One iteration')
        active[0] = False  # x_0 is fixed: its rows cannot be influenced (docs/method.md, 'Moving rows')
        active = self._one_per_input(np.zeros_like(active), active)
        mu, K, history, status = o.mu0, np.zeros((pb.N, pb.nu, pb.nx)), [], MAX_ITERATIONS
        w = o.w_h  # exact-penalty weight: never below twice the largest holding multiplier
        lam_input = None  # the mixed rows' multipliers of the last step taken (input_multipliers)
        changes = (None, None)  # the merit changes of the last two steps
        error = None
        for it in range(o.max_iter):
            if not _finite_model(model):  # no step from non-finite derivatives: the best iterate is this one
                status, error = LINE_SEARCH_FAILED, "the local model is not finite"
                break
            rho = model.rows
            delta = self.targets(rho)
            previous_active = active
            sol, active, proposed, rows_settled, mu, inner, lam_max, restore = self.step(model, active, delta, mu,
                                                                                          w, timer)
            # penalty steering: a step that leaves the elastic rows no less violated, to first order,
            # says the cost pulls them in harder than w (exact-penalty theory needs w > |lambda|); a
            # ur5 case went 1.5e-2 -> 6.1e-2 rad deeper over five "descent" steps at w = 1e3
            # and a step that a tenfold weight leaves as deep (to STEER_GAIN) is fixed by the held rows
            # (a ur5 case's speed rows, 3.1 past at the start: 246 LQ solves raised w to 1.7e8, the
            # same step at each, and the solve failed two iterations later): it is taken at the weight before
            depth = self.elastic_depth(model, sol) if sol.success and model.elastic.any() else 0.0
            while sol.success and model.elastic.any() and w < W_MAX and self.deepens(model, sol):
                w_before, mu_before = w, mu
                w = max(10 * w, W_STEER_MIN)
                sol, active, proposed, rows_settled, mu, extra, lam_max, restore = self.step(
                    model, previous_active, delta, mu, w, timer)
                inner += extra
                if sol.success and self.elastic_depth(model, sol) >= (1 - STEER_GAIN) * depth:
                    w = w_before
                    sol, active, proposed, rows_settled, mu, extra, lam_max, restore = self.step(
                        model, previous_active, delta, mu_before, w, timer)
                    inner += extra
                    break
                if sol.success:
                    depth = self.elastic_depth(model, sol)
            if rows_settled:  # multipliers of an unsettled (possibly inconsistent) set say nothing
                w = max(w, 2 * lam_max)
            phi = self.merit(model.cost, rho, w)
            found, pred, slope, flat, fresh, refreshed = None, float("nan"), float("nan"), False, True, False
            small = o.tol * (1 + abs(phi))
            # a linear tail leaves change / (1 - r) where a step's change is small: the stop tests
            # compare to small (1 - r) what they measure
            small_flat = small * (1 - tail_rate(changes))
            for attempt in range(o.max_mu_increases + 1):  # on a failed search: more regularisation ('Line search')
                if not sol.success:
                    break
                pred, slope = self.model_decrease(model, sol, w)
                if fresh and (sol.bound <= small_flat if isinstance(sol, l1qp.L1QPSolution)
                              else abs(slope - restore) <= small_flat and restore >= -small_flat):
                    # the projected step's first-order effect is only that of moving its rows to their
                    # targets (g.d = lambda.delta - d^T H d for the LQ's solution): d^T H d ~ 0,
                    # stationary, unless that move itself lowers the merit by more than small (rows
                    # held off their boundary: a tiago case "converged" 3.7e-5 above Ipopt); the
                    # elastic QP certifies that no step lowers its objective by more than small (its
                    # decrease along d plus the duality gap). A step shrunk by a
                    # large mu is flat wherever it is (a kinova case at mu = 5e5, 3e-4 above Ipopt):
                    # the step is first solved again at mu0
                    if mu > o.mu0 and not refreshed:
                        refreshed, mu = True, o.mu0
                        sol, active, proposed, rows_settled, mu, extra, lam_max, restore = self.step(
                            model, previous_active, delta, mu, w, timer)
                        inner += extra
                        continue
                    flat = True
                    break
                if (slope >= 0 or pred < -small) and not isinstance(sol, l1qp.L1QPSolution):
                    # a projected step that is no descent direction (rows near their boundary that it
                    # pushes past count in the slope), or whose full step the merit's model says
                    # increases the merit (rows merged by the rank cut that do not hold, pushed past
                    # their tolerance: a tiago case crept on at alpha = 2^-10): the elastic QP's step
                    sol, active, _ = self.elastic_step(model, mu, w)
                    proposed, rows_settled, restore, fresh = active, sol.success, 0.0, True
                    continue
                if slope >= 0 and isinstance(sol, l1qp.L1QPSolution) and mu > o.mu0 and not refreshed:
                    # an elastic step that is no descent direction at a large mu: the decrease left
                    # lies below the interior point's accuracy (its duality gap), which more mu does
                    # not mend (a talos case went on from mu = 0.04 to 4096, where the step at mu0
                    # descends): the QP is solved again at mu0, once
                    refreshed, mu = True, o.mu0
                    sol, active, _ = self.elastic_step(model, mu, w)
                    proposed, rows_settled, fresh = active, sol.success, True
                    continue
                if slope < 0:
                    t0 = time.perf_counter()
                    found = self.line_search(
                        xs, us, sol, phi, slope, w,
                        lambda rho_new, trial, active=active, mu=mu: self.second_order(
                            model, trial, active, delta, mu, w, timer, rho_new))
                    timer.add("forward", t0)
                    if found:
                        break
                fresh = False
                mu = min(max(10 * mu, o.mu_min), o.mu_max)
                if isinstance(sol, l1qp.L1QPSolution):
                    sol, active, _ = self.elastic_step(model, mu, w)
                    proposed = active
                else:
                    sol, mu = self._solve_lq(self._lq_problem(model, active, delta, w), mu, timer)
            history.append({"iteration": it, "cost": model.cost, "merit": phi, "violation": self.violation(rho),
                            "active_rows": int(active.sum()), "step": found[0] if found else 0.0,
                            "regularization": mu, "inner_solves": inner, "predicted": pred, "slope": slope,
                            "penalty": w})
            feasible = bool(np.all(np.maximum(0.0, -rho[1:]) <= self.row_tol))
            if not found:
                # no descent left: a stationary, feasible nominal with settled rows is converged
                stationary = sol.success and flat
                status = CONVERGED if feasible and stationary and rows_settled else LINE_SEARCH_FAILED
                if not sol.success and isinstance(sol, _FailedStep):
                    error = sol.error
                break
            alpha, xs, us, _, rho_new, phi_new, taken = found
            K = taken.K
            if self.ni:  # the multipliers of the mixed rows whose curvature the next model takes
                lam_input = self.input_multipliers(taken, active)
            # Levenberg-Marquardt schedule: a full step that realised at least RATIO of the model's
            # decrease relaxes the regularisation; one that realised less (the model too flat along
            # it: an xarm7 case went on at alpha = 1 for 40 iterations, each realising 3 % of its
            # prediction, 2x above Ipopt at max_iter) or a step cut to a quarter or less (the model
            # overshoots) raises it for the next model
            if alpha == 1.0:
                mu = max(mu / 10, o.mu_min) if phi - phi_new >= RATIO * pred else min(10 * mu, o.mu_max)
            elif alpha <= 0.25:
                mu = min(max(10, 1 / alpha) * mu, o.mu_max)
            settled = rows_settled and np.array_equal(active, previous_active)
            active = proposed
            # a full step that changes the merit by less than tol: a step cut short changes it
            # little wherever it is (a ur5 case "converged" 1e-3 above Ipopt after alpha = 2^-9)
            # and that a linear tail would follow with changes r, r^2, ... times it (r the ratio of the
            # last two steps' changes): their sum change / (1 - r) counts (talos cases sliding
            # along a sphere had stopped at change = tol with ten times tol left, r ~ 0.9)
            changes = (changes[1], abs(phi - phi_new))
            small_change = alpha == 1.0 and changes[1] / (1 - tail_rate(changes)) <= small
            if settled and small_change and np.all(np.maximum(0.0, -rho_new[1:]) <= self.row_tol):
                status = CONVERGED
                break
            if it + 1 < o.max_iter:  # the model of the next iteration (none after the last)
                t0 = time.perf_counter()
                model = self._model(xs, us, lam_input)
                timer.add("linearize", t0)

        if pb.nc and np.any(pb.clearances(pb.x0) < -self.row_tol[:pb.nc]):
            status = INFEASIBLE_START  # rows at x_0 cannot be influenced (docs/method.md, 'Moving rows')
        info = {"constraint_mode": o.constraint_mode, "active_rows": int(active.sum()),
                **{f"time_{k}_s": v for k, v in timer.totals.items()}, **start_info}
        if error:
            info["error"] = error
        result = Result(xs=xs, us=us, cost=pb.cost(xs, us), status=status, iterations=len(history),
                        solve_time=time.perf_counter() - t_start, max_violation=pb.max_violation(xs, us),
                        ee_error=pb.ee_error(xs), method="ilqr", backend="python", history=history, info=info,
                        gains=K)
        return result

    def _failed_start(self, xs, t_start, info) -> Result:
        """Status ``failed``: the initial rollout diverges (clipped and unclipped), so no iterate is
        finite (:func:`failed_at_x0`)."""
        return failed_at_x0(self.problem, xs, "the initial rollout", time.perf_counter() - t_start, "ilqr", "python",
                            info)


def failed_at_x0(problem, xs, what: str, solve_time: float, method: str, backend: str, info=None) -> Result:
    """Status ``failed`` where ``what`` (a rollout or an initial path, ``xs``) is not finite, so there is
    no iterate: the result stays at x0 with zero controls and gains (finite numbers; at the torque
    level not a trajectory: max_violation reports the defect) and ``info["error"]`` names the first
    stage that is not finite."""
    bad = int(np.argmax(~np.all(np.isfinite(xs), axis=1)))
    xs, us = np.tile(problem.x0, (problem.N + 1, 1)), np.zeros((problem.N, problem.nu))
    info = {**(info or {}), "error": f"{what} is not finite from stage {bad}"}
    return Result(xs=xs, us=us, cost=problem.cost(xs, us), status=FAILED, iterations=0, solve_time=solve_time,
                  max_violation=problem.max_violation(xs, us), ee_error=problem.ee_error(xs), method=method,
                  backend=backend, info=info, gains=np.zeros((problem.N, problem.nu, problem.nx)))
