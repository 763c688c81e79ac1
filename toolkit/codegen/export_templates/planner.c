/* planner.c -- the API of planner.h over the solver core (ilqr.h). Exported by toolkit.codegen.export. */
#include "planner.h"

#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "planner_config.h" /* row structure, model limits, default options, names */

#define NQ TK_NQ
#define NX TK_NX /* the state: q (kinematic), (q, v) at the second order, then u_prev of a control-change term */
#define NXD TK_NX_DYNAMICS /* x0: the dynamics' state, NX without u_prev */
#define MEMORY (NX > NXD)
#define NU TK_NU /* the control: q' (kinematic), q'' or tau at the second order */
#define SECOND_ORDER TK_PLANNER_SECOND_ORDER
#define NCA (TK_NC > 0 ? TK_NC : 1)
#define NOBSA (TK_NOBS_DATA > 0 ? TK_NOBS_DATA : 1)
#define NPA (TK_NP > 0 ? TK_NP : 1)
#define NW TK_NW /* columns of sqrt_w: the profiled running terms */
#define COARSE TK_PLANNER_COARSE_FACTOR

typedef struct tkc_workspace tkc_workspace_t; /* the coarse grid's workspace (opaque) */

#if COARSE > 1
/* the solver core compiled against the coarse grid's kernels (src/coarse: names tkc_) */
tkc_workspace_t *tkc_create(int N);
void tkc_destroy(tkc_workspace_t *ws);
size_t tkc_workspace_bytes(int N);
int tkc_solve(tkc_workspace_t *ws, const tk_options *opt, const tk_data *data, const double *us_init, tk_output *out);
#endif
#if COARSE > 1 && !TK_KINEMATIC
#error "the coarse start prolongs paths of x+ = x + dt u: a second-order package has none, nor one with u_prev"
#endif
#if MEMORY && TK_PLANNER_TORQUE
#include "tk_dynamics.h" /* tk_rnea: the holding torque of x0 */
#endif

enum { SET_X0 = 1, SET_PARAMS = 2, SET_QGOAL = 4, SET_WINDOWS = 8, SET_OBSTACLES = 16, SET_WEIGHTS = 32,
       SET_REFERENCE = 64, SET_INITIAL = 128 };
/* the parameters start at the statement's values (tk_param_defaults): setting them is optional */
#define SET_REQUIRED (SET_X0 | SET_QGOAL | SET_WINDOWS | SET_REFERENCE | SET_INITIAL | (NW > 0 ? SET_WEIGHTS : 0) \
                      | (TK_NOBS > 0 ? SET_OBSTACLES : 0))

struct tk_planner {
    int N, capacity, status;
    unsigned set;
    tk_workspace *ws;
    tk_planner_options popt;
    tk_options opt;
    tk_data data;
    tk_output out;
    /* vmax: the velocity limits (a kinematic problem's control limit; at the second order the IK's travel
     * and the initial path's clip, the rows |v| <= vmax being compiled into the kernels); umax: the
     * control limit of a second-order problem (the efforts at the torque level) */
    double x0[NX], params[NPA], q_goal[NQ], lower[NQ], upper[NQ], vmax[NQ], umax[NU], obstacles[NOBSA];
    double row_tol[NCA + TK_NI], rho_0[NCA], rho_b[NCA], eps_rho[NCA]; /* row_tol: the clearances, then the mixed rows */
    double *x_ref, *u_ref, *sqrt_w, *us_init; /* in the same block, after the struct */
    /* the coarse start: Nc = N / COARSE stages (0: none), its workspace, data and results */
    int Nc, coarse_done;
    tkc_workspace_t *cws;
    tk_data cdata;
    tk_output cout;
    double *cx_ref, *cu_ref, *csqrt_w, *cus_init, *us_start; /* us_start: the prolonged solution (N x nq) */
    int curvature_auto;                 /* "auto" resolved: for the bundled problem, or by tk_planner_plan */
    double *taus;                       /* tk_planner_plan: the Adapt path's torques (N x nq) */
    double *path_q, *path_v, *v_ref, *a_ref; /* second order: the Adapt path ((N + 1) x nq, N x nq) and the
                                                closed loop's reference velocities, accelerations (N x nq);
                                                kinematic with u_prev: path_q, the Adapt path of q */
    int goal_reached, goal_clear;       /* tk_planner_plan: the joint goal's report */
    double goal_error;
    char error[160];                    /* tk_planner_error_message: why data were last rejected */
    /* the outcome of the last solve (check_goal): the frame goal reached, its misses, the blocking rows */
    int outcome_reached, n_blocking, blocking[NCA];
    double outcome_distance, outcome_rotation;
};

static void check_goal(tk_planner *p);

void tk_planner_default_options(tk_planner_options *opt)
{
    if (opt) *opt = tk_default_options;
}

int tk_planner_nq(void) { return TK_NQ; }
int tk_planner_nx(void) { return TK_NX; }
int tk_planner_nx_dynamics(void) { return TK_NX_DYNAMICS; }
int tk_planner_nu(void) { return TK_NU; }
const char *tk_planner_dynamics(void) { return TK_PLANNER_DYNAMICS_NAME; }
int tk_planner_nc(void) { return TK_NC; }
int tk_planner_nobs(void) { return TK_NOBS; }
int tk_planner_nparams(void) { return TK_NP; }
int tk_planner_nw(void) { return TK_NW; }
const char *tk_planner_param_name(int k) { return k >= 0 && k < TK_PLANNER_NPARAMS ? tk_param_names[k] : NULL; }
int tk_planner_param_size(int k)
{
    return k >= 0 && k < TK_PLANNER_NPARAMS ? tk_param_offsets[k + 1] - tk_param_offsets[k] : 0;
}
double tk_planner_dt(void) { return TK_DT; }
int tk_planner_coarse_factor(void) { return COARSE; }
int tk_planner_curvature_auto(void) { return TK_PLANNER_CURVATURE_AUTO; }
double tk_planner_coarse_dt(void) { return TK_PLANNER_COARSE_DT; }
const char *tk_planner_joint_name(int j) { return j >= 0 && j < TK_NQ ? tk_joint_names[j] : NULL; }
const char *tk_planner_row_name(int c) { return c >= 0 && c < TK_NC ? tk_row_names[c] : NULL; }

/* -- memory: one block, the struct then the arrays (at 64-byte multiples from the start) ------ */

typedef struct {
    size_t off;
} layout_t;

static size_t take(layout_t *l, size_t bytes)
{
    size_t off = (l->off + 63) & ~(size_t)63;
    l->off = off + bytes;
    return off;
}

/* the arrays of one solve: its data (reference, weights, initial controls) and its output */
typedef struct {
    size_t x_ref, u_ref, sqrt_w, us_init, xs, us, K, h[8], hi[2];
} solve_offsets_t;

typedef struct {
    solve_offsets_t fine, coarse;
    size_t us_start, taus, path_q, path_v, v_ref, a_ref, total;
} offsets_t;

static solve_offsets_t solve_offsets(layout_t *l, int N, int capacity)
{
    const size_t N1 = (size_t)N + 1, Nn = (size_t)N, d = sizeof(double), H = (size_t)capacity;
    solve_offsets_t o;
    o.x_ref = take(l, N1 * NX * d);
    o.u_ref = take(l, Nn * NU * d);
    o.sqrt_w = take(l, Nn * (NW > 0 ? NW : 1) * d);
    o.us_init = take(l, Nn * NU * d);
    o.xs = take(l, N1 * NX * d);
    o.us = take(l, Nn * NU * d);
    o.K = take(l, Nn * NU * NX * d);
    for (int k = 0; k < 8; ++k) o.h[k] = take(l, H * d);
    for (int k = 0; k < 2; ++k) o.hi[k] = take(l, H * sizeof(int));
    return o;
}

/* stages of the coarse grid for horizon N (0: no coarse start) */
static int coarse_horizon(int N) { return COARSE > 1 && N % COARSE == 0 && N / COARSE >= 2 ? N / COARSE : 0; }

