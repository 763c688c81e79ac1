/* The solver core's internal header: what its files share (see ilqr.h for the API). The core is
 * split by phase, as the NumPy reference toolkit/planner/ is:
 *     workspace.c   the one allocation (tk_create) and the configuration queries
 *     linearize.c   the problem's kernels: rollout, model, cost and rows of a trial (linearize.py)
 *     active_set.c  row constants, targets, the primal-dual update, one row per input (active_set.py)
 *     projection.c  the stage constraints' nullspace projection (lq.stack_stage_constraints, projection.py)
 *     lq.c          the elastic rows' LQ blocks, Riccati backward pass, linear forward pass and
 *                   multipliers (lq.py)
 *     merit.c       merit, model decrease, second-order correction and line search (ilqr.py)
 *     l1qp.c        the elastic QP of a step (l1qp.py)
 *     ilqr.c        the solve loop (ProjectedILQR.step and solve) and the closed-loop rollout
 * Two variants, chosen at compile time by problem_config.h: TK_KINEMATIC, specialised to
 * x+ = x + dt u (A = I, B = dt I, b = 0, docs/method.md, 'The problem'), and the general one with the
 * dense A_i, B_i of the generated dynamics kernels (torque and acceleration level). Every file
 * includes this header first. */
#ifndef TK_CORE_H
#define TK_CORE_H
#define _POSIX_C_SOURCE 200112L
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "ilqr.h"
#include "constants.h"  /* TK_W_MAX, TK_QP_GAP, ...: toolkit/planner/constants.py */
#include "linalg.h"
#include "tk_dynamics.h"
#include "tk_kernels.h"

#define NX TK_NX                    /* state dimension */
#define NU TK_NU                    /* control dimension */
#define XX (TK_NX * TK_NX)
#define UU (TK_NU * TK_NU)
#define UX (TK_NU * TK_NX)          /* a gain K, a cross term P: NU x NX */
#define M TK_NQ                     /* the kinematic code's extent: there NX = NU = nq */
#define MM (TK_NQ * TK_NQ)
#define NC TK_NC
#define NCA (TK_NC > 0 ? TK_NC : 1) /* array extent when there are no clearance rows */
#define NI TK_NI                    /* input rows of the mixed constraints per stage */
#define NMIX (TK_NC + 2 * TK_NU)    /* the first mixed row, after the clearances and the control-bound rows */
#define NR (NMIX + TK_NI)           /* rows per stage: the clearances, then the input rows (ilqr.h) */
#define DT TK_DT
/* R of stage i; one copy, of stage 0, where R does not depend on the stage (TK_R_CONST, problem_config.h) */
#define STAGE_R(ws, i) ((ws)->model.R + (TK_R_CONST ? 0 : (size_t)(i) * UU))
/* P of stage i (not stored, and not read, where P is structurally zero: TK_P_ZERO) */
#define STAGE_P(ws, i) ((ws)->model.P + (TK_P_ZERO ? 0 : (size_t)(i) * UX))
/* the state cost blocks of the LQ at stage i: the model's, or their copies with the elastic rows'
 * penalty model added (elastic_lq) */
#define LQ_Q(ws, i) ((ws)->elastic.ex[i] ? (ws)->elastic.Ql + (size_t)(i) * XX : (ws)->model.Q + (size_t)(i) * XX)
#define LQ_q(ws, i) ((ws)->elastic.ex[i] ? (ws)->elastic.ql + (size_t)(i) * NX : (ws)->model.q + (size_t)(i) * NX)

/* one junction's secant sample (active_set.update_active): the junction of row c (inward = +1 at an
 * arc start, -1 at an arc end) now at position was at a, with multiplier g */
typedef struct {
    int c, inward, position, a;
    double g;
} tk_junction;

/* Active sets proposed in one step() that are remembered (ProjectedILQR.step's `seen`), as 64-bit
 * hashes: at most max_inner are needed; with max_inner above TK_MAX_SEEN the later proposals are
 * not remembered (the loop may then run on where NumPy would stop at a repeat). A hash collision
 * would end the loop early as if the set had been seen: harmless (the best re-solve is taken). */
#define TK_MAX_SEEN 1024

/* The local model (linearize.py) at the nominal xs, us: cost blocks, dynamics' Jacobians, every row
 * (rho: NR per stage, ProjectedILQR.rows) and its gradient; the mixed rows' multipliers whose
 * curvature the next model takes */
