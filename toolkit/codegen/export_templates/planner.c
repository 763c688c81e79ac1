/* planner.c -- the API of planner.h over the solver core (ilqr.h). Exported by toolkit.codegen.export. */
#include "planner.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "planner_config.h" /* row structure, model limits, default options, names */

#define NQ TK_NQ
#define NCA (TK_NC > 0 ? TK_NC : 1)
#define NOBSA (TK_NOBS > 0 ? 4 * TK_NOBS : 1)

enum { SET_X0 = 1, SET_GOAL = 2, SET_QGOAL = 4, SET_WINDOWS = 8, SET_OBSTACLES = 16, SET_WEIGHTS = 32,
       SET_REFERENCE = 64, SET_INITIAL = 128 };
#define SET_REQUIRED (SET_X0 | SET_GOAL | SET_QGOAL | SET_WINDOWS | SET_WEIGHTS | SET_REFERENCE | SET_INITIAL \
                      | (TK_NOBS > 0 ? SET_OBSTACLES : 0))

struct tk_planner {
    int N, capacity, status;
    unsigned set;
    tk_workspace *ws;
    tk_planner_options popt;
    tk_options opt;
    tk_data data;
    tk_output out;
    double q0[NQ], goal[3], q_goal[NQ], lower[NQ], upper[NQ], vmax[NQ], obstacles[NOBSA];
    double row_tol[NCA], rho_0[NCA], rho_b[NCA], eps_rho[NCA];
    double *x_ref, *u_ref, *sqrt_w, *us_init; /* in the same block, after the struct */
};

void tk_planner_default_options(tk_planner_options *opt)
{
    if (opt) *opt = tk_default_options;
}

int tk_planner_nq(void) { return TK_NQ; }
int tk_planner_nc(void) { return TK_NC; }
int tk_planner_nobs(void) { return TK_NOBS; }
double tk_planner_dt(void) { return TK_DT; }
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

typedef struct {
    size_t x_ref, u_ref, sqrt_w, us_init, xs, us, K, h[6], hi[2], total;
} offsets_t;

static offsets_t offsets(int N, int capacity)
{
    layout_t l = {sizeof(struct tk_planner)};
    const size_t N1 = (size_t)N + 1, Nn = (size_t)N, d = sizeof(double), H = (size_t)capacity;
    offsets_t o;
    o.x_ref = take(&l, N1 * NQ * d);
    o.u_ref = take(&l, Nn * NQ * d);
    o.sqrt_w = take(&l, Nn * 2 * d);
    o.us_init = take(&l, Nn * NQ * d);
    o.xs = take(&l, N1 * NQ * d);
    o.us = take(&l, Nn * NQ * d);
    o.K = take(&l, Nn * NQ * NQ * d);
    for (int k = 0; k < 6; ++k) o.h[k] = take(&l, H * d);
    for (int k = 0; k < 2; ++k) o.hi[k] = take(&l, H * sizeof(int));
    o.total = l.off;
    return o;
}

static int capacity_of(const tk_planner_options *opt) { return opt->max_iter > 1 ? opt->max_iter : 1; }

static int valid_options(const tk_planner_options *o)
{
    return (o->constraint_mode == TK_MODE_PIN || o->constraint_mode == TK_MODE_FIELD) && o->max_iter >= 0
           && o->max_inner >= 1 && o->max_mu_increases >= 0;
}

size_t tk_planner_bytes(int N, int max_iter)
{
    if (N < 1) return 0;
    return offsets(N, max_iter > 1 ? max_iter : 1).total + tk_workspace_bytes(N);
}

static void apply_options(tk_planner *p, const tk_planner_options *o)
{
    p->popt = *o;
    p->opt.tol = o->tol;
    p->opt.w_h = o->w_h;
    p->opt.w_c = o->w_c;
    p->opt.w_U = o->w_U;
    p->opt.mu0 = o->mu0;
    p->opt.mu_min = o->mu_min;
    p->opt.mu_max = o->mu_max;
    p->opt.tau_mu = o->tau_mu;
    p->opt.tau_rank = o->tau_rank;
    p->opt.sigma_floor = o->sigma_floor;
    p->opt.tau_rd = o->tau_rd;
    p->opt.alpha_min = o->alpha_min;
    p->opt.c1 = o->c1;
    p->opt.mode = o->constraint_mode;
    p->opt.max_iter = o->max_iter;
    p->opt.max_inner = o->max_inner;
    p->opt.max_mu_increases = o->max_mu_increases;
    p->opt.clip_velocity = o->clip_velocity != 0;
    /* per-row tolerances and bands, as ProjectedILQR.__init__ */
    for (int c = 0; c < TK_NC; ++c) {
        const int joint = tk_row_joint[c] >= 0;
        p->row_tol[c] = joint ? o->tol_joint : o->tol_obstacle;
        p->rho_0[c] = joint ? o->rho_0_joint : o->rho_0_obstacle;
        p->rho_b[c] = o->rho_b;
        p->eps_rho[c] = p->rho_0[c] / 10;
    }
}