static offsets_t offsets(int N, int capacity)
{
    layout_t l = {sizeof(struct tk_planner)};
    offsets_t o;
    o.fine = solve_offsets(&l, N, capacity);
    const int Nc = coarse_horizon(N);
    if (Nc) {
        o.coarse = solve_offsets(&l, Nc, capacity);
        o.us_start = take(&l, (size_t)N * NQ * sizeof(double));
    }
    o.taus = take(&l, (size_t)N * NQ * sizeof(double));
    if (SECOND_ORDER || MEMORY) o.path_q = take(&l, ((size_t)N + 1) * NQ * sizeof(double));
    if (SECOND_ORDER) {
        o.path_v = take(&l, (size_t)N * NQ * sizeof(double));
        o.v_ref = take(&l, (size_t)N * NQ * sizeof(double));
        o.a_ref = take(&l, (size_t)N * NQ * sizeof(double));
    }
    o.total = l.off;
    return o;
}

static void bind_output(tk_output *out, char *base, const solve_offsets_t *o)
{
    out->xs = (double *)(base + o->xs);
    out->us = (double *)(base + o->us);
    out->K = (double *)(base + o->K);
    double **h[8] = {&out->h_cost, &out->h_merit, &out->h_violation, &out->h_step, &out->h_regularization,
                     &out->h_predicted, &out->h_slope, &out->h_penalty};
    for (int k = 0; k < 8; ++k) *h[k] = (double *)(base + o->h[k]);
    out->h_active_rows = (int *)(base + o->hi[0]);
    out->h_inner_solves = (int *)(base + o->hi[1]);
}

static int capacity_of(const tk_planner_options *opt) { return opt->max_iter > 1 ? opt->max_iter : 1; }

/* The ranges documented in planner.h (planner_config.h: generated from toolkit.planner.options),
 * field by field in the struct's order, then the relations. NULL: valid. */
const char *tk_planner_options_error(const tk_planner_options *o)
{
    if (!o) return "opt: NULL";
    return tk_options_range_error(o);
}

size_t tk_planner_bytes(int N, int max_iter)
{
    if (N < 1) return 0;
    size_t bytes = offsets(N, max_iter > 1 ? max_iter : 1).total + tk_workspace_bytes(N);
#if COARSE > 1
    if (coarse_horizon(N)) bytes += tkc_workspace_bytes(coarse_horizon(N));
#endif
    return bytes;
}

static void apply_options(tk_planner *p, const tk_planner_options *o)
{
    p->popt = *o;
    p->opt.tol = o->tol;
    p->opt.tol_joint = o->tol_joint;
    p->opt.w_h = o->w_h;
    p->opt.w_U = o->w_U;
    p->opt.mu0 = o->mu0;
    p->opt.mu_min = o->mu_min;
    p->opt.mu_max = o->mu_max;
    p->opt.tau_mu = o->tau_mu;
    p->opt.tau_rank = o->tau_rank;
    p->opt.sigma_floor = o->sigma_floor;
    p->opt.tau_rd = o->tau_rd;
    p->opt.elastic = TK_PLANNER_ELASTIC;
    p->opt.alpha_min = o->alpha_min;
    p->opt.c1 = o->c1;
    p->opt.mode = o->constraint_mode;
    p->opt.max_iter = o->max_iter;
    p->opt.max_inner = o->max_inner;
    p->opt.max_mu_increases = o->max_mu_increases;
    p->opt.clip_velocity = o->clip_velocity != 0;
    p->opt.curvature = o->curvature == TK_CURVATURE_AUTO ? p->curvature_auto : o->curvature == TK_CURVATURE_ON;
    /* per-row tolerances and bands, as ProjectedILQR.__init__ */
    for (int c = 0; c < TK_NC; ++c) {
        const int joint = tk_row_joint[c] >= 0;
        p->row_tol[c] = joint ? o->tol_joint : o->tol_obstacle;
        p->rho_0[c] = joint ? o->rho_0_joint : o->rho_0_obstacle;
        p->rho_b[c] = o->rho_b;
        p->eps_rho[c] = p->rho_0[c] / 10;
    }
    for (int k = 0; k < TK_NI; ++k) p->row_tol[TK_NC + k] = o->tol_obstacle; /* ilqr.input_row_tolerances */
}

tk_planner *tk_planner_create(int N, const tk_planner_options *opt)
{
    if (N < 1) return NULL;
    if (!opt) opt = &tk_default_options;
    if (tk_planner_options_error(opt)) return NULL;
    const int capacity = capacity_of(opt);
    const offsets_t o = offsets(N, capacity);
    char *block = calloc(1, o.total);
    if (!block) return NULL;
    tk_planner *p = (tk_planner *)block;
    char *base = block; /* offsets from the block start (calloc memory is aligned for any type) */
    p->ws = tk_create(N);
    if (!p->ws) {
        free(block);
        return NULL;
    }
    p->N = N;
    p->capacity = capacity;
    p->status = TK_PLANNER_NOT_SOLVED;
    p->x_ref = (double *)(base + o.fine.x_ref);
    p->u_ref = (double *)(base + o.fine.u_ref);
    p->sqrt_w = (double *)(base + o.fine.sqrt_w);
    p->us_init = (double *)(base + o.fine.us_init);
    p->taus = (double *)(base + o.taus);
    if (SECOND_ORDER || MEMORY) p->path_q = (double *)(base + o.path_q);
    if (SECOND_ORDER) {
        p->path_v = (double *)(base + o.path_v);
        p->v_ref = (double *)(base + o.v_ref);
        p->a_ref = (double *)(base + o.a_ref);
    }
    p->curvature_auto = TK_PLANNER_CURVATURE_AUTO;
    bind_output(&p->out, base, &o.fine);
    p->Nc = coarse_horizon(N);
#if COARSE > 1
    if (p->Nc) {
        p->cws = tkc_create(p->Nc);
        if (!p->cws) {
            tk_destroy(p->ws);
            free(block);
            return NULL;
        }
        p->cx_ref = (double *)(base + o.coarse.x_ref);
        p->cu_ref = (double *)(base + o.coarse.u_ref);
        p->csqrt_w = (double *)(base + o.coarse.sqrt_w);
        p->cus_init = (double *)(base + o.coarse.us_init);
        p->us_start = (double *)(base + o.us_start);
        bind_output(&p->cout, base, &o.coarse);
    }
#endif
#if SECOND_ORDER
    for (int j = 0; j < NQ; ++j) p->vmax[j] = tk_problem_velocity_limit[j];
    for (int j = 0; j < NU; ++j) p->umax[j] = tk_problem_control_limit[j];
#else
    for (int j = 0; j < NQ; ++j) p->vmax[j] = tk_model_velocity_limit[j];
#endif
    for (int k = 0; k < TK_NP; ++k) p->params[k] = tk_param_defaults[k];
    p->data.x0 = p->x0;
    p->data.params = p->params;
    p->data.q_goal = p->q_goal;
    p->data.lower = p->lower;
    p->data.upper = p->upper;
    p->data.obstacles = p->obstacles;
    p->data.x_ref = p->x_ref;
    p->data.u_ref = p->u_ref;
    p->data.sqrt_w = p->sqrt_w;
    p->data.control_limit = SECOND_ORDER ? p->umax : p->vmax;
    p->data.row_tol = p->row_tol;
    p->data.rho_0 = p->rho_0;
    p->data.rho_b = p->rho_b;
    p->data.eps_rho = p->eps_rho;
    p->cdata = p->data; /* the coarse grid's: the same except the reference and the weights */
    p->cdata.x_ref = p->cx_ref;
    p->cdata.u_ref = p->cu_ref;
    p->cdata.sqrt_w = p->csqrt_w;
    apply_options(p, opt);
    return p;
}

void tk_planner_destroy(tk_planner *p)
{
    if (!p) return;
    tk_destroy(p->ws);
#if COARSE > 1
    tkc_destroy(p->cws);
#endif
    free(p);
}

int tk_planner_horizon(const tk_planner *p) { return p ? p->N : 0; }