typedef struct {
    double cost;
    double *q, *Q, *r, *R, *P, qN[NX], QN[XX], CN[XX];  /* CN: the terminal residual's curvature */
    double *A, *B;  /* the dynamics' Jacobians A_i (NX x NX), B_i (NX x NU); not stored when TK_KINEMATIC */
    double *rho, *drho, *rho0;  /* rho0: the clearances at x_0 (stage 0 of every trial) */
    /* the mixed rows' gradients at stage i = 0..N-1 (rows of row stage i + 1): F = drho/dx_i, E = drho/du_i */
    double *hF, *hE;
    /* the mixed rows' multipliers (N x NI, ProjectedILQR.input_multipliers) of the last step taken,
     * whose curvature the next model takes when have_mlam, and of the step being searched */
    double *mlam, *mlam_step;
    int have_mlam;
} tk_model;

/* Elastic rows (violated at the nominal, rho < -row_tol at stages 1..N: model.elastic) enter the LQ
 * as the quadratic model of their penalty: Ql, ql (stage i < N) and QNl, qNl (stage N) are the
 * LQ's cost blocks where ex[i], exN (velocity rows are never elastic) */
typedef struct {
    int n;             /* 0 unless some violated row lies deeper than TK_ELASTIC_FLOOR (then all are elastic) */
    double w;          /* the w the copies were made with (NaN: none yet for this model) */
    double *Ql, *ql, QNl[XX], qNl[NX];
    unsigned char *ex, exN;
} tk_elastic_rows;

/* The active set (active_set.py) */
typedef struct {
    /* per row: boundary of the activation and hard-violation tolerance (ProjectedILQR.bound, row_tol) */
    double bnd[NR], rtol[NR];
    unsigned char *active, *new_active, *prev_active, *violated;
    tk_junction samples[TK_MAX_JUNCTIONS], moves[TK_MAX_JUNCTIONS];  /* secant samples (update_active) */
    int n_samples;
    uint64_t seen[TK_MAX_SEEN];  /* hashes of the active sets of the current step() */
    double *delta;  /* the rows' targets */
} tk_active_set;

/* The projection per stage (projection.py) and its scratch */
typedef struct {
    int *nrow, *rowidx, *rank, *freeidx, *supp, *nsupp;
    unsigned char *sel, *used;  /* Z is a column selection; the active rows each projection used */
    int valid;  /* projections of the current model exist (used is valid) */
    int any;    /* projections of an earlier model exist (used is valid) */
    int hi;     /* highest stage re-projected by the last project() (-1: none) */
    double *scale, *Theta, *Gamma, *Z, *pinv;
    /* scratch of one projection */
    double E[NR * NU], V[UU], sv[NU];
    double En[NCA * NX + NX * NU], nrm[NCA * NX + NX * NU + XX + UU + NX + NU];  /* the norms' inputs, work */
} tk_projection;

/* The LQ solution (lq.py): value function, policy, the linear forward pass; chg: the rows' first-order
 * change along the step (row_change); lam: holding multipliers of the active rows (lambda = -nu, 0
 * elsewhere), lam_max their largest (>= 0) */
typedef struct {
    double *S, *s, *K, *k;
    int bw_valid;                      /* S, s, K, k of the stages are those of the current projections */
    double bw_mu;                      /* ... computed with this mu */
    double *dx, *du;
    double *chg, *lam, lam_max;
} tk_lq_solution;

/* The elastic QP (elastic_qp, l1qp.py): per row the slacks s, t, multipliers lambda, nu, their
 * Newton directions, the elimination's S, T, a, b, r_p, the trial iterate; per stage the
 * Newton system's blocks, gains and step, the QP's iterate d and its gains */
typedef struct {
    double *ps, *pt, *pl, *pn, *pds, *pdt, *pdl, *pdn, *pS, *pT, *pa, *pb, *prp, *pg;
    double *ts, *tt, *tl, *tn;
    double bound;  /* no step lowers the QP's objective by more than this (its decrease along d + the duality gap) */
    double w;      /* the penalty weight of the QP being solved */
    double *Qt, *qv, *Rt, *rv, *Kn, *kn, *ddx, *ddu, *ipdx, *ipdu, *ipK, *tdx, *tdu;
    double *Pq;  /* the Newton system's cross terms: P + the mixed rows' W E F^T (TK_NI > 0 only) */
} tk_elastic_qp;

