/* Projected constrained iLQR (docs/method.md), the C backend of toolkit.planner.ilqr.ProjectedILQR.
 *
 * The algorithm is the NumPy reference's, step for step (same activation, targets, primal-dual
 * active set with the secant junction search and the repeated-set stop, projection, regularised
 * Riccati, model decrease, exact-penalty merit and its Armijo line search, mu schedule, stopping
 * rule), in two variants chosen by problem_config.h: TK_KINEMATIC 1, the kinematic model
 * x+ = x + dt u (A = I, B = dt I, no defect: the specialised path of the paper's problems), and
 * TK_KINEMATIC 0, any dynamics x+ = f(x, u) with the dense Jacobians A_i, B_i of the generated
 * kernels tk_dynamics / tk_dynamics_jac (torque and acceleration level: x = (q, v), TK_NX = 2 nq).
 *
 * Rows: per stage the TK_NC clearances of the problem, then the input rows of row stage i = 1..N
 * (+inf at stage 0), which act on u_{i-1} and are pinned in both modes (ProjectedILQR.rows): two
 * control-bound rows per control (the velocity limits of a kinematic problem, the efforts of a
 * torque-level one), vmax_j - u_{i-1,j} >= 0 and vmax_j + u_{i-1,j} >= 0, then the TK_NI rows
 * of the mixed constraints, rho(x_{i-1}, u_{i-1}) >= 0 (generated kernels tk_input_rows*). A joint
 * without a limit (vmax = +inf) has velocity rows that are +inf at every stage: never active, never
 * violated, no term in the merit, so the rows that matter are those of the NumPy reference (the
 * finite limits, in its order) and the limits are runtime data.
 *
 * The problem enters through the generated kernels (tk_kernels.h, tk_dynamics.h) and problem_config.h
 * (TK_NQ, TK_NX, TK_NU, TK_KINEMATIC, TK_NC, TK_NI, TK_DT, TK_P_ZERO, kernel work sizes); the horizon N
 * is a runtime value.
 *
 * Memory: tk_create(N) allocates the whole workspace in one block; tk_solve allocates nothing.
 * Matrices are row-major; trajectories stage-major (xs[i * TK_NX + j], us[i * TK_NU + j]).
 */
#ifndef TK_ILQR_H
#define TK_ILQR_H

#include <stddef.h>

#include "problem_config.h"