/* The message of tk_planner_error_message: a rejected call writes it, and changes nothing else */
const char *tk_planner_error_message(const tk_planner *p) { return p ? p->error : "p: NULL"; }

static int reject(tk_planner *p, const char *format, ...)
{
    va_list args;
    va_start(args, format);
    vsnprintf(p->error, sizeof p->error, format, args);
    va_end(args);
    return TK_PLANNER_EINVAL;
}

int tk_planner_set_options(tk_planner *p, const tk_planner_options *opt)
{
    if (!p) return TK_PLANNER_EINVAL;
    const char *why = tk_planner_options_error(opt);
    if (why) return reject(p, "%s", why);
    if (opt->max_iter > p->capacity) return TK_PLANNER_ECAPACITY;
    apply_options(p, opt); /* only now: an invalid set changes nothing */
    return TK_PLANNER_OK;
}

int tk_planner_get_options(const tk_planner *p, tk_planner_options *opt)
{
    if (!p || !opt) return TK_PLANNER_EINVAL;
    *opt = p->popt;
    return TK_PLANNER_OK;
}

/* -- data ------------------------------------------------------------------------------------- */

/* The checks of the runtime data, one per kind, as the Python statement checks the same data
 * (toolkit.checks, toolkit.problem.shapes, Problem): every setter that takes a kind calls its check
 * before it copies anything, so a rejected call leaves the planner as it was (but for the message
 * of tk_planner_error_message).
 * Each check returns TK_PLANNER_OK, or TK_PLANNER_EINVAL with the message naming the field. */

/* a runtime number the cost or the rows read (a position, a goal, a reference, a control): finite
 * and within +-TK_PLANNER_MAGNITUDE_MAX, where the cost and its model cannot overflow */
static int bounded(double v) { return fabs(v) <= TK_PLANNER_MAGNITUDE_MAX; } /* NaN fails, +-inf too */

/* numbers (n of them, not NULL): each bounded */
static int check_numbers(tk_planner *p, const char *field, const double *v, size_t n)
{
    if (!v && n) return reject(p, "%s: NULL", field);
    for (size_t k = 0; k < n; ++k)
        if (!bounded(v[k]))
            return reject(p, "%s: entry %zu is %g; must be finite and within +-%g", field, k, v[k],
                          TK_PLANNER_MAGNITUDE_MAX);
    return TK_PLANNER_OK;
}

/* checks.rotation: R^T R = I to TK_PLANNER_ROTATION_TOL (numpy.allclose: atol, and its rtol 1e-5 on
 * the diagonal), det R > 0; R row-major */
static int is_rotation(const double *R)
{
    for (int a = 0; a < 3; ++a)
        for (int b = 0; b < 3; ++b) {
            double v = 0.0;
            for (int k = 0; k < 3; ++k) v += R[3 * k + a] * R[3 * k + b];
            if (!(fabs(v - (a == b)) <= TK_PLANNER_ROTATION_TOL + 1e-5 * (a == b))) return 0;
        }
    const double det = R[0] * (R[4] * R[8] - R[5] * R[7]) - R[1] * (R[3] * R[8] - R[5] * R[6])
                       + R[2] * (R[3] * R[7] - R[4] * R[6]);
    return det > 0;
}

static int check_rotation(tk_planner *p, const char *field, const double *R)
{
    const int e = check_numbers(p, field, R, 9);
    if (e) return e;
    if (!is_rotation(R)) return reject(p, "%s: must be a rotation matrix (R^T R = I to %g, det R = +1)", field,
                                       TK_PLANNER_ROTATION_TOL);
    return TK_PLANNER_OK;
}

/* the runtime parameters params[at, at + n) of parameter k: bounded numbers, a rotation goal a rotation
 * (terms.ee_orientation) */
static int check_param(tk_planner *p, int k, const double *value)
{
    const int n = tk_param_offsets[k + 1] - tk_param_offsets[k];
    if (tk_param_rotation[k]) return check_rotation(p, tk_param_names[k], value);
    return check_numbers(p, tk_param_names[k], value, (size_t)n);
}

/* the start (TK_NX_DYNAMICS numbers): bounded, q0 within the robot model's joint limits (Problem) */
static int check_start(tk_planner *p, const double *x0)
{
    const int e = check_numbers(p, "x0", x0, NXD);
    if (e) return e;
    for (int j = 0; j < NQ; ++j) /* the configuration q0 = x0[0 .. nq) */
        if (!(x0[j] >= tk_model_lower[j] && x0[j] <= tk_model_upper[j]))
            return reject(p, "x0: %s = %g is outside the joint limits [%g, %g]", tk_joint_names[j], x0[j],
                          tk_model_lower[j], tk_model_upper[j]);
    return TK_PLANNER_OK;
}

/* weights (the profiled sqrt_w): bounded and >= 0 (Problem: weights and profile factors >= 0) */
static int check_weights(tk_planner *p, const char *field, const double *v, size_t n)
{
    const int e = check_numbers(p, field, v, n);
    if (e) return e;
    for (size_t k = 0; k < n; ++k)
        if (v[k] < 0.0) return reject(p, "%s: entry %zu is %g; weights must be >= 0", field, k, v[k]);
    return TK_PLANNER_OK;
}

/* a length of a shape (a radius, a half size): bounded and > 0 */
static int positive_length(double v) { return bounded(v) && v > 0.0; }

/* the obstacles' numbers, each shape as toolkit.problem.shapes states it: bounded numbers; a sphere's
 * and a capsule's radius > 0, a capsule's ends apart; a plane's normal a unit vector (the statement
 * normalises it, the kernels read it as given); a box's half sizes > 0 and its rotation a rotation */
static int check_obstacles(tk_planner *p, const double *v)
{
    const int e = check_numbers(p, "obstacles", v, (size_t)TK_NOBS_DATA);
    if (e) return e;
    for (int k = 0; k < TK_NOBS; ++k) {
        const double *d = v + tk_obstacle_offset[k];
        switch (tk_obstacle_kind[k]) {
        case TK_SHAPE_SPHERE:
            if (!positive_length(d[3])) return reject(p, "obstacles: sphere %d: radius %g must be > 0", k, d[3]);
            break;
        case TK_SHAPE_PLANE: {
            const double length = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
            if (!(fabs(length - 1.0) <= TK_PLANNER_UNIT_NORMAL_TOL))
                return reject(p, "obstacles: plane %d: normal (%g, %g, %g) must be a unit vector (to %g)", k, d[0],
                              d[1], d[2], TK_PLANNER_UNIT_NORMAL_TOL);
            break;
        }
        case TK_SHAPE_CAPSULE: {
            const double ab[3] = {d[3] - d[0], d[4] - d[1], d[5] - d[2]};
            if (!(sqrt(ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]) >= TK_PLANNER_CAPSULE_LENGTH_MIN))
                return reject(p, "obstacles: capsule %d: a and b must differ (by %g m)", k, TK_PLANNER_CAPSULE_LENGTH_MIN);
            if (!positive_length(d[6])) return reject(p, "obstacles: capsule %d: radius %g must be > 0", k, d[6]);
            break;
        }
        case TK_SHAPE_BOX:
            for (int a = 0; a < 3; ++a)
                if (!positive_length(d[3 + a]))
                    return reject(p, "obstacles: box %d: half size %d is %g; must be > 0", k, a, d[3 + a]);
            if (!is_rotation(d + 6))
                return reject(p, "obstacles: box %d: rotation must be a rotation matrix (R^T R = I to %g, det R = +1)",
                              k, TK_PLANNER_ROTATION_TOL);
            break;
        }
    }
    return TK_PLANNER_OK;
}

/* Problem.previous_control_at_start: u_prev at x0 is the control that held the arm there, so that the
 * first stage's change is what the plan adds to it (counted from 0, the term charged holding the arm up) */