tk_planner *tk_planner_create(int N, const tk_planner_options *opt)
{
    if (N < 1) return NULL;
    if (!opt) opt = &tk_default_options;
    if (!valid_options(opt)) return NULL;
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
    p->x_ref = (double *)(base + o.x_ref);
    p->u_ref = (double *)(base + o.u_ref);
    p->sqrt_w = (double *)(base + o.sqrt_w);
    p->us_init = (double *)(base + o.us_init);
    p->out.xs = (double *)(base + o.xs);
    p->out.us = (double *)(base + o.us);
    p->out.K = (double *)(base + o.K);
    double **h[6] = {&p->out.h_cost, &p->out.h_merit, &p->out.h_violation, &p->out.h_step,
                     &p->out.h_regularization, &p->out.h_d1};
    for (int k = 0; k < 6; ++k) *h[k] = (double *)(base + o.h[k]);
    p->out.h_active_rows = (int *)(base + o.hi[0]);
    p->out.h_inner_solves = (int *)(base + o.hi[1]);
    for (int j = 0; j < NQ; ++j) p->vmax[j] = tk_model_velocity_limit[j];
    p->data.q0 = p->q0;
    p->data.goal = p->goal;
    p->data.q_goal = p->q_goal;
    p->data.lower = p->lower;
    p->data.upper = p->upper;
    p->data.obstacles = p->obstacles;
    p->data.x_ref = p->x_ref;
    p->data.u_ref = p->u_ref;
    p->data.sqrt_w = p->sqrt_w;
    p->data.velocity_limit = p->vmax;
    p->data.row_tol = p->row_tol;
    p->data.rho_0 = p->rho_0;
    p->data.rho_b = p->rho_b;
    p->data.eps_rho = p->eps_rho;
    apply_options(p, opt);
    return p;
}

void tk_planner_destroy(tk_planner *p)
{
    if (!p) return;
    tk_destroy(p->ws);
    free(p);
}

int tk_planner_horizon(const tk_planner *p) { return p ? p->N : 0; }

int tk_planner_set_options(tk_planner *p, const tk_planner_options *opt)
{
    if (!p || !opt || !valid_options(opt)) return TK_PLANNER_EINVAL;
    if (opt->max_iter > p->capacity) return TK_PLANNER_ECAPACITY;
    apply_options(p, opt);
    return TK_PLANNER_OK;
}

/* -- data ------------------------------------------------------------------------------------- */

static int all_finite(const double *v, size_t n)
{
    for (size_t k = 0; k < n; ++k)
        if (!isfinite(v[k])) return 0;
    return 1;
}

static int copy_finite(double *dst, const double *src, size_t n)
{
    if (!src || !all_finite(src, n)) return TK_PLANNER_EINVAL;
    memcpy(dst, src, n * sizeof(double));
    return TK_PLANNER_OK;
}

int tk_planner_set_x0(tk_planner *p, const double *q0)
{
    if (!p || !q0 || !all_finite(q0, NQ)) return TK_PLANNER_EINVAL;
    for (int j = 0; j < NQ; ++j)
        if (!(q0[j] >= tk_model_lower[j] && q0[j] <= tk_model_upper[j])) return TK_PLANNER_EINVAL;
    memcpy(p->q0, q0, sizeof p->q0);
    p->set |= SET_X0;
    return TK_PLANNER_OK;
}

int tk_planner_set_goal(tk_planner *p, const double *goal)
{
    if (!p || copy_finite(p->goal, goal, 3)) return TK_PLANNER_EINVAL;
    p->set |= SET_GOAL;
    return TK_PLANNER_OK;
}

int tk_planner_set_joint_goal(tk_planner *p, const double *q_goal)
{
    if (!p || copy_finite(p->q_goal, q_goal, NQ)) return TK_PLANNER_EINVAL;
    p->set |= SET_QGOAL;
    return TK_PLANNER_OK;
}

int tk_planner_set_joint_windows(tk_planner *p, const double *lower, const double *upper)
{
    if (!p || !lower || !upper) return TK_PLANNER_EINVAL;
    double lo[NQ], hi[NQ];
    for (int j = 0; j < NQ; ++j) {
        if (isnan(lower[j]) || isnan(upper[j])) return TK_PLANNER_EINVAL;
        lo[j] = lower[j] > tk_model_lower[j] ? lower[j] : tk_model_lower[j]; /* Problem._windows */
        hi[j] = upper[j] < tk_model_upper[j] ? upper[j] : tk_model_upper[j];
        if (!(lo[j] < hi[j])) return TK_PLANNER_EINVAL;
    }
    for (int c = 0; c < TK_NC; ++c) {
        const int j = tk_row_joint[c];
        if (j >= 0 && !isfinite(tk_row_side[c] < 0 ? lo[j] : hi[j])) return TK_PLANNER_EINVAL;
    }
    memcpy(p->lower, lo, sizeof lo);
    memcpy(p->upper, hi, sizeof hi);
    p->set |= SET_WINDOWS;
    return TK_PLANNER_OK;
}