/* The line search's second-order correction of a full step (ProjectedILQR.second_order,
 * line_search): the step's policy, targets, rows and proposed rows, kept while its corrections are
 * tried; e: the rows' curvature residual, added to the elastic QP's rows while shift */
typedef struct {
    double *K, *k, *delta, *e;
    unsigned char *active, *new_active;
    int shift;
} tk_correction;

/* Timings and counts of a solve (tk_output) */
typedef struct {
    double t_lin, t_proj, t_bw, t_fw;
    int n_backward, n_rollouts, n_backward_stages, n_projected;
} tk_counters;

struct tk_workspace {
    /* the generated kernels' work vector first, at the 64-byte aligned start of the block
     * (tk_create): where it fell as the struct grew, the linearisation ran 2x slower at N = 5000 */
    double w[TK_SZ_W + 1];
    int N;
    const tk_options *opt;
    const tk_data *data;
    /* the generated kernels' arguments and integer work (their work vector w is the first member) */
    const double *arg[TK_SZ_ARG + 1];
    double *res[TK_SZ_RES + 1];
    long long iw[TK_SZ_IW + 1];
    /* the nominal trajectory and the trial of the line search, with the trial's rows */
    double *xs, *us, *xs_new, *us_new, *rho_new;
    tk_model model;
    tk_elastic_rows elastic;
    tk_active_set act;
    tk_projection proj;
    tk_lq_solution lq;
    tk_elastic_qp qp;
    tk_correction soc;
    tk_counters stats;
};

/* ------------------------------------------------------------------------------------------ */
/* the functions the core's files share                                                       */

/* External names of the core's own functions: prefixed like the public names of problem_config.h,
 * so that a second copy of the core compiled against another kernel set (the exported package's
 * coarse grid, prefix tkc_, whose problem_config.h defines TK_INTERNAL) links beside the first; and
 * hidden, so that the shared library's calls between its files are direct. */
#ifndef TK_INTERNAL
#define TK_INTERNAL(name) tk_core_##name
#endif
#if defined(__GNUC__)
#define TK_HIDDEN __attribute__((visibility("hidden")))
#else
#define TK_HIDDEN
#endif

/* linearize.c */
#define clearance_inputs TK_INTERNAL(clearance_inputs)
#define linearize TK_INTERNAL(linearize)
#define evaluate_trial TK_INTERNAL(evaluate_trial)
#define rollout TK_INTERNAL(rollout)
#define problem_max_violation TK_INTERNAL(problem_max_violation)
TK_HIDDEN void clearance_inputs(tk_workspace *ws, const double *x);
TK_HIDDEN void linearize(tk_workspace *ws);
TK_HIDDEN double evaluate_trial(tk_workspace *ws, const double *xs, const double *us);
TK_HIDDEN int rollout(tk_workspace *ws, const double *us_nom, const double *K, const double *k, double alpha, int clip);
TK_HIDDEN double problem_max_violation(tk_workspace *ws, const double *xs, const double *us, const double *rho);

/* active_set.c */
#define row_constants TK_INTERNAL(row_constants)
#define targets TK_INTERNAL(targets)
#define update_active TK_INTERNAL(update_active)
#define active_hash TK_INTERNAL(active_hash)
#define one_per_input TK_INTERNAL(one_per_input)
TK_HIDDEN void row_constants(tk_workspace *ws);
TK_HIDDEN void targets(tk_workspace *ws);
TK_HIDDEN void update_active(tk_workspace *ws);
TK_HIDDEN uint64_t active_hash(const unsigned char *a, size_t n);
TK_HIDDEN void one_per_input(const tk_workspace *ws, const unsigned char *old, unsigned char *prop);

/* projection.c */
#define stage_targets TK_INTERNAL(stage_targets)
#define project TK_INTERNAL(project)
TK_HIDDEN void stage_targets(tk_workspace *ws, int i);
TK_HIDDEN void project(tk_workspace *ws);

/* lq.c */
#define elastic_lq TK_INTERNAL(elastic_lq)
#define row_change TK_INTERNAL(row_change)
#define solve_lq TK_INTERNAL(solve_lq)
TK_HIDDEN void elastic_lq(tk_workspace *ws, double w);
TK_HIDDEN void row_change(const tk_workspace *ws, const double *dx, const double *du, double *chg_all);
TK_HIDDEN int solve_lq(tk_workspace *ws, double *mu);