static void previous_control_at_start(tk_planner *p)
{
#if MEMORY && TK_PLANNER_TORQUE
    const double zero[NQ] = {0.0};
    const casadi_real *arg[TK_PLANNER_RNEA_SZ_ARG] = {p->x0, p->x0 + NQ, zero};
    casadi_real *res[TK_PLANNER_RNEA_SZ_RES] = {p->x0 + NXD};
    casadi_int iw[TK_PLANNER_RNEA_SZ_IW > 0 ? TK_PLANNER_RNEA_SZ_IW : 1];
    casadi_real w[TK_PLANNER_RNEA_SZ_W > 0 ? TK_PLANNER_RNEA_SZ_W : 1];
    tk_rnea(arg, res, iw, w, 0);
#else
    for (int j = NXD; j < NX; ++j) p->x0[j] = 0.0;
#endif
}

int tk_planner_set_x0(tk_planner *p, const double *x0)
{
    if (!p) return TK_PLANNER_EINVAL;
    const int e = check_start(p, x0);
    if (e) return e;
    memcpy(p->x0, x0, NXD * sizeof(double));
    previous_control_at_start(p);
    p->set |= SET_X0;
    return TK_PLANNER_OK;
}

int tk_planner_set_params(tk_planner *p, const double *params)
{
    if (!p) return TK_PLANNER_EINVAL;
    if (TK_NP > 0) {
        if (!params) return reject(p, "params: NULL");
        for (int k = 0; k < TK_PLANNER_NPARAMS; ++k) {
            const int e = check_param(p, k, params + tk_param_offsets[k]);
            if (e) return e;
        }
        memcpy(p->params, params, TK_NP * sizeof(double));
    }
    p->set |= SET_PARAMS;
    return TK_PLANNER_OK;
}

int tk_planner_set_param(tk_planner *p, const char *name, const double *value)
{
    if (!p) return TK_PLANNER_EINVAL;
    if (!name) return reject(p, "name: NULL");
    for (int k = 0; k < TK_PLANNER_NPARAMS; ++k)
        if (strcmp(name, tk_param_names[k]) == 0) {
            const int e = check_param(p, k, value);
            if (e) return e;
            const int at = tk_param_offsets[k], n = tk_param_offsets[k + 1] - at;
            memcpy(p->params + at, value, (size_t)n * sizeof(double));
            p->set |= SET_PARAMS;
            return TK_PLANNER_OK;
        }
    return reject(p, "name: no parameter \"%.80s\"", name);
}

int tk_planner_set_goal(tk_planner *p, const double *goal)
{
    return tk_planner_set_param(p, "goal", goal);
}

int tk_planner_set_joint_goal(tk_planner *p, const double *q_goal)
{
    if (!p) return TK_PLANNER_EINVAL;
    const int e = check_numbers(p, "q_goal", q_goal, NQ);
    if (e) return e;
    memcpy(p->q_goal, q_goal, sizeof p->q_goal);
    p->set |= SET_QGOAL;
    return TK_PLANNER_OK;
}

int tk_planner_set_joint_windows(tk_planner *p, const double *lower, const double *upper)
{
    if (!p) return TK_PLANNER_EINVAL;
    if (!lower || !upper) return reject(p, "%s: NULL", lower ? "upper" : "lower");
    double lo[NQ], hi[NQ];
    for (int j = 0; j < NQ; ++j) {
        if (isnan(lower[j]) || isnan(upper[j])) return reject(p, "windows: %s has NaN", tk_joint_names[j]);
        lo[j] = lower[j] > tk_window_lower[j] ? lower[j] : tk_window_lower[j]; /* Problem._windows */
        hi[j] = upper[j] < tk_window_upper[j] ? upper[j] : tk_window_upper[j];
        if (!(lo[j] < hi[j]))
            return reject(p, "windows: %s: empty within the model's limits [%g, %g]", tk_joint_names[j],
                          tk_window_lower[j], tk_window_upper[j]);
    }
    for (int c = 0; c < TK_NC; ++c) {
        const int j = tk_row_joint[c];
        if (j >= 0 && !isfinite(tk_row_side[c] < 0 ? lo[j] : hi[j]))
            return reject(p, "windows: %s must be finite (it has a row)", tk_row_names[c]);
    }
    memcpy(p->lower, lo, sizeof lo);
    memcpy(p->upper, hi, sizeof hi);
    p->set |= SET_WINDOWS;
    return TK_PLANNER_OK;
}

/* a limit of |u| (velocity or control): > 0, +inf allowed (no rows) */
static int check_limits(tk_planner *p, const char *field, const double *v, int n)
{
    if (!v) return reject(p, "%s: NULL", field);
    for (int j = 0; j < n; ++j)
        if (!(v[j] > 0.0)) return reject(p, "%s: entry %d is %g; must be > 0 (+inf: no limit)", field, j, v[j]);
    return TK_PLANNER_OK;
}

int tk_planner_set_velocity_limit(tk_planner *p, const double *vmax)
{
    if (!p) return TK_PLANNER_EINVAL;
    if (SECOND_ORDER) return TK_PLANNER_ENOTSUP; /* state rows, compiled into the kernels */
    const int e = check_limits(p, "vmax", vmax, NQ);
    if (e) return e;
    memcpy(p->vmax, vmax, sizeof p->vmax);
    return TK_PLANNER_OK;
}

int tk_planner_set_control_limit(tk_planner *p, const double *umax)
{
    if (!SECOND_ORDER) return tk_planner_set_velocity_limit(p, umax); /* the control is the velocity */
    if (!p) return TK_PLANNER_EINVAL;
    const int e = check_limits(p, "umax", umax, NU);
    if (e) return e;
    memcpy(p->umax, umax, sizeof p->umax);
    return TK_PLANNER_OK;
}

int tk_planner_set_obstacles(tk_planner *p, const double *obstacles)
{
    if (!p) return TK_PLANNER_EINVAL;
    if (TK_NOBS > 0) {
        const int e = check_obstacles(p, obstacles);
        if (e) return e;
        memcpy(p->obstacles, obstacles, (size_t)TK_NOBS_DATA * sizeof(double));
    }
    p->set |= SET_OBSTACLES;
    return TK_PLANNER_OK;
}

int tk_planner_set_stage_weights(tk_planner *p, const double *sqrt_w)
{
    if (!p) return TK_PLANNER_EINVAL;
    if (NW > 0) {
        const int e = check_weights(p, "sqrt_w", sqrt_w, (size_t)p->N * NW);
        if (e) return e;
        memcpy(p->sqrt_w, sqrt_w, (size_t)p->N * NW * sizeof(double));
    }
    p->set |= SET_WEIGHTS;
    return TK_PLANNER_OK;
}

int tk_planner_set_reference(tk_planner *p, const double *x_ref, const double *u_ref)
{
    if (!p) return TK_PLANNER_EINVAL;
    const size_t nx = ((size_t)p->N + 1) * NX, nu = (size_t)p->N * NU;
    int e = check_numbers(p, "x_ref", x_ref, nx);
    if (!e) e = check_numbers(p, "u_ref", u_ref, nu);
    if (e) return e;
    memcpy(p->x_ref, x_ref, nx * sizeof(double));
    memcpy(p->u_ref, u_ref, nu * sizeof(double));
    p->set |= SET_REFERENCE;
    return TK_PLANNER_OK;
}

int tk_planner_set_initial_controls(tk_planner *p, const double *us_init)
{
    if (!p) return TK_PLANNER_EINVAL;
    const int e = check_numbers(p, "us_init", us_init, (size_t)p->N * NU);
    if (e) return e;
    memcpy(p->us_init, us_init, (size_t)p->N * NU * sizeof(double));
    p->set |= SET_INITIAL;
    return TK_PLANNER_OK;
}

/* -- solve and results -------------------------------------------------------------------------- */

#if COARSE > 1
/* the mean of us over block i of COARSE stages, joint j (numpy's mean: the sum in order, then / COARSE) */
static double block_mean(const double *us, int i, int j)
{
    double sum = us[(size_t)i * COARSE * NQ + j];
    for (int k = 1; k < COARSE; ++k) sum += us[((size_t)i * COARSE + k) * NQ + j];
    return sum / COARSE;
}