int tk_planner_set_velocity_limit(tk_planner *p, const double *vmax)
{
    if (!p || !vmax) return TK_PLANNER_EINVAL;
    for (int j = 0; j < NQ; ++j)
        if (!(vmax[j] > 0.0)) return TK_PLANNER_EINVAL; /* also NaN; +inf is allowed */
    memcpy(p->vmax, vmax, sizeof p->vmax);
    return TK_PLANNER_OK;
}

int tk_planner_set_obstacles(tk_planner *p, const double *obstacles)
{
    if (!p) return TK_PLANNER_EINVAL;
    if (TK_NOBS == 0) {
        p->set |= SET_OBSTACLES;
        return TK_PLANNER_OK;
    }
    if (copy_finite(p->obstacles, obstacles, 4 * (size_t)TK_NOBS)) return TK_PLANNER_EINVAL;
    p->set |= SET_OBSTACLES;
    return TK_PLANNER_OK;
}

int tk_planner_set_stage_weights(tk_planner *p, const double *sqrt_w)
{
    if (!p || !sqrt_w || !all_finite(sqrt_w, (size_t)p->N * 2)) return TK_PLANNER_EINVAL;
    memcpy(p->sqrt_w, sqrt_w, (size_t)p->N * 2 * sizeof(double));
    p->set |= SET_WEIGHTS;
    return TK_PLANNER_OK;
}

int tk_planner_set_reference(tk_planner *p, const double *x_ref, const double *u_ref)
{
    if (!p || !x_ref || !u_ref) return TK_PLANNER_EINVAL;
    const size_t nx = ((size_t)p->N + 1) * NQ, nu = (size_t)p->N * NQ;
    if (!all_finite(x_ref, nx) || !all_finite(u_ref, nu)) return TK_PLANNER_EINVAL;
    memcpy(p->x_ref, x_ref, nx * sizeof(double));
    memcpy(p->u_ref, u_ref, nu * sizeof(double));
    p->set |= SET_REFERENCE;
    return TK_PLANNER_OK;
}

int tk_planner_set_initial_controls(tk_planner *p, const double *us_init)
{
    if (!p || copy_finite(p->us_init, us_init, (size_t)p->N * NQ)) return TK_PLANNER_EINVAL;
    p->set |= SET_INITIAL;
    return TK_PLANNER_OK;
}

/* -- solve and results -------------------------------------------------------------------------- */

int tk_planner_solve(tk_planner *p)
{
    if (!p) return TK_PLANNER_EINVAL;
    if ((p->set & SET_REQUIRED) != SET_REQUIRED) return TK_PLANNER_EUNSET;
    p->status = tk_solve(p->ws, &p->opt, &p->data, p->us_init, &p->out);
    return p->status;
}

const double *tk_planner_xs(const tk_planner *p) { return p ? p->out.xs : NULL; }
const double *tk_planner_us(const tk_planner *p) { return p ? p->out.us : NULL; }
const double *tk_planner_gains(const tk_planner *p) { return p ? p->out.K : NULL; }
int tk_planner_status(const tk_planner *p) { return p ? p->status : TK_PLANNER_EINVAL; }
int tk_planner_iterations(const tk_planner *p) { return p && p->status >= 0 ? p->out.iterations : 0; }
double tk_planner_cost(const tk_planner *p) { return p && p->status >= 0 ? p->out.cost : NAN; }
double tk_planner_solve_time(const tk_planner *p) { return p && p->status >= 0 ? p->out.time_total : NAN; }
const tk_output *tk_planner_output(const tk_planner *p) { return p ? &p->out : NULL; }

const char *tk_planner_status_name(int status)
{
    switch (status) {
    case TK_CONVERGED: return "converged";
    case TK_MAX_ITERATIONS: return "max_iterations";
    case TK_LINE_SEARCH_FAILED: return "line_search_failed";
    case TK_INFEASIBLE_START: return "infeasible_start";
    case TK_PLANNER_EINVAL: return "invalid_argument";
    case TK_PLANNER_ENOMEM: return "out_of_memory";
    case TK_PLANNER_EUNSET: return "data_not_set";
    case TK_PLANNER_ECAPACITY: return "capacity_exceeded";
    case TK_PLANNER_NOT_SOLVED: return "not_solved";
    default: return "unknown";
    }
}
