/* planner.h -- public API of the exported trajectory planner (problem "@PROBLEM@").
 *
 * Exported by toolkit.codegen.export (toolkit @TOOLKIT_VERSION@, CasADi @CASADI_VERSION@).
 *
 * The solver is the projected constrained iLQR of the toolkit's C backend (ilqr.h), with the
 * problem's CasADi kernels compiled in (tk_kernels.c). Fixed at export time: the robot, the
 * dynamics (@DYNAMICS@: state x of nx = @NX@, control u of nu = @NU@), the dimensions (nq = @NQ@ joints,
 * nc = @NC@ clearance rows per stage, @NOBS@ obstacles), dt = @DT@ s, the cost terms and their constant
 * weights, the obstacles' kinds, the user's constraints, the link spheres, and which joint-window
 * sides have a row. Given at run time: the horizon N, the start x0, the runtime parameters (goals,
 * rotations: tk_planner_set_param; they start at the exported statement's values), the joint goal,
 * the joint windows, the velocity limits (kinematic packages), the control limit (second-order
 * packages: the efforts at the torque level), the obstacles' placements and sizes, the profiled
 * weights, the reference path, the initial controls and the solver options.
 *
 * Dynamics: "kinematic" x = q, u = q' (x+ = x + dt u); "acceleration" x = (q, v), u = q''; "torque"
 * x = (q, v), u = tau (v+ = v + dt ABA(q, v, tau), q+ = q + dt v+; the ABA kernels are compiled in).
 * At the second order the velocity limits are state rows |v| <= vmax compiled into the kernels (the
 * problem's joint_velocity constraint), and the control limit |u| <= umax is runtime data.
 * With a control-change term (toolkit terms.control_change, r = u_i - u_{i-1}) the state also
 * remembers the previous control: x = (x_dyn, u_prev), u_prev+ = u, nx = TK_NX_DYNAMICS + nu. The
 * start x0 is then x_dyn alone, q0 or (q0, v0): tk_planner_set_x0 fills u_prev with the control that
 * held the arm there (toolkit Problem.previous_control_at_start: RNEA(q0, v0, 0) at the torque level,
 * by the compiled RNEA kernel; 0 for kinematic and acceleration-level packages).
 *
 * Usage (see main.c for a complete program):
 *
 *     tk_planner_options opt;
 *     tk_planner_default_options(&opt);             // the defaults of toolkit ILQROptions()
 *     tk_planner *p = tk_planner_create(N, &opt);   // every allocation happens here, once
 *     tk_planner_set_x0(p, x0);                     // q0 (kinematic), (q0, v0) at the second order
 *     tk_planner_set_goal(p, goal);                 // the parameter "goal" (tk_planner_set_param)
 *     tk_planner_set_joint_goal(p, q_goal);
 *     tk_planner_set_joint_windows(p, lower, upper);
 *     tk_planner_set_stage_weights(p, sqrt_w);
 *     tk_planner_set_reference(p, x_ref, u_ref);
 *     tk_planner_set_initial_controls(p, u_ref);    // Optimal-Adapt: the reference is also the start
 *     int status = tk_planner_solve(p);             // allocates nothing
 *     const double *xs = tk_planner_xs(p);          // (N + 1) x nx, stage-major
 *     tk_planner_destroy(p);
 *
 * problem_data.h has the exported problem's own data and tk_bundled_create(), which does all of
 * the above for it.
 *
 * Conventions: arrays are stage-major and row-major (xs[i * nx + j] is state entry j at stage i: the
 * joint positions, then at the second order the joint velocities, then the remembered control of a
 * control-change term); angles
 * in rad, positions in m, velocities in rad/s, times in s. Setters copy their input (the caller's
 * arrays may be freed afterwards) and return TK_PLANNER_OK or a negative error code, leaving the
 * planner unchanged on error. They check their data as the toolkit's Python statement does (finite
 * numbers, positive sizes, rotations, unit normals, non-negative weights), and also bound every
 * number the cost reads (x0, parameters, joint goal, reference, initial controls, obstacles, weights)
 * by |v| <= TK_PLANNER_MAGNITUDE_MAX (@MAGNITUDE_MAX@): positions in m and rad, velocities, torques
 * and square roots of weights all stay far below it, and the cost, built from up to fourth powers of
 * such numbers summed over the stages, then cannot overflow (1e24 per entry against DBL_MAX = 1.8e308);
 * beyond it the solve ended with cost = inf. On TK_PLANNER_EINVAL, tk_planner_error_message(p) names
 * the field and says why, e.g. "sqrt_w: entry 3 is -1; weights must be >= 0".
 *
 * A planner is not thread-safe; separate planners are independent (the kernels and the solver keep
 * no global state).
 *
 * Memory: tk_planner_create makes two allocations (the planner with its data and output buffers,
 * and the solver workspace), three with the coarse start (its workspace), about
 * tk_planner_bytes(N, max_iter) bytes in all; tk_planner_solve and the setters allocate nothing;
 * tk_planner_destroy frees them.
 */