/* coarse.restrict and Problem.coarsened: positions and weights at the coarse knots, velocities
 * (reference and initial controls) averaged over each block */
static void restrict_to_coarse(tk_planner *p)
{
    const int Nc = p->Nc;
    for (int i = 0; i <= Nc; ++i)
        memcpy(p->cx_ref + (size_t)i * NQ, p->x_ref + (size_t)i * COARSE * NQ, NQ * sizeof(double));
    for (int i = 0; i < Nc; ++i) {
        for (int k = 0; k < NW; ++k) p->csqrt_w[(size_t)i * NW + k] = p->sqrt_w[(size_t)i * COARSE * NW + k];
        for (int j = 0; j < NQ; ++j) {
            p->cu_ref[(size_t)i * NQ + j] = block_mean(p->u_ref, i, j);
            p->cus_init[(size_t)i * NQ + j] = block_mean(p->us_init, i, j);
        }
    }
}
#endif

int tk_planner_solve(tk_planner *p)
{
    if (!p) return TK_PLANNER_EINVAL;
    if ((p->set & SET_REQUIRED) != SET_REQUIRED) return TK_PLANNER_EUNSET;
    const double *us_init = p->us_init;
    p->coarse_done = 0;
#if COARSE > 1
    if (p->Nc && p->popt.coarse_start) { /* plan()'s coarse start (toolkit.planner.coarse) */
        restrict_to_coarse(p);
        tkc_solve(p->cws, &p->opt, &p->cdata, p->cus_init, &p->cout);
        for (int i = 0; i < p->N; ++i) /* coarse.prolong: each velocity held over its block */
            memcpy(p->us_start + (size_t)i * NQ, p->cout.us + (size_t)(i / COARSE) * NQ, NQ * sizeof(double));
        us_init = p->us_start;
        p->coarse_done = 1;
    }
#endif
    p->status = tk_solve(p->ws, &p->opt, &p->data, us_init, &p->out);
    check_goal(p);
    return p->status;
}

/* -- planning toward a new goal: the joint goal (IK) and the Adapt path, in C ------------------- */

#if TK_PLANNER_PLANS
#include "adapt.h"
#include "tk_robot.h"
#include "tk_robot_sizes.h"

#define TK_PI 3.141592653589793 /* numpy.pi */

typedef int (*robot_kernel)(const casadi_real **arg, casadi_real **res, casadi_int *iw, casadi_real *w, int mem);

/* one call of a tk_robot kernel, its work arrays on the stack */
static void robot_call(robot_kernel f, const double *const *in, int n_in, double *const *out, int n_out)
{
    const casadi_real *arg[TK_ROBOT_SZ_ARG > 0 ? TK_ROBOT_SZ_ARG : 1];
    casadi_real *res[TK_ROBOT_SZ_RES > 0 ? TK_ROBOT_SZ_RES : 1];
    casadi_int iw[TK_ROBOT_SZ_IW > 0 ? TK_ROBOT_SZ_IW : 1];
    casadi_real w[TK_ROBOT_SZ_W > 0 ? TK_ROBOT_SZ_W : 1];
    for (int k = 0; k < n_in; ++k) arg[k] = in[k];
    for (int k = 0; k < n_out; ++k) res[k] = out[k];
    f(arg, res, iw, w, 0);
}

#define NE TK_IK_ROWS /* the task error's rows: 3 (a position), 6 (a pose: position, then s log(R_goal^T R)) */
#define NR TK_IK_NROWS /* the obstacle and constraint rows, which the IK of Problem._ik_clear keeps */
#define NRA (NR > 0 ? NR : 1)
#define NEX (NE + NR) /* the task error's rows in that IK: the task's, then the rows' violations */

typedef struct {
    double q[NQ], p[3], e[NEX], J[NEX * NQ]; /* ne rows in use (NE, or NEX keeping the rows); J row-major: J[NQ r + c] */
    double error, rotation_error, residual;  /* |p_goal - p| (m), |log(R_goal^T R)| (rad), |e| */
    int converged, accepted;
} ik_run;

/* solve_ik's evaluate: e = (p_goal - p, -s r), J = (dp/dq, s dr/dq), r = log(R_goal^T R(q)); with
 * row_scale > 0 (ik._with_rows) also the rows' violations, e = row_scale max(0, -rho), J = row_scale
 * drho/dq on the violated rows (0 elsewhere) */
static void ik_evaluate(const tk_planner *p, ik_run *s, const double *p_goal, const double *R_goal, double row_scale)
{
    double Jc[3 * NQ]; /* the kernels' Jacobians, column-major (CasADi's): Jc[r + 3 c] */
    const double *in[2] = {s->q, R_goal};
    double *out[4] = {s->p, Jc, NULL, NULL};
#if NE == 6
    double r[3], Jr[3 * NQ];
    out[2] = r, out[3] = Jr;
    robot_call(tk_robot_ik, in, 2, out, 4);
    for (int k = 0; k < 3; ++k) {
        s->e[3 + k] = -TK_IK_ROTATION_SCALE * r[k];
        for (int j = 0; j < NQ; ++j) s->J[NQ * (3 + k) + j] = TK_IK_ROTATION_SCALE * Jr[k + 3 * j];
    }
    s->rotation_error = sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]);
#else
    (void)R_goal;
    robot_call(tk_robot_ik, in, 1, out, 2);
    s->rotation_error = 0.0;
#endif
    for (int k = 0; k < 3; ++k) {
        s->e[k] = p_goal[k] - s->p[k];
        for (int j = 0; j < NQ; ++j) s->J[NQ * k + j] = Jc[k + 3 * j];
    }
    s->error = sqrt(s->e[0] * s->e[0] + s->e[1] * s->e[1] + s->e[2] * s->e[2]);
    const int ne = row_scale > 0.0 ? NEX : NE;
#if NR > 0
    if (row_scale > 0.0) {
        double rho[NRA], drho[NRA * NQ]; /* drho column-major: drho[r + NR c] */
        const double *in_rows[5] = {s->q, p->lower, p->upper, p->obstacles, p->params};
        double *out_rows[2] = {rho, drho};
        robot_call(tk_robot_rows, in_rows, 5, out_rows, 2);
        for (int r = 0; r < NR; ++r) {
            const int violated = rho[r] < 0.0;
            s->e[NE + r] = violated ? -row_scale * rho[r] : 0.0;
            for (int j = 0; j < NQ; ++j) s->J[NQ * (NE + r) + j] = violated ? row_scale * drho[r + NR * j] : 0.0;
        }
    }
#else
    (void)p;
#endif
    double ss = 0.0;
    for (int k = 0; k < ne; ++k) ss += s->e[k] * s->e[k];
    s->residual = sqrt(ss);
}

static int ik_reached(const ik_run *s) { return s->error < TK_IK_TOL && s->rotation_error < TK_IK_TOL; }

/* A X = B for an n x n A (row-major) and B (n x nq, row-major, overwritten by X): Gaussian
 * elimination with partial pivoting (numpy.linalg.solve, LAPACK gesv) */
static void solve_task(int n, double *A, double *B)
{
    for (int j = 0; j < n; ++j) {
        int piv = j;
        for (int i = j + 1; i < n; ++i)
            if (fabs(A[n * i + j]) > fabs(A[n * piv + j])) piv = i;
        if (piv != j) {
            for (int k = 0; k < n; ++k) { const double t = A[n * j + k]; A[n * j + k] = A[n * piv + k]; A[n * piv + k] = t; }
            for (int k = 0; k < NQ; ++k) { const double t = B[NQ * j + k]; B[NQ * j + k] = B[NQ * piv + k]; B[NQ * piv + k] = t; }
        }
        for (int i = j + 1; i < n; ++i) {
            const double l = A[n * i + j] / A[n * j + j];
            for (int k = j; k < n; ++k) A[n * i + k] -= l * A[n * j + k];
            for (int k = 0; k < NQ; ++k) B[NQ * i + k] -= l * B[NQ * j + k];
        }
    }
    for (int j = n - 1; j >= 0; --j)
        for (int k = 0; k < NQ; ++k) {
            double v = B[NQ * j + k];
            for (int i = j + 1; i < n; ++i) v -= A[n * j + i] * B[NQ * i + k];
            B[NQ * j + k] = v / A[n * j + j];
        }
}