/* merit.c */
#define merit TK_INTERNAL(merit)
#define violation_of TK_INTERNAL(violation_of)
#define violation TK_INTERNAL(violation)
#define tail_rate TK_INTERNAL(tail_rate)
#define feasible TK_INTERNAL(feasible)
#define elastic_depth TK_INTERNAL(elastic_depth)
#define deepens TK_INTERNAL(deepens)
#define cost_change TK_INTERNAL(cost_change)
#define model_decrease TK_INTERNAL(model_decrease)
#define line_search TK_INTERNAL(line_search)
TK_HIDDEN double merit(const tk_workspace *ws, double cost, const double *rho, double w);
TK_HIDDEN double violation_of(const tk_workspace *ws, const double *rho, int ncol);
TK_HIDDEN double violation(const tk_workspace *ws, const double *rho);
TK_HIDDEN double tail_rate(double before, double last);
TK_HIDDEN int feasible(const tk_workspace *ws, const double *rho);
TK_HIDDEN double elastic_depth(const tk_workspace *ws);
TK_HIDDEN int deepens(const tk_workspace *ws);
TK_HIDDEN void cost_change(const tk_workspace *ws, double *linear_out, double *quadratic_out);
TK_HIDDEN void model_decrease(const tk_workspace *ws, double w, double *pred, double *slope);
TK_HIDDEN int line_search(tk_workspace *ws, double phi, double slope, double w, int elastic, double mu,
                          double *alpha_out, double *phi_out, double *cost_out);

/* l1qp.c */
#define elastic_qp TK_INTERNAL(elastic_qp)
TK_HIDDEN int elastic_qp(tk_workspace *ws, double w, double mu, double *lam_max);

/* ------------------------------------------------------------------------------------------ */
/* small helpers, inline in every file                                                        */

static inline double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* max(0, v) with NumPy's NaN propagation (np.maximum) */
static inline double pos_part(double v) { return v > 0.0 ? v : (v <= 0.0 ? 0.0 : v); }

/* active_set.khatib_potential (eta = 1) of a clearance row c at rho */
static inline double khatib_potential(const tk_workspace *ws, int c, double rho)
{
    const double r0 = ws->data->rho_0[c], eps = ws->data->eps_rho[c];
    const double rr = rho > eps ? rho : eps;
    return rho < r0 ? 0.5 * (1.0 / rr - 1.0 / r0) * (1.0 / rr - 1.0 / r0) : 0.0;
}

/* active_set.khatib_slope (eta = 1): dU/drho, 0 outside the band and below the floor */
static inline double khatib_slope(const tk_workspace *ws, int c, double rho)
{
    const double r0 = ws->data->rho_0[c], eps = ws->data->eps_rho[c];
    const double rr = rho > eps ? rho : eps;
    return rho < r0 && rho >= eps ? -(1.0 / rr - 1.0 / r0) / (rr * rr) : 0.0;
}

/* model.elastic: clearance row c of stage i >= 1 is violated at the nominal (velocity rows, which
 * bound u_{i-1} alone, are always pinned) */
#define ELASTIC(ws, i, c) ((ws)->elastic.n && (i) > 0 && (c) < NC && (ws)->model.rho[(size_t)(i) * NR + (c)] < -(ws)->act.rtol[c])

/* ------------------------------------------------------------------------------------------ */
/* the dynamics: x+ = x + dt u (TK_KINEMATIC: A = I, B = dt I, b = 0) or the generated tk_dynamics  */
/* with the model's dense A_i, B_i. TK_KINEMATIC is a constant: the compiler keeps one branch.      */

/* x+ = f(x, u) */
static inline void dynamics_step(tk_workspace *ws, const double *x, const double *u, double *xn)
{
    if (TK_KINEMATIC) {
        for (int a = 0; a < NX; ++a) xn[a] = x[a] + DT * u[a];
    } else {
        ws->arg[0] = x;
        ws->arg[1] = u;
        ws->res[0] = xn;
        tk_dynamics(ws->arg, ws->res, ws->iw, ws->w, 0);
    }
}