#ifndef TK_PLANNER_H
#define TK_PLANNER_H

#include <stddef.h>

#include "ilqr.h" /* tk_output, TK_CONVERGED ..., TK_NQ, TK_NC, TK_NOBS, TK_DT */

#ifdef __cplusplus
extern "C" {
#endif

/* the numbers of x0 (tk_planner_set_x0, tk_planner_plan): the dynamics' state, q (kinematic) or (q, v); TK_NX
 * adds the previous control that a control-change term keeps in the state */
#define TK_NX_DYNAMICS @NX_DYNAMICS@

/* the largest magnitude of a runtime number the setters accept (see "Conventions" above) */
#define TK_PLANNER_MAGNITUDE_MAX @MAGNITUDE_MAX@

/* tk_planner_options.curvature: ILQROptions.curvature "auto", "on", "off" */
enum { TK_CURVATURE_AUTO = 0, TK_CURVATURE_ON = 1, TK_CURVATURE_OFF = 2 };

/* The status of a converged solve whose end misses its frame goal (toolkit.outcome): beside the core's
 * statuses (ilqr.h: TK_CONVERGED 0 ... TK_FAILED 4). tk_planner_solve and tk_planner_plan return it
 * where the core converged (a stationary point) but the goal frame ends more than TK_GOAL_TOLERANCE
 * (m) from its goal position, or more than TK_GOAL_ROTATION_TOLERANCE (rad) from its goal rotation;
 * tk_planner_goal_outcome gives the distance and the rows that keep it away. The same tolerances
 * as the toolkit's (toolkit.outcome.GOAL_TOLERANCE, GOAL_ROTATION_TOLERANCE). */
#define TK_GOAL_NOT_REACHED 5
#define TK_GOAL_TOLERANCE @GOAL_TOLERANCE@          /* m */
#define TK_GOAL_ROTATION_TOLERANCE @GOAL_ROTATION_TOLERANCE@ /* rad */

/* Error codes (negative; solver statuses are >= 0: TK_CONVERGED, TK_MAX_ITERATIONS,
 * TK_LINE_SEARCH_FAILED, TK_INFEASIBLE_START, TK_FAILED: no finite initial rollout, and
 * TK_GOAL_NOT_REACHED: converged, the frame goal missed). */
enum {
    TK_PLANNER_OK = 0,
    TK_PLANNER_EINVAL = -1,    /* NULL pointer, NaN/inf or a number beyond TK_PLANNER_MAGNITUDE_MAX
                                  where a number is needed, a size or weight out of range, not a
                                  rotation or a unit normal, empty window, an option outside its
                                  range (tk_planner_options); tk_planner_error_message says which */
    TK_PLANNER_ENOMEM = -2,    /* tk_planner_create: out of memory */
    TK_PLANNER_EUNSET = -3,    /* tk_planner_solve: some required data was never set */
    TK_PLANNER_ECAPACITY = -4, /* tk_planner_set_options: max_iter above the capacity given at create */
    TK_PLANNER_NOT_SOLVED = -5, /* tk_planner_status before the first successful solve */
    TK_PLANNER_ENOTSUP = -6    /* tk_planner_plan in a package that cannot plan on its own;
                                  tk_planner_set_velocity_limit in a second-order package */
};

/* Solver settings: the fields of toolkit.planner.ilqr.ILQROptions, same names, meanings, units
 * and defaults (tk_planner_default_options), generated with their ranges from the one table of
 * options (toolkit.planner.options), which also writes ILQROptions' own checks: a value is valid
 * here exactly where ILQROptions accepts it (an int is a C int there too).
 *
 * Valid values are given next to each field ("valid: ..."). Every field is checked, also those the
 * chosen constraint_mode does not use; "finite" excludes NaN and +-inf, and -0.0 counts as 0. The
 * ranges reject values that make no sense for the solver (a negative tolerance or weight, a zero
 * regularisation, a step, cut or Armijo constant outside its interval), which would otherwise show
 * only as a failed or endless solve; then mu_min <= mu0 <= mu_max.
 * tk_planner_create and tk_planner_set_options reject an invalid set (NULL / TK_PLANNER_EINVAL) and
 * then change nothing; tk_planner_options_error names the first offending field. */
typedef struct {
@OPTIONS_FIELDS@
} tk_planner_options;

/* The defaults of ILQROptions() (valid: tk_planner_options_error gives NULL for them). */
void tk_planner_default_options(tk_planner_options *opt);

/* NULL if opt is a valid option set (the ranges of tk_planner_options), else a static message naming
 * the first invalid field, e.g. "c1: must be in (0, 1)" (the field's name, then ": "). A NULL opt
 * gives "opt: NULL". Checks neither max_iter against a planner's capacity nor anything else. */
const char *tk_planner_options_error(const tk_planner_options *opt);

/* Compile-time facts of this package. */
int tk_planner_nq(void);                  /* joints */
int tk_planner_nx(void);                  /* state dimension: nq (kinematic), 2 nq (second order), + nu with
                                             a control-change term (the previous control) */
int tk_planner_nx_dynamics(void);         /* TK_NX_DYNAMICS: the numbers of x0, nx without the previous control */
int tk_planner_nu(void);                  /* control dimension (nq) */
const char *tk_planner_dynamics(void);    /* "kinematic", "acceleration" or "torque" */
int tk_planner_nc(void);                  /* clearance rows per stage */
int tk_planner_nobs(void);                /* obstacles */
int tk_planner_nparams(void);             /* runtime parameters and statement numbers (TK_NP) */
int tk_planner_nw(void);                  /* profiled running terms (columns of sqrt_w) */
const char *tk_planner_param_name(int k); /* the k-th named parameter (NULL past the last) */
int tk_planner_param_size(int k);         /* its numbers (0 past the last) */
double tk_planner_dt(void);               /* s */
int tk_planner_coarse_factor(void);       /* coarse start's grid: factor * dt (1: the package has none) */
int tk_planner_curvature_auto(void);      /* what TK_CURVATURE_AUTO means in this package: 1 on, 0 off */
double tk_planner_coarse_dt(void);        /* s: its step, T / (N / factor) of the exported problem */
const char *tk_planner_joint_name(int j); /* NULL if out of range */
const char *tk_planner_row_name(int c);   /* e.g. "shoulder_pan_joint>=lower"; NULL if out of range */

typedef struct tk_planner tk_planner;

/* A planner for horizon N (N + 1 states, N controls), with options opt (NULL: the defaults).
 * Histories are kept for up to max(opt->max_iter, 1) iterations: that is the capacity for later
 * tk_planner_set_options calls. Defaults: velocity limits = the robot model's; everything else
 * must be set before solving. Returns NULL if N < 1, opt is invalid (tk_planner_options_error), or
 * out of memory. */
tk_planner *tk_planner_create(int N, const tk_planner_options *opt);
void tk_planner_destroy(tk_planner *p);  /* NULL is allowed */
int tk_planner_horizon(const tk_planner *p);
size_t tk_planner_bytes(int N, int max_iter);  /* heap memory of a planner, bytes */

/* Why the last call on p that returned TK_PLANNER_EINVAL rejected its input: the field's name, ": ",
 * the reason (the setters, tk_planner_set_options, tk_planner_plan, tk_planner_plan_pose). "" if none
 * has; "p: NULL" for a NULL p (a NULL planner has nowhere to keep it). Kept until the next rejected
 * call on p. */
const char *tk_planner_error_message(const tk_planner *p);

/* Replace the options. TK_PLANNER_EINVAL if p or opt is NULL or opt is invalid (any field outside
 * its range in tk_planner_options; tk_planner_options_error says which), TK_PLANNER_ECAPACITY if
 * opt->max_iter exceeds the capacity; on either error the planner keeps its previous options. */
int tk_planner_set_options(tk_planner *p, const tk_planner_options *opt);

/* Copy the planner's current options into *opt. TK_PLANNER_OK, or TK_PLANNER_EINVAL if p or opt is NULL. */
int tk_planner_get_options(const tk_planner *p, tk_planner_options *opt);

/* Start state (TK_NX_DYNAMICS numbers): q0 (kinematic), (q0, v0) at the second order; with a control-change
 * term the planner's x0 (xs[0]) also holds the previous control, which this sets to the control that held
 * the arm at x0 (RNEA(q0, v0, 0) at the torque level, else 0). Finite, q0 within the robot model's
 * joint limits. A start outside the joint windows is accepted; the solve then reports
 * TK_INFEASIBLE_START. */
int tk_planner_set_x0(tk_planner *p, const double *x0);

/* All runtime parameters (tk_planner_nparams() of them, the layout of Problem.param_data: the named
 * ones first, names and sizes by tk_planner_param_name / tk_planner_param_size, then the statement's
 * numbers, Problem.statement_numbers: the square roots of the weights of the terms without a profile
 * and the finite bounds of the constraints, in the statement's order). A planner starts with the
 * exported statement's values. */
int tk_planner_set_params(tk_planner *p, const double *params);

/* One named parameter (e.g. "goal": 3 numbers, world frame, m; "R_goal": 9, a rotation row-major);
 * TK_PLANNER_EINVAL for an unknown name or a non-finite value. */
int tk_planner_set_param(tk_planner *p, const char *name, const double *value);

/* The end-effector goal (3, world frame, m): tk_planner_set_param(p, "goal", goal). */
int tk_planner_set_goal(tk_planner *p, const double *goal);

/* Joint goal of the terminal cost (nq): an IK solution of the goal (the Python Problem computes it
 * with toolkit.planner.ik.solve_ik from q0). */
int tk_planner_set_joint_goal(tk_planner *p, const double *q_goal);

/* Joint windows lower, upper (nq each). Each window is intersected with the robot model's limits
 * (as the Python Problem does); it must stay non-empty, and must be finite on the sides that have
 * a clearance row (tk_planner_row_name). A side without a row is ignored. */
int tk_planner_set_joint_windows(tk_planner *p, const double *lower, const double *upper);

/* Velocity limits (nq, > 0, +inf allowed) of a kinematic package. A finite limit is held by two rows
 * per stage, vmax_j -+ u_j >= 0 (pinned when active, tolerance tol_joint); +inf: no rows. In a
 * second-order package the velocity limits are state rows compiled into the kernels (the exported
 * problem's, which also bound the IK's travel and the initial path's velocities): TK_PLANNER_ENOTSUP. */
int tk_planner_set_velocity_limit(tk_planner *p, const double *vmax);

/* Control limit (nu, > 0, +inf allowed): |u_j| <= umax_j held by two rows per stage (pinned when
 * active, tolerance tol_joint). At the torque level the efforts (N m; default: the exported
 * problem's, the URDF's efforts or +inf without effort_limits), at the acceleration level rad/s^2
 * (default +inf: no rows); in a kinematic package the velocity limits (tk_planner_set_velocity_limit). */
int tk_planner_set_control_limit(tk_planner *p, const double *umax);

/* Obstacles (the numbers of Problem.obstacle_data, each obstacle's in turn: a sphere cx, cy, cz, r;
 * a plane nx, ny, nz, offset (unit normal); a capsule a, b, r; a box centre, half sizes, rotation
 * row-major: 15; m). Checked as toolkit.problem.shapes states them: radii and half sizes > 0, a
 * plane's normal of length 1 to @UNIT_NORMAL_TOL@, a capsule's ends @CAPSULE_LENGTH_MIN@ m apart or more, a box's
 * rotation R^T R = I to @ROTATION_TOL@ with det R > 0. */
int tk_planner_set_obstacles(tk_planner *p, const double *obstacles);

/* Profiled weights sqrt_w (N x nw, nw = tk_planner_nw()): sqrt(w profile(t_i / T)) of each profiled
 * running term at t_i = i dt (Problem.stage_weights(); for the paper's problem (sqrt w_x(t_i),
 * sqrt w_p(t_i)), w_x(t) = w_x0 (1 - t/T) + w_xmin and w_p(t) = w_p0 (t/T)^4). Not needed if nw = 0.
 * Each >= 0, a square root as the statement states it (its weights and profiles are >= 0): the cost
 * reads (sqrt_w r)^2, so a negative entry acted as its absolute value, hiding a sign error. */
int tk_planner_set_stage_weights(tk_planner *p, const double *sqrt_w);

/* Reference path tracked by the cost: x_ref ((N + 1) x nx), u_ref (N x nu). The Optimal-Adapt
 * method uses the Adapt path (toolkit.planner.adapt.adapt_path) for both; at the second order its
 * closed-loop rollout through the problem's dynamics (states (q, v) and controls). */
int tk_planner_set_reference(tk_planner *p, const double *x_ref, const double *u_ref);

/* Initial controls (N x nu): the solve starts from their rollout from x0. */
int tk_planner_set_initial_controls(tk_planner *p, const double *us_init);

/* Plan from x0 (TK_NX_DYNAMICS numbers, as tk_planner_set_x0) toward the end-effector goal (3,
 * world, m) with no outside help, as toolkit's plan(problem, method, backend="c") does for the
 * problem with that start and goal: sets x0 and the goal parameter, solves the joint goal by the
 * toolkit's IK (inside the windows, the model's limits and the travel of the horizon, clear of the
 * obstacles and the constraints, 32 seeded restarts), runs the Adapt path toward it (the reference
 * and the initial controls), resolves curvature "auto" for it, and solves. At the second order the
 * initial path is the Adapt path from q0 tracked by computed torque + PD and rolled out in closed
 * loop through the problem's dynamics from x0 = (q0, v0) (tk_closed_loop: the accelerations clipped
 * to the velocity limits and scaled into the control limit); an optimal-lqr package of a
 * second-order problem rolls out the double integrator's LQR toward (q_goal, 0) the same way. With
 * a control-change term each state of the initial path remembers the control that led to it
 * (x_ref[i + 1] ends with u_ref[i], x_ref[0] with x0's). The windows (and the obstacles, the
 * weights) must be set (tk_bundled_load sets them). In a package whose goal is a pose, the rotation
 * goal is the current value of its parameter (tk_planner_plan_pose sets both). Returns the solve's
 * status, or TK_PLANNER_ENOTSUP in a package whose joint goal is not the IK of one frame's position
 * (and rotation) (several frames' goals: Ipopt in the toolkit) or whose method is optimal-lqr on a
 * kinematic problem (the velocity LQR path is not in C). Other parameters (e.g. a state term's
 * target) keep their current values. Where no IK run reaches the goal clear of the obstacle and
 * constraint rows, the joint goal is the closest clear configuration the IK that keeps the rows
 * finds (the toolkit's Problem._ik_clear, the same iteration). It differs from the toolkit's only
 * where the toolkit's Ipopt finds a clearly closer one (a goal cost lower by 1e-4; in a problem
 * without such rows, where the windows keep the goal away, the package keeps the IK's best run)
 * (tk_planner_joint_goal_report says reached = 0). A plan that converges away from its goal (out of
 * reach, inside an obstacle) returns TK_GOAL_NOT_REACHED (tk_planner_goal_outcome). Allocates nothing. */
int tk_planner_plan(tk_planner *p, const double *x0, const double *goal);

/* tk_planner_plan toward a pose: the goal position (3) and rotation R_goal (3 x 3, row-major, a
 * rotation to 1e-9; NULL keeps the current one). TK_PLANNER_EINVAL for a rotation in a package whose
 * goal is a position. */
int tk_planner_plan_pose(tk_planner *p, const double *x0, const double *goal, const double *R_goal);

/* The last tk_planner_plan's joint goal: reached (the IK converged to 1e-6 m, and 1e-6 rad for a
 * pose), clear (of the rows), and the end effector's distance to the goal there (m). */
int tk_planner_joint_goal_report(const tk_planner *p, int *reached, int *clear, double *error_m);

/* The joint goal (nq): the last tk_planner_plan's, or the one set (tk_planner_set_joint_goal). */
const double *tk_planner_joint_goal(const tk_planner *p);

/* Solve. Returns the solver status (>= 0; TK_GOAL_NOT_REACHED where the core converged but the frame
 * goal is missed, tk_planner_goal_outcome) or TK_PLANNER_EUNSET if x0, the goal, the joint goal,
 * the windows, the stage weights, the reference, the initial controls or (nobs > 0) the obstacles
 * were never set. No heap allocation; the run time is a few ms to a few hundred ms.
 *
 * With the coarse start (options.coarse_start, a package with tk_planner_coarse_factor() = f > 1
 * and N divisible by f, N / f >= 2), the problem is first solved on the grid f * dt, as
 * toolkit.planner.methods.plan() does: reference and weights sampled at the coarse knots
 * (velocities averaged over each block of f stages), started from the initial controls averaged
 * likewise; the coarse solution, each velocity repeated over its block, is then the initial
 * controls of the solve on the package's own grid. The results below are that solve's;
 * tk_planner_coarse_output has the coarse solve's. */
int tk_planner_solve(tk_planner *p);

/* The frame goal at the end of the last solve (or plan), as toolkit.outcome reads it in Python (the
 * same CasADi expression, compiled in): *reached (1 if every goal position is within
 * TK_GOAL_TOLERANCE and every goal rotation within TK_GOAL_ROTATION_TOLERANCE at x_N),
 * *distance_m (the largest distance of a goal frame from its goal position, m; 0 without a position
 * goal), *rotation_rad (the largest angle |log(R_goal^T R)|, rad; 0 without a rotation goal), and the
 * clearance rows that keep the goal away: rows at their boundary at x_N (within 1e-3 plus their
 * tolerance of rho_b in pin mode, rho_0 in field mode) whose gradient points against the goal
 * terms' descent direction (cosine < -1e-3). Their indices (tk_planner_row_name: an obstacle row
 * "sphere3@link~obstacle0" is link sphere 3 against obstacle 0) go to rows[0 .. min(n, capacity) - 1],
 * in row order. Any output pointer may be NULL (rows then needs capacity 0). Returns n, the number of
 * blocking rows (0: none opposes the goal, e.g. a goal out of reach in free space), or
 * TK_PLANNER_NOT_SOLVED before a solve, TK_PLANNER_ENOTSUP in a package whose problem has no frame
 * goal (cost terms only), TK_PLANNER_EINVAL if p is NULL or capacity < 0. Allocates nothing. */
int tk_planner_goal_outcome(const tk_planner *p, int *reached, double *distance_m, double *rotation_rad, int *rows,
                            int capacity);

/* Results of the last solve (valid until the next solve or destroy). */
const double *tk_planner_xs(const tk_planner *p);     /* (N + 1) x nx states: joint positions (and velocities,
                                                         and the previous controls: xs[i + 1] ends with us[i]) */
const double *tk_planner_us(const tk_planner *p);     /* N x nu controls: joint velocities, accelerations or torques */
const double *tk_planner_gains(const tk_planner *p);  /* N x nu x nx feedback gains K_i */
int tk_planner_status(const tk_planner *p);           /* TK_PLANNER_NOT_SOLVED before a solve */
const char *tk_planner_status_name(int status);       /* "converged", "goal_not_reached", "max_iterations", ... */
int tk_planner_iterations(const tk_planner *p);
double tk_planner_cost(const tk_planner *p);          /* J at the returned xs, us */
double tk_planner_solve_time(const tk_planner *p);    /* s, measured inside the solver (both grids) */
/* Everything else: per-iteration histories (cost, merit, violation, step, regularisation, predicted
 * model decrease, slope of the merit along the step, penalty weight, active rows, inner solves;
 * tk_planner_iterations entries), phase timings and counters. */
const tk_output *tk_planner_output(const tk_planner *p);
/* The coarse solve of the last tk_planner_solve (its xs, us on the coarse grid, status, histories);
 * NULL if that solve had no coarse start. */
const tk_output *tk_planner_coarse_output(const tk_planner *p);

#ifdef __cplusplus
}
#endif

#endif