/* One Levenberg-Marquardt run of toolkit.planner.ik._iterate (respect_limits) from s->q with the nullspace
 * gain pull; row_scale > 0: the rows' violations in the task error (ik._with_rows) */
static void ik_iterate(const tk_planner *p, ik_run *s, const double *p_goal, const double *R_goal,
                       const double *q_start, const double *lower, const double *upper, double pull, double row_scale)
{
    const int ne = row_scale > 0.0 ? NEX : NE;
    ik_run trial;
    ik_evaluate(p, s, p_goal, R_goal, row_scale);
    double mu = 1.0;
    int iterations = 0, stalled = 0;
    for (;;) {
        if (ik_reached(s) || iterations >= TK_IK_MAX_ITER) break;
        ++iterations;
        const double lam2 = TK_IK_DAMPING * TK_IK_DAMPING + 0.5 * mu * s->residual * s->residual;
        const double k_pull = s->residual >= TK_IK_POLISH ? pull : 0.0;
        unsigned char free_[NQ];
        double dq[NQ], X[NEX * NQ], Jf[NEX * NQ]; /* X = A^-1 Jf, Jf row-major */
        for (int j = 0; j < NQ; ++j) free_[j] = 1;
        for (int pass = 0; pass < NQ + 1; ++pass) {
            double A[NEX * NEX];
            for (int r = 0; r < ne; ++r)
                for (int j = 0; j < NQ; ++j) Jf[NQ * r + j] = free_[j] ? s->J[NQ * r + j] : 0.0;
            for (int r = 0; r < ne; ++r)
                for (int c = 0; c < ne; ++c) {
                    double v = 0.0;
                    for (int j = 0; j < NQ; ++j) v += Jf[NQ * r + j] * Jf[NQ * c + j];
                    A[ne * r + c] = v + (r == c ? lam2 : 0.0);
                }
            memcpy(X, Jf, (size_t)ne * NQ * sizeof(double));
            solve_task(ne, A, X);
            for (int j = 0; j < NQ; ++j) {
                double v = 0.0;
                for (int r = 0; r < ne; ++r) v += X[NQ * r + j] * s->e[r];
                dq[j] = v;
            }
            if (k_pull) { /* dq += k_pull (r - Jf^T (X r)), r the pull toward q_start over the free joints */
                double rr[NQ], xr[NEX];
                for (int j = 0; j < NQ; ++j) rr[j] = free_[j] ? q_start[j] - s->q[j] : 0.0;
                for (int r = 0; r < ne; ++r) {
                    xr[r] = 0.0;
                    for (int j = 0; j < NQ; ++j) xr[r] += X[NQ * r + j] * rr[j];
                }
                for (int j = 0; j < NQ; ++j) {
                    double v = 0.0;
                    for (int r = 0; r < ne; ++r) v += Jf[NQ * r + j] * xr[r];
                    dq[j] += k_pull * (rr[j] - v);
                }
            }
            int pushed = 0;
            for (int j = 0; j < NQ; ++j)
                if (free_[j] && ((s->q[j] <= lower[j] && dq[j] < 0) || (s->q[j] >= upper[j] && dq[j] > 0))) {
                    free_[j] = 0;
                    pushed = 1;
                }
            if (!pushed) break;
        }
        for (int j = 0; j < NQ; ++j) {
            const double v = s->q[j] + dq[j];
            trial.q[j] = v < lower[j] ? lower[j] : (v > upper[j] ? upper[j] : v);
        }
        ik_evaluate(p, &trial, p_goal, R_goal, row_scale);
        if (trial.residual < s->residual) {
            stalled = s->residual - trial.residual <= 1e-10 + 1e-9 * s->residual ? stalled + 1 : 0;
            *s = trial;
            mu = mu / 3.0 > 1e-3 ? mu / 3.0 : 1e-3;
            if (stalled >= 3) break;
        } else {
            mu *= 10.0;
            if (mu > 1e8) break;
        }
    }
    s->converged = ik_reached(s);
}

/* Problem._clear: every obstacle and constraint row >= -tol at q */
static int ik_clear(const tk_planner *p, const double *q, double tol)
{
#if TK_NC > 0
    double rho[TK_NC];
    const double *in[5] = {q, p->lower, p->upper, p->obstacles, p->params};
    double *out[1] = {rho};
    robot_call(tk_robot_clear, in, 5, out, 1);
    for (int c = 0; c < TK_NC; ++c)
        if (tk_row_joint[c] < 0 && !(rho[c] >= -tol)) return 0;
#else
    (void)p, (void)q, (void)tol;
#endif
    return 1;
}

/* solve_ik's run from s->q: the iteration (with keep_rows, one per stage of ik.ROW_WEIGHTS, each from the
 * last one's q), then unwound, then tested clear */
static void ik_run_from(const tk_planner *p, ik_run *s, const double *p_goal, const double *R_goal,
                        const double *q_start, const double *lower, const double *upper, int keep_rows)
{
    if (keep_rows) /* the pull in the first stage alone (solve_ik: at the boundary it is all that is left) */
        for (int k = 0; k < TK_IK_NSTAGES; ++k)
            ik_iterate(p, s, p_goal, R_goal, q_start, lower, upper, k ? 0.0 : TK_IK_PULL, sqrt(tk_ik_row_weights[k]));
    else
        ik_iterate(p, s, p_goal, R_goal, q_start, lower, upper, TK_IK_PULL, 0.0);
    for (int j = 0; j < NQ; ++j) /* ik.unwind: continuous joints at the equivalent angle nearest q_start */
        if (tk_robot_continuous[j]) { /* inside the bounds: one turn less if the nearest is outside */
            double k = nearbyint((s->q[j] - q_start[j]) / (2 * TK_PI)); /* numpy.round: half to even */
            const double wrapped = s->q[j] - 2 * TK_PI * k;
            if (!(wrapped >= lower[j] && wrapped <= upper[j])) k -= (k > 0) - (k < 0);
            s->q[j] -= 2 * TK_PI * k;
        }
    s->accepted = ik_clear(p, s->q, 0.0);
}

/* solve_ik's rank with nearest=True: a run that reaches the goal clear of the rows by its distance
 * |q - q_start|, ahead of the others by (not accepted, |e|) */
static double ik_distance(const ik_run *s, const double *q_start)
{
    double ss = 0.0;
    for (int j = 0; j < NQ; ++j) ss += (s->q[j] - q_start[j]) * (s->q[j] - q_start[j]);
    return sqrt(ss);
}

static int ik_better(const ik_run *a, const ik_run *b, const double *q_start)
{
    const int a_done = a->accepted && a->converged, b_done = b->accepted && b->converged;
    if (a_done || b_done) return a_done && (!b_done || ik_distance(a, q_start) < ik_distance(b, q_start));
    return (!a->accepted) < (!b->accepted) || ((!a->accepted) == (!b->accepted) && a->residual < b->residual);
}

int tk_planner_plan(tk_planner *p, const double *x0, const double *goal)
{
    return tk_planner_plan_pose(p, x0, goal, NULL);
}