/* dx_{i+1} = A_i dx_i + B_i du_i (dx + dt du) */
static inline void propagate(const tk_workspace *ws, int i, const double *x, const double *u, double *xn)
{
    if (TK_KINEMATIC) {
        for (int a = 0; a < NX; ++a) xn[a] = x[a] + DT * u[a];
        return;
    }
    const double *A = ws->model.A + (size_t)i * XX, *B = ws->model.B + (size_t)i * NX * NU;
    for (int a = 0; a < NX; ++a) {
        double t = 0.0, v = 0.0;
        for (int b = 0; b < NX; ++b) t += A[a * NX + b] * x[b];
        for (int b = 0; b < NU; ++b) v += B[a * NU + b] * u[b];
        xn[a] = t + v;
    }
}

/* Products with A_i and B_i, in the order the dense code sums them (each term added to init, or to
 * 0.0 without one) and, when TK_KINEMATIC, the products with I and dt I they reduce to, as the
 * kinematic code always wrote them (no term of an exact zero added) */

/* out = init + X Y (m x n; X: m x k, Y: k x n; init NULL: none), each term added in turn */
static inline void dense_times(const double *X, int m, int k, const double *Y, int n, const double *init, double *out)
{
    for (int a = 0; a < m; ++a)
        for (int b = 0; b < n; ++b) {
            double t = init ? init[a * n + b] : 0.0;
            for (int c = 0; c < k; ++c) t += X[a * k + c] * Y[c * n + b];
            out[a * n + b] = t;
        }
}

/* out = init + Y^T X (m x n; Y: k x m, X: k x n; init NULL: none), each term added in turn */
static inline void dense_transpose_times(const double *Y, int k, int m, const double *X, int n, const double *init,
                                         double *out)
{
    for (int a = 0; a < m; ++a)
        for (int b = 0; b < n; ++b) {
            double t = init ? init[a * n + b] : 0.0;
            for (int c = 0; c < k; ++c) t += Y[c * m + a] * X[c * n + b];
            out[a * n + b] = t;
        }
}

/* out = init + B_i^T X (NU x n; X: NX x n; init NULL: none): init + dt X */
static inline void Bt_times(const tk_workspace *ws, int i, const double *X, int n, const double *init, double *out)
{
    if (TK_KINEMATIC)
        for (int a = 0; a < NU * n; ++a) out[a] = init ? init[a] + DT * X[a] : DT * X[a];
    else
        dense_transpose_times(ws->model.B + (size_t)i * NX * NU, NX, NU, X, n, init, out);
}

/* out = init + X B_i (m x NU; X: m x NX): init + X dt */
static inline void times_B(const tk_workspace *ws, int i, const double *X, int m, const double *init, double *out)
{
    if (TK_KINEMATIC)
        for (int a = 0; a < m * NU; ++a) out[a] = init ? init[a] + X[a] * DT : X[a] * DT;
    else
        dense_times(X, m, NX, ws->model.B + (size_t)i * NX * NU, NU, init, out);
}

/* out = init + X A_i (m x NX; X: m x NX): init + X */
static inline void times_A(const tk_workspace *ws, int i, const double *X, int m, const double *init, double *out)
{
    if (TK_KINEMATIC)
        for (int a = 0; a < m * NX; ++a) out[a] = init ? init[a] + X[a] : X[a];
    else
        dense_times(X, m, NX, ws->model.A + (size_t)i * XX, NX, init, out);
}

/* out = A_i^T X (NX x n; X: NX x n): X */
static inline void At_times(const tk_workspace *ws, int i, const double *X, int n, double *out)
{
    if (TK_KINEMATIC)
        memcpy(out, X, sizeof(double) * (size_t)(NX * n));
    else
        dense_transpose_times(ws->model.A + (size_t)i * XX, NX, NX, X, n, NULL, out);
}

/* out = c B_i, a row c of C_{i+1} moved onto u_i (lq.stack_stage_constraints' C B): dt c */
static inline void row_times_B(const tk_workspace *ws, int i, const double *c, double *out)
{
    if (TK_KINEMATIC) {
        for (int a = 0; a < NU; ++a) out[a] = c[a] * DT;
        return;
    }
    const double *B = ws->model.B + (size_t)i * NX * NU;
    for (int a = 0; a < NU; ++a) out[a] = 0.0;
    for (int j = 0; j < NX; ++j) {
        const double cj = c[j];
        if (cj == 0.0) continue;  /* a window row has one entry */
        for (int a = 0; a < NU; ++a) out[a] += cj * B[j * NU + a];
    }
}

#endif