#ifdef __cplusplus
extern "C" {
#endif

/* TK_FAILED: no finite initial rollout (clipped nor unclipped); the result is x0 with zero controls */
enum { TK_CONVERGED = 0, TK_MAX_ITERATIONS = 1, TK_LINE_SEARCH_FAILED = 2, TK_INFEASIBLE_START = 3, TK_FAILED = 4 };
enum { TK_MODE_PIN = 0, TK_MODE_FIELD = 1 };

/* Solver settings: the fields of toolkit.planner.ilqr.ILQROptions (same meaning and defaults).
 * tol_joint is the tolerance of the velocity rows (the clearance rows' are tk_data.row_tol); w_h is
 * the initial weight of the exact penalty (the solve raises it to twice the largest multiplier of a
 * settled step). sigma_floor, tau_rd, elastic: constants of the NumPy reference (projection.SIGMA_FLOOR,
 * lq.TAU_RD, ilqr.ELASTIC: the weight of a violated row's penalty model in the LQ relative to w). */
typedef struct {
    double tol, tol_joint, w_h, w_U, mu0, mu_min, mu_max, tau_mu, tau_rank, sigma_floor, tau_rd, elastic, alpha_min,
        c1;
    int mode;              /* TK_MODE_PIN or TK_MODE_FIELD */
    int max_iter, max_inner, max_mu_increases, clip_velocity;
    int curvature;         /* 1: Q_N gets the positive part of the terminal residual's curvature
                              (linearize.convexify); ILQROptions.curvature resolved (ilqr.terminal_curvature) */
} tk_options;

/* Runtime data of the problem (borrowed pointers, read only). */
typedef struct {
    const double *x0;              /* nx: the start state (q0 for a kinematic problem, (q0, v0) otherwise) */
    const double *params;          /* TK_NP: the runtime parameters (Problem.param_data) */
    const double *q_goal;          /* nq */
    const double *lower, *upper;   /* nq: joint windows */
    const double *obstacles;       /* TK_NOBS_DATA: each obstacle's numbers (Problem.obstacle_data) */
    const double *x_ref;           /* (N + 1) * nx */
    const double *u_ref;           /* N * nu */
    const double *sqrt_w;          /* N * TK_NW: sqrt(w profile(t_i)) of the profiled running terms */
    const double *control_limit;   /* nu, +inf allowed: |u| <= it (velocity limits, or efforts) */
    const double *row_tol;         /* nc + ni: hard-violation tolerance per clearance row (rad or m),
                                      then per input row of the mixed constraints */
    const double *rho_0;           /* nc: potential-field band */
    const double *rho_b;           /* nc: pin margin */
    const double *eps_rho;         /* nc: tangent extension of the field target */
} tk_data;

/* Results (caller-owned buffers; history arrays hold max_iter entries: h_predicted and h_slope are the
 * model decrease of the step and the merit's directional derivative along it (NaN without a step),
 * h_penalty the exact-penalty weight w of the merit). */
typedef struct {
    double *xs, *us, *K;                     /* (N+1)*nx, N*nu, N*nu*nx (gains of the last accepted step) */
    double *h_cost, *h_merit, *h_violation, *h_step, *h_regularization, *h_predicted, *h_slope, *h_penalty;
    int *h_active_rows, *h_inner_solves;
    double cost;                             /* J at the returned xs, us */
    double max_violation;                    /* rows over stages 1..N, control bounds, dynamics, x_0 */
    double time_linearize, time_project, time_backward, time_forward, time_total;  /* s, clock_gettime */
    int iterations, status, active_rows;
    int n_backward, n_rollouts;              /* backward passes (incl. mu retries), line-search rollouts */
    int n_backward_stages, n_projected;      /* stages recomputed by the backward passes / re-projected */
} tk_output;

typedef struct tk_workspace tk_workspace;

/* The workspace for horizon N (one allocation); NULL if N < 1 or out of memory. */
tk_workspace *tk_create(int N);
void tk_destroy(tk_workspace *ws);
size_t tk_workspace_bytes(int N);
int tk_horizon(const tk_workspace *ws);

/* Solve from the rollout of us_init (N * nu) from x0 (the NumPy backend ignores xs_init likewise).
 * Returns the status (also in out->status). */
int tk_solve(tk_workspace *ws, const tk_options *opt, const tk_data *data, const double *us_init,
             tk_output *out);

/* J and the largest violation (Problem.cost, Problem.max_violation) of the trajectory xs
 * ((N + 1) * nx), us (N * nu) under data, with the problem's kernels; no solve. Uses the
 * workspace's scratch (a later tk_solve starts afresh). */
void tk_evaluate(tk_workspace *ws, const tk_data *data, const double *xs, const double *us, double *cost,
                 double *max_violation);

/* The closed-loop rollout of a second-order initial path (toolkit.planner.methods.closed_loop_rollout,
 * the same arithmetic): n stages from x_start (nx) of a_cmd = a_ref_i + kp (q_ref_i - q) + kd (v_ref_i - v)
 * (q_ref, v_ref, a_ref: n x nq), clipped so that |v + dt a_cmd| <= vmax; at the torque level
 * (torque = 1) u = RNEA(q, v, s a_cmd), the largest s in [0, 1] keeping |u| <= umax, else u = a_cmd;
 * then |u| <= umax and x+ = f(x, u). Writes xs ((n + 1) x nx), us (n x nu); uses the workspace's
 * kernel scratch only (any horizon n). */
void tk_closed_loop(tk_workspace *ws, int n, double dt, int torque, const double *x_start, const double *q_ref,
                    const double *v_ref, const double *a_ref, double kp, double kd, const double *vmax,
                    const double *umax, double *xs, double *us);

/* Compile-time facts, for the wrapper's consistency checks. */
int tk_config_nq(void);
int tk_config_nx(void);
int tk_config_nu(void);
int tk_config_kinematic(void);
int tk_config_nc(void);
int tk_config_ni(void);
int tk_config_nobs(void);
double tk_config_dt(void);
int tk_config_p_zero(void);

#ifdef __cplusplus
}
#endif

#endif