int tk_planner_plan_pose(tk_planner *p, const double *x0, const double *goal, const double *R_goal)
{
    if (!p) return TK_PLANNER_EINVAL;
    if (!(p->set & SET_WINDOWS)) return TK_PLANNER_EUNSET;
    double g[3], R[9];
    int e = check_numbers(p, "goal", goal, 3);
    if (e) return e;
    memcpy(g, goal, sizeof g);
#if TK_PLAN_ROTATION_OFFSET >= 0
    if (R_goal) {
        if ((e = check_rotation(p, "R_goal", R_goal))) return e;
        memcpy(R, R_goal, sizeof R);
    }
#else
    if (R_goal) return reject(p, "R_goal: the package's goal is a position"); /* no rotation to set */
    (void)R;
#endif
    e = tk_planner_set_x0(p, x0);
    if (e) return e;
    const double *q0 = p->x0; /* the start configuration: x0's first nq entries */
    memcpy(p->params + TK_PLAN_GOAL_OFFSET, g, sizeof g);
#if TK_PLAN_ROTATION_OFFSET >= 0
    if (R_goal) memcpy(p->params + TK_PLAN_ROTATION_OFFSET, R, sizeof R);
    const double *R_plan = p->params + TK_PLAN_ROTATION_OFFSET;
#else
    const double *R_plan = NULL;
#endif
    /* Problem.joint_goal: bounds = the windows (widened to x0) within the travel of the horizon */
    const double T = p->N * TK_DT;
    double lower[NQ], upper[NQ], lo[NQ], up[NQ];
    for (int j = 0; j < NQ; ++j) {
        const double travel = p->vmax[j] * T;
        lower[j] = p->lower[j] < q0[j] ? p->lower[j] : q0[j];
        upper[j] = p->upper[j] > q0[j] ? p->upper[j] : q0[j];
        if (q0[j] - travel > lower[j]) lower[j] = q0[j] - travel;
        if (q0[j] + travel < upper[j]) upper[j] = q0[j] + travel;
        lo[j] = isfinite(lower[j]) ? lower[j] : q0[j] - TK_PI; /* the restarts' draws */
        up[j] = isfinite(upper[j]) ? upper[j] : q0[j] + TK_PI;
    }
    ik_run best, trial;
    for (int j = 0; j < NQ; ++j) best.q[j] = q0[j] < lower[j] ? lower[j] : (q0[j] > upper[j] ? upper[j] : q0[j]);
    ik_run_from(p, &best, g, R_plan, q0, lower, upper, 0);
    const int first_done = best.converged && best.accepted; /* else every restart, the nearest success kept */
    for (int k = 0; k < TK_IK_RESTARTS && !first_done; ++k) {
        for (int j = 0; j < NQ; ++j) trial.q[j] = lo[j] + (up[j] - lo[j]) * tk_ik_uniform[NQ * k + j];
        ik_run_from(p, &trial, g, R_plan, q0, lower, upper, 0);
        if (ik_better(&trial, &best, q0)) best = trial;
    }
    int reached = best.converged, clear = best.accepted;
    double error = best.error;
#if NR > 0
    if (!(reached && clear)) {
        /* Problem.joint_goal: no run reaches the goal clear of the rows (every run that nears it enters an
         * obstacle, and the best clear run is one stalled far away: a folded arm at its limits). The run
         * from x0 that keeps the rows (Problem._ik_clear: their violations in the task error) gives the
         * closest clear configuration; it is taken if clear (to 1e-6) and the IK's is not, or if
         * clearly closer (the goal cost, a relative 1e-6: the same point found twice keeps the IK's).
         * The toolkit then also runs Ipopt, taken only where clearly closer still (KEPT_ROWS_MARGIN) */
        ik_run kept;
        for (int j = 0; j < NQ; ++j) kept.q[j] = q0[j] < lower[j] ? lower[j] : (q0[j] > upper[j] ? upper[j] : q0[j]);
        ik_run_from(p, &kept, g, R_plan, q0, lower, upper, 1);
        double cost_kept = 0.0, cost_best = 0.0; /* sum w 1/2 |r|^2 of the goal terms, up to w / 2: |e|^2 */
        for (int k = 0; k < NE; ++k) cost_kept += kept.e[k] * kept.e[k], cost_best += best.e[k] * best.e[k];
        if (ik_clear(p, kept.q, 1e-6) && (!clear || cost_kept < (1 - 1e-6) * cost_best)) {
            best = kept;
            reached = kept.converged, clear = 1, error = kept.error;
        }
    }
#endif
    p->goal_reached = reached;
    p->goal_clear = clear;
    p->goal_error = error;
    memcpy(p->q_goal, best.q, sizeof p->q_goal);
    p->set |= SET_QGOAL | SET_PARAMS;
    /* ilqr.terminal_curvature, "auto": on where the joint goal is not reached, or only outside the rows */
    p->curvature_auto = !(reached && clear);
    apply_options(p, &p->popt);
#if TK_PLAN_LQR
    /* Optimal-LQR at the second order: the double integrator's LQR toward (q_goal, 0), a PD on a
     * reference at rest there (methods._second_order_leg), rolled out in closed loop */
    for (int i = 0; i < p->N; ++i) {
        memcpy(p->path_q + (size_t)i * NQ, p->q_goal, sizeof p->q_goal);
        for (int j = 0; j < NQ; ++j) p->v_ref[(size_t)i * NQ + j] = p->a_ref[(size_t)i * NQ + j] = 0.0;
    }
#else
    /* the Adapt path (adapt.adapt_path with AdaptGains.for_robot(robot, x0)): the reference and the start */
    double m[NQ], gamma[NQ], decay[NQ], gain_in[NQ], scratch[3 * NQ];
    const double *in[1] = {q0};
    double *out[1] = {m};
    robot_call(tk_robot_mass, in, 1, out, 1);
    for (int j = 0; j < NQ; ++j) {
        const double drive = tk_adapt_usable[j] ? tk_model_effort[j] / tk_model_velocity_limit[j]
                                                : m[j] / TK_ADAPT_FALLBACK_TAU_V;
        const double d_hat = tk_model_damping[j] > drive ? tk_model_damping[j] : drive;
        const double m_hat = m[j] > TK_ADAPT_TAU_MIN * d_hat ? m[j] : TK_ADAPT_TAU_MIN * d_hat;
        gamma[j] = TK_ADAPT_RATE * d_hat;
        decay[j] = 1.0 - TK_DT * d_hat / m_hat;
        gain_in[j] = TK_DT / m_hat;
        if (!(decay[j] > -1.0)) return TK_PLANNER_EINVAL; /* the estimated model unstable at this dt */
    }
#if SECOND_ORDER
    tk_adapt_path(p->N, NQ, TK_DT, q0, p->q_goal, gamma, decay, gain_in, tk_model_effort, NULL, p->path_q,
                  p->path_v, p->taus, scratch);
    /* methods._second_order_leg: tracked by computed torque + PD, q_ref = the path's positions q_i,
     * v_ref = its velocities (v0, then v_1 ...), a_ref = their differences / dt (numpy.diff / dt) */
    for (int i = 0; i < p->N; ++i)
        for (int j = 0; j < NQ; ++j) {
            const double v = i ? p->path_v[(size_t)(i - 1) * NQ + j] : p->x0[NQ + j];
            p->v_ref[(size_t)i * NQ + j] = v;
            p->a_ref[(size_t)i * NQ + j] = (p->path_v[(size_t)i * NQ + j] - v) / TK_DT;
        }
#else
    /* methods.initial_path: the model's velocity clipped where the limits set are below the model's */
    double v_max[NQ];
    int tight = 0;
    for (int j = 0; j < NQ; ++j) {
        tight |= p->vmax[j] < tk_model_velocity_limit[j];
        v_max[j] = p->vmax[j] < tk_model_velocity_limit[j] ? p->vmax[j] : INFINITY;
    }
    tk_adapt_path(p->N, NQ, TK_DT, q0, p->q_goal, gamma, decay, gain_in, tk_model_effort, tight ? v_max : NULL,
                  MEMORY ? p->path_q : p->x_ref, p->u_ref, p->taus, scratch);
#if MEMORY
    /* methods.initial_path: the Adapt path is one of q alone; each state then remembers the control
     * that led to it, as the problem's dynamics do (u_prev+ = u) */
    for (int i = 0; i <= p->N; ++i) {
        memcpy(p->x_ref + (size_t)i * NX, p->path_q + (size_t)i * NQ, NQ * sizeof(double));
        memcpy(p->x_ref + (size_t)i * NX + NQ, i ? p->u_ref + (size_t)(i - 1) * NU : p->x0 + NQ, NU * sizeof(double));
    }
#endif
#endif
#endif
#if SECOND_ORDER
    /* the initial path: a trajectory of the problem's dynamics (methods.closed_loop_rollout, in the core:
     * tk_closed_loop), the accelerations clipped to the velocity limits and scaled into the control limit */
    tk_closed_loop(p->ws, p->N, TK_DT, TK_PLANNER_TORQUE, p->x0, p->path_q, p->v_ref, p->a_ref, TK_PLAN_KP,
                   TK_PLAN_KD, p->vmax, p->umax, p->x_ref, p->u_ref);
#endif
    memcpy(p->us_init, p->u_ref, (size_t)p->N * NU * sizeof(double));
    p->set |= SET_REFERENCE | SET_INITIAL;
    return tk_planner_solve(p);
}

int tk_planner_joint_goal_report(const tk_planner *p, int *reached, int *clear, double *error_m)
{
    if (!p) return TK_PLANNER_EINVAL;
    if (reached) *reached = p->goal_reached;
    if (clear) *clear = p->goal_clear;
    if (error_m) *error_m = p->goal_error;
    return TK_PLANNER_OK;
}
#else
int tk_planner_plan(tk_planner *p, const double *x0, const double *goal)
{
    (void)p, (void)x0, (void)goal;
    return TK_PLANNER_ENOTSUP;
}

int tk_planner_plan_pose(tk_planner *p, const double *x0, const double *goal, const double *R_goal)
{
    (void)p, (void)x0, (void)goal, (void)R_goal;
    return TK_PLANNER_ENOTSUP;
}

int tk_planner_joint_goal_report(const tk_planner *p, int *reached, int *clear, double *error_m)
{
    (void)p, (void)reached, (void)clear, (void)error_m;
    return TK_PLANNER_ENOTSUP;
}
#endif

/* -- the outcome: the frame goal at the end of the solve (toolkit.outcome) ---------------------- */

#if TK_GOAL_CHECK
#include "tk_robot.h"
#include "tk_robot_sizes.h"

/* outcome.goal_outcome: the kernel tk_robot_goal_check (Problem.goal_check) at x_N, and a converged
 * solve that misses the goal becomes TK_GOAL_NOT_REACHED (outcome.classify) */
static void check_goal(tk_planner *p)
{
    double position[TK_GOAL_NPOSITION > 0 ? TK_GOAL_NPOSITION : 1], rotation[TK_GOAL_NROTATION > 0 ? TK_GOAL_NROTATION : 1];
    double rho[NCA], cosine[NCA];
    const casadi_real *arg[TK_ROBOT_SZ_ARG > 0 ? TK_ROBOT_SZ_ARG : 1];
    casadi_real *res[TK_ROBOT_SZ_RES > 0 ? TK_ROBOT_SZ_RES : 1];
    casadi_int iw[TK_ROBOT_SZ_IW > 0 ? TK_ROBOT_SZ_IW : 1];
    casadi_real w[TK_ROBOT_SZ_W > 0 ? TK_ROBOT_SZ_W : 1];
    arg[0] = p->out.xs + (size_t)p->N * NX, arg[1] = p->lower, arg[2] = p->upper, arg[3] = p->obstacles;
    arg[4] = p->params;
    res[0] = TK_GOAL_NPOSITION ? position : NULL, res[1] = TK_GOAL_NROTATION ? rotation : NULL;
    res[2] = TK_NC ? rho : NULL, res[3] = TK_NC ? cosine : NULL;
    tk_robot_goal_check(arg, res, iw, w, 0);
    p->outcome_distance = p->outcome_rotation = 0.0;
    for (int k = 0; k < TK_GOAL_NPOSITION; ++k) /* numpy's max: a NaN (a failed solve's state) stays */
        if (isnan(position[k]) || position[k] > p->outcome_distance) p->outcome_distance = position[k];
    for (int k = 0; k < TK_GOAL_NROTATION; ++k)
        if (isnan(rotation[k]) || rotation[k] > p->outcome_rotation) p->outcome_rotation = rotation[k];
    p->n_blocking = 0;
    for (int c = 0; c < TK_NC; ++c) { /* outcome.row_bands: the activation boundary + tolerance + band */
        const double boundary = p->popt.constraint_mode == TK_MODE_PIN ? p->rho_b[c] : p->rho_0[c];
        if (rho[c] <= boundary + p->row_tol[c] + TK_GOAL_ACTIVE_BAND && cosine[c] < -TK_GOAL_OPPOSING_COSINE)
            p->blocking[p->n_blocking++] = c;
    }
    p->outcome_reached = p->outcome_distance <= TK_GOAL_TOLERANCE && p->outcome_rotation <= TK_GOAL_ROTATION_TOLERANCE;
    if (p->status == TK_CONVERGED && !p->outcome_reached) p->status = TK_GOAL_NOT_REACHED;
}

int tk_planner_goal_outcome(const tk_planner *p, int *reached, double *distance_m, double *rotation_rad, int *rows,
                            int capacity)
{
    if (!p || capacity < 0 || (!rows && capacity > 0)) return TK_PLANNER_EINVAL;
    if (p->status < 0) return TK_PLANNER_NOT_SOLVED;
    if (reached) *reached = p->outcome_reached;
    if (distance_m) *distance_m = p->outcome_distance;
    if (rotation_rad) *rotation_rad = p->outcome_rotation;
    for (int k = 0; k < p->n_blocking && k < capacity; ++k) rows[k] = p->blocking[k];
    return p->n_blocking;
}
#else
static void check_goal(tk_planner *p) { (void)p; } /* no frame goal: nothing to reach */

int tk_planner_goal_outcome(const tk_planner *p, int *reached, double *distance_m, double *rotation_rad, int *rows,
                            int capacity)
{
    (void)reached, (void)distance_m, (void)rotation_rad, (void)rows;
    if (!p || capacity < 0 || (!rows && capacity > 0)) return TK_PLANNER_EINVAL;
    return p->status < 0 ? TK_PLANNER_NOT_SOLVED : TK_PLANNER_ENOTSUP;
}
#endif

const double *tk_planner_xs(const tk_planner *p) { return p ? p->out.xs : NULL; }
const double *tk_planner_joint_goal(const tk_planner *p) { return p ? p->q_goal : NULL; }
const double *tk_planner_us(const tk_planner *p) { return p ? p->out.us : NULL; }
const double *tk_planner_gains(const tk_planner *p) { return p ? p->out.K : NULL; }
int tk_planner_status(const tk_planner *p) { return p ? p->status : TK_PLANNER_EINVAL; }
int tk_planner_iterations(const tk_planner *p) { return p && p->status >= 0 ? p->out.iterations : 0; }
double tk_planner_cost(const tk_planner *p) { return p && p->status >= 0 ? p->out.cost : NAN; }
double tk_planner_solve_time(const tk_planner *p)
{
    if (!p || p->status < 0) return NAN;
    return p->out.time_total + (p->coarse_done ? p->cout.time_total : 0.0);
}
const tk_output *tk_planner_output(const tk_planner *p) { return p ? &p->out : NULL; }
const tk_output *tk_planner_coarse_output(const tk_planner *p) { return p && p->coarse_done ? &p->cout : NULL; }

const char *tk_planner_status_name(int status)
{
    switch (status) {
    case TK_CONVERGED: return "converged";
    case TK_GOAL_NOT_REACHED: return "goal_not_reached";
    case TK_MAX_ITERATIONS: return "max_iterations";
    case TK_LINE_SEARCH_FAILED: return "line_search_failed";
    case TK_INFEASIBLE_START: return "infeasible_start";
    case TK_FAILED: return "failed";
    case TK_PLANNER_EINVAL: return "invalid_argument";
    case TK_PLANNER_ENOMEM: return "out_of_memory";
    case TK_PLANNER_EUNSET: return "data_not_set";
    case TK_PLANNER_ECAPACITY: return "capacity_exceeded";
    case TK_PLANNER_NOT_SOLVED: return "not_solved";
    case TK_PLANNER_ENOTSUP: return "not_supported";
    default: return "unknown";
    }
}
