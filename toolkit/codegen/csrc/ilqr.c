/* Projected constrained iLQR, C backend (see ilqr.h). Mirrors toolkit/planner/ilqr.py,
 * active_set.py, lq.py and projection.py; the comments name the Python function each block
 * follows. Two variants, chosen at compile time by problem_config.h: TK_KINEMATIC, specialised to
 * x+ = x + dt u (A = I, B = dt I, b = 0, docs/method.md, 'The problem'), and the general one with the dense A_i, B_i
 * of the generated dynamics kernels (torque and acceleration level, issue 13). */
#define _POSIX_C_SOURCE 200112L
#include "ilqr.h"

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "linalg.h"
#include "tk_dynamics.h"
#include "tk_kernels.h"

#define NX TK_NX                    /* state dimension */
#define NU TK_NU                    /* control dimension */
#define XX (TK_NX * TK_NX)
#define UU (TK_NU * TK_NU)
#define UX (TK_NU * TK_NX)          /* a gain K, a cross term P: NU x NX */
#if TK_KINEMATIC
#define M TK_NQ                     /* the kinematic code: NX = NU = nq */
#define MM (TK_NQ * TK_NQ)
#endif
#define NC TK_NC
#define NCA (TK_NC > 0 ? TK_NC : 1) /* array extent when there are no clearance rows */
#define NI TK_NI                    /* input rows of the mixed constraints per stage */
#define NMIX (TK_NC + 2 * TK_NU)    /* the first mixed row, after the clearances and the control-bound rows */
#define NR (NMIX + TK_NI)           /* rows per stage: the clearances, then the input rows (ilqr.h) */
#define DT TK_DT
#ifndef TK_R_CONST
#define TK_R_CONST 0
#endif
#ifndef TK_R_DIAG
#define TK_R_DIAG 0
#endif
#if TK_R_CONST
#define STAGE_R(ws, i) ((ws)->R)  /* R does not depend on the stage (problem_config.h): one copy, of stage 0 */
#else
#define STAGE_R(ws, i) ((ws)->R + (size_t)(i) * UU)
#endif
/* the state cost blocks of the LQ at stage i: the model's, or their copies with the elastic rows'
 * penalty model added (elastic_lq) */
#define LQ_Q(ws, i) ((ws)->ex[i] ? (ws)->Ql + (size_t)(i) * XX : (ws)->Q + (size_t)(i) * XX)
#define LQ_q(ws, i) ((ws)->ex[i] ? (ws)->ql + (size_t)(i) * NX : (ws)->q + (size_t)(i) * NX)

/* one junction's secant sample (active_set.update_active): the junction of row c (inward = +1 at an
 * arc start, -1 at an arc end) now at position was at a, with multiplier g */
#define TK_MAX_JUNCTIONS 64 /* active_set.MAX_JUNCTIONS */
typedef struct {
    int c, inward, position, a;
    double g;
} tk_junction;

/* Active sets proposed in one step() that are remembered (ProjectedILQR.step's `seen`), as 64-bit
 * hashes: at most max_inner are needed; with max_inner above TK_MAX_SEEN the later proposals are
 * not remembered (the loop may then run on where NumPy would stop at a repeat). A hash collision
 * would end the loop early as if the set had been seen: harmless (the best re-solve is taken). */
#define TK_MAX_SEEN 1024

/* a free row predicted past its boundary by more than this is added (ProjectedILQR.cross_tol) */
#define TK_CROSS_TOL 1e-9
#define TK_ELASTIC_FLOOR 1e-2 /* ilqr.ELASTIC_FLOOR */
#define TK_W_MAX 1e8          /* ilqr.W_MAX */
#define TK_W_STEER_MIN 1.0    /* ilqr.W_STEER_MIN */
#define TK_STEER_GAIN 0.01    /* ilqr.STEER_GAIN */
#define TK_RATIO 0.25         /* ilqr.RATIO */
#define TK_TAIL_RATE 0.9      /* ilqr.TAIL_RATE */
#define TK_SOC_MAX 4          /* ilqr.SOC_MAX */
#define TK_SOC_SHRINK 0.99    /* ilqr.SOC_SHRINK */
#define TK_CURVED_FLOOR TK_ELASTIC_FLOOR /* ilqr.CURVED_FLOOR */

struct tk_workspace {
    /* the generated kernels' work vector first, at the 64-byte aligned start of the block
     * (tk_create): where it fell as the struct grew, the linearisation ran 2x slower at N = 5000 */
    double w[TK_SZ_W + 1];
    int N;
    /* trajectories */
    double *xs, *us, *xs_new, *us_new;
    /* local model (linearize.py); rho, rho_new: every row (NR per stage, ProjectedILQR.rows) */
    double cost;
    double *q, *Q, *r, *R, *P, qN[NX], QN[XX], CN[XX];  /* CN: the terminal residual's curvature */
    double *A, *B;  /* the dynamics' Jacobians A_i (NX x NX), B_i (NX x NU); not stored when TK_KINEMATIC */
    double *rho, *drho, *rho_new, *rho0;
    /* the mixed rows' gradients at stage i = 0..N-1 (rows of row stage i + 1): F = drho/dx_i, E = drho/du_i */
    double *hF, *hE;
    /* per row: boundary of the activation and hard-violation tolerance (ProjectedILQR.bound, row_tol) */
    double bnd[NR], rtol[NR];
    /* elastic rows (violated at the nominal, rho < -row_tol at stages 1..N: model.elastic) enter the LQ
     * as the quadratic model of their penalty: Ql, ql (stage i < N) and QNl, qNl (stage N) are the
     * LQ's cost blocks where ex[i], exN (velocity rows are never elastic) */
    int n_elastic;     /* 0 unless some violated row lies deeper than TK_ELASTIC_FLOOR (then all are elastic) */
    double elastic_w;  /* the w the copies were made with (NaN: none yet for this model) */
    double *Ql, *ql, QNl[XX], qNl[NX];
    unsigned char *ex, exN;
    /* active set (active_set.py) */
    unsigned char *active, *new_active, *prev_active, *violated;
    tk_junction samples[TK_MAX_JUNCTIONS], moves[TK_MAX_JUNCTIONS];  /* secant samples (update_active) */
    int n_samples;
    uint64_t seen[TK_MAX_SEEN];  /* hashes of the active sets of the current step() */
    /* delta: targets; chg: the rows' first-order change along the LQ step (row_change); lam: holding
     * multipliers of the active rows (lambda = -nu, 0 elsewhere), lam_max their largest (>= 0) */
    double *delta, *chg, *lam, lam_max;
    /* projection per stage (projection.py) */
    int *nrow, *rowidx, *rank, *freeidx, *supp, *nsupp;
    unsigned char *sel, *proj_active;  /* Z is a column selection; active rows the projection used */
    int proj_valid;                    /* projections of the current model exist (proj_active valid) */
    int proj_any;                      /* projections of an earlier model exist (proj_active valid) */
    int proj_hi;                       /* highest stage re-projected by the last project() (-1: none) */
    double *scale, *Theta, *Gamma, *Z, *pinv;
    /* backward pass (lq.py) */
    double *S, *s, *K, *k;
    int bw_valid;                      /* S, s, K, k of the stages are those of the current projections */
    double bw_mu;                      /* ... computed with this mu */
    /* linear forward pass */
    double *dx, *du;
    /* the generated kernels' arguments and integer work (their work vector w is the first member) */
    const double *arg[TK_SZ_ARG + 1];
    double *res[TK_SZ_RES + 1];
    long long iw[TK_SZ_IW + 1];
    /* scratch of one projection */
    double E[NR * NU], V[UU], sv[NU];
    double En[NCA * NX + NX * NU], nrm[NCA * NX + NX * NU + XX + UU + NX + NU];  /* the norms' inputs, work */
    /* timings */
    double t_lin, t_proj, t_bw, t_fw;
    int n_backward, n_rollouts, n_backward_stages, n_projected;
    const tk_options *opt;
    const tk_data *data;
    /* the elastic QP (elastic_qp, l1qp.py): per row the slacks s, t, multipliers lambda, nu, their
     * Newton directions, the elimination's S, T, a, b, r_p, the trial iterate; per stage the
     * Newton system's blocks, gains and step, the QP's iterate d and its gains */
    double *ps, *pt, *pl, *pn, *pds, *pdt, *pdl, *pdn, *pS, *pT, *pa, *pb, *prp, *pg;
    double *ts, *tt, *tl, *tn;
    double qp_bound;  /* no step lowers the QP's objective by more than this (its decrease along d + the duality gap) */
    double qp_w;      /* the penalty weight of the QP being solved */
    double *Qt, *qv, *Rt, *rv, *Kn, *kn, *ddx, *ddu, *ipdx, *ipdu, *ipK, *tdx, *tdu;
    double *Pq;  /* the Newton system's cross terms: P + the mixed rows' W E F^T (TK_NI > 0 only) */
    /* the second-order correction of a full step (ProjectedILQR.second_order, line_search): the
     * step's policy, targets, rows and proposed rows, kept while its corrections are tried; soc_e:
     * the rows' curvature residual, added to the elastic QP's rows while soc_shift */
    double *soc_K, *soc_k, *soc_delta, *soc_e;
    unsigned char *soc_active, *soc_new_active;
    int soc_shift;
    /* the mixed rows' multipliers (N x NI, ProjectedILQR.input_multipliers) of the last step taken,
     * whose curvature the next model takes when have_mlam, and of the step being searched */
    double *mlam, *mlam_step;
    int have_mlam;
};

/* ------------------------------------------------------------------------------------------ */
/* workspace                                                                                  */

typedef struct {
    char *base;
    size_t off;
} carver;

static void *carve(carver *c, size_t bytes)
{
    size_t off = (c->off + 63) & ~(size_t)63;
    c->off = off + bytes;
    return c->base ? (void *)(c->base + off) : NULL;
}

static size_t layout(tk_workspace *ws, char *base, int N)
{
    carver c = {base, 0};
    size_t N1 = (size_t)N + 1, Nn = (size_t)N, d = sizeof(double);
    ws->xs = carve(&c, N1 * NX * d);
    ws->us = carve(&c, Nn * NU * d);
    ws->xs_new = carve(&c, N1 * NX * d);
    ws->us_new = carve(&c, Nn * NU * d);
    ws->q = carve(&c, Nn * NX * d);
    ws->Q = carve(&c, Nn * XX * d);
    ws->ql = carve(&c, Nn * NX * d);
    ws->Ql = carve(&c, Nn * XX * d);
    ws->ex = carve(&c, Nn);
    ws->r = carve(&c, Nn * NU * d);
    ws->R = carve(&c, (TK_R_CONST ? 1 : Nn) * UU * d);
    ws->P = carve(&c, (TK_P_ZERO ? 1 : Nn * UX) * d);
    ws->A = carve(&c, (TK_KINEMATIC ? 1 : Nn * XX) * d);
    ws->B = carve(&c, (TK_KINEMATIC ? 1 : Nn * NX * NU) * d);
    ws->rho = carve(&c, N1 * NR * d);
    ws->drho = carve(&c, N1 * NCA * NX * d);
    ws->rho_new = carve(&c, N1 * NR * d);
    ws->rho0 = carve(&c, NCA * d);
    ws->hF = carve(&c, (NI ? Nn * NI * NX : 1) * d);
    ws->hE = carve(&c, (NI ? Nn * NI * NU : 1) * d);
    ws->active = carve(&c, N1 * NR);
    ws->new_active = carve(&c, N1 * NR);
    ws->prev_active = carve(&c, N1 * NR);
    ws->violated = carve(&c, N1 * NR);
    ws->delta = carve(&c, N1 * NR * d);
    ws->chg = carve(&c, N1 * NR * d);
    ws->lam = carve(&c, N1 * NR * d);
    ws->nrow = carve(&c, Nn * sizeof(int));
    ws->rowidx = carve(&c, Nn * NR * sizeof(int));
    ws->rank = carve(&c, Nn * sizeof(int));
    ws->scale = carve(&c, Nn * NR * d);
    ws->Theta = carve(&c, Nn * NU * d);
    ws->Gamma = carve(&c, Nn * UX * d);
    ws->Z = carve(&c, Nn * UU * d);
    ws->pinv = carve(&c, Nn * NU * NR * d);
    ws->freeidx = carve(&c, Nn * NU * sizeof(int));
    ws->supp = carve(&c, Nn * NU * sizeof(int));
    ws->nsupp = carve(&c, Nn * sizeof(int));
    ws->sel = carve(&c, Nn);
    ws->proj_active = carve(&c, Nn * NR);
    ws->S = carve(&c, N1 * XX * d);
    ws->s = carve(&c, N1 * NX * d);
    ws->K = carve(&c, Nn * UX * d);
    ws->k = carve(&c, Nn * NU * d);
    ws->dx = carve(&c, N1 * NX * d);
    ws->du = carve(&c, Nn * NU * d);
    double **grid[] = {&ws->ps, &ws->pt, &ws->pl, &ws->pn, &ws->pds, &ws->pdt, &ws->pdl, &ws->pdn, &ws->pS,
                       &ws->pT, &ws->pa, &ws->pb, &ws->prp, &ws->pg, &ws->ts, &ws->tt, &ws->tl, &ws->tn};
    for (size_t g = 0; g < sizeof grid / sizeof grid[0]; ++g) *grid[g] = carve(&c, N1 * NR * d);
    ws->Qt = carve(&c, N1 * XX * d);
    ws->qv = carve(&c, N1 * NX * d);
    ws->Rt = carve(&c, Nn * UU * d);
    ws->rv = carve(&c, Nn * NU * d);
    ws->Kn = carve(&c, Nn * UX * d);
    ws->kn = carve(&c, Nn * NU * d);
    ws->ddx = carve(&c, N1 * NX * d);
    ws->ddu = carve(&c, Nn * NU * d);
    ws->ipdx = carve(&c, N1 * NX * d);
    ws->ipdu = carve(&c, Nn * NU * d);
    ws->ipK = carve(&c, Nn * UX * d);
    ws->tdx = carve(&c, N1 * NX * d);
    ws->tdu = carve(&c, Nn * NU * d);
    ws->Pq = carve(&c, (NI ? Nn * UX : 1) * d);
    ws->soc_K = carve(&c, Nn * UX * d);
    ws->soc_k = carve(&c, Nn * NU * d);
    ws->soc_delta = carve(&c, N1 * NR * d);
    ws->soc_e = carve(&c, N1 * NR * d);
    ws->soc_active = carve(&c, N1 * NR);
    ws->soc_new_active = carve(&c, N1 * NR);
    ws->mlam = carve(&c, (NI ? Nn * NI : 1) * d);
    ws->mlam_step = carve(&c, (NI ? Nn * NI : 1) * d);
    return c.off + 64;
}

size_t tk_workspace_bytes(int N)
{
    tk_workspace tmp;
    return sizeof(tk_workspace) + layout(&tmp, NULL, N);
}

tk_workspace *tk_create(int N)
{
    if (N < 1) return NULL;
    tk_workspace tmp;
    size_t bytes = layout(&tmp, NULL, N);
    /* one allocation: the struct, then the 64-byte aligned arrays. Zeroed by hand, which touches
     * every page here: a block above the allocator's mmap threshold (32 MB; N = 5000 with the
     * elastic QP's arrays) comes as untouched zero pages, and the solve would page-fault on them
     * (it doubled the time of the linearisation at N = 5000) */
    const size_t total = sizeof(tk_workspace) + bytes + 64;
    void *mem = NULL;
    if (posix_memalign(&mem, 64, total)) return NULL;
    char *block = mem;
    memset(block, 0, total);
    tk_workspace *ws = (tk_workspace *)block;
    char *base = block + sizeof(tk_workspace);
    base = (char *)(((size_t)base + 63) & ~(size_t)63);
    layout(ws, base, N);
    ws->N = N;
    return ws;
}

void tk_destroy(tk_workspace *ws) { free(ws); }
int tk_horizon(const tk_workspace *ws) { return ws->N; }
int tk_config_nq(void) { return TK_NQ; }
int tk_config_nx(void) { return TK_NX; }
int tk_config_nu(void) { return TK_NU; }
int tk_config_kinematic(void) { return TK_KINEMATIC; }
int tk_config_nc(void) { return TK_NC; }
int tk_config_ni(void) { return TK_NI; }
int tk_config_nobs(void) { return TK_NOBS; }
double tk_config_dt(void) { return TK_DT; }
int tk_config_p_zero(void) { return TK_P_ZERO; }

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* ------------------------------------------------------------------------------------------ */
/* problem evaluation (linearize.py, Problem.cost / clearances)                              */

/* The inputs of the generated kernels (the same for the value and the derivative variants). */
static void stage_inputs(tk_workspace *ws, const double *xs, const double *us, int i)
{
    const tk_data *D = ws->data;
    ws->arg[0] = xs + (size_t)i * NX;
    ws->arg[1] = us + (size_t)i * NU;
    ws->arg[2] = D->x_ref + (size_t)i * NX;
    ws->arg[3] = D->u_ref + (size_t)i * NU;
    ws->arg[4] = D->sqrt_w + TK_NW * i;
    ws->arg[5] = D->params;
}

static void terminal_inputs(tk_workspace *ws, const double *x)
{
    ws->arg[0] = x;
    ws->arg[1] = ws->data->params;
    ws->arg[2] = ws->data->q_goal;
}

static void clearance_inputs(tk_workspace *ws, const double *x)
{
    ws->arg[0] = x;
    ws->arg[1] = ws->data->lower;
    ws->arg[2] = ws->data->upper;
    ws->arg[3] = ws->data->obstacles;
    ws->arg[4] = ws->data->params;
}

/* ProjectedILQR.rows, the control-bound part (the velocity limits of a kinematic problem, the
 * efforts at the torque level): rows NC + 2j (vmax_j - u_{i-1,j}) and NC + 2j + 1
 * (vmax_j + u_{i-1,j}) at stages 1..N, +inf at stage 0 (and at every stage for vmax_j = +inf) */
static void velocity_rows(const tk_workspace *ws, double *rho, const double *us)
{
    const double *vmax = ws->data->control_limit;
    for (int c = NC; c < NR; ++c) rho[c] = INFINITY;
    for (int i = 1; i <= ws->N; ++i) {
        const double *u = us + (size_t)(i - 1) * NU;
        double *row = rho + (size_t)i * NR + NC;
        for (int j = 0; j < NU; ++j) {
            row[2 * j] = vmax[j] - u[j];
            row[2 * j + 1] = vmax[j] + u[j];
        }
    }
}

/* ProjectedILQR.rows, the mixed rows: rho(x_{i-1}, u_{i-1}) at row stage i = 1..N (stage 0 is +inf,
 * from velocity_rows); with jac, also their gradients F, E of stage i - 1 (hF, hE) */
static void input_rows(tk_workspace *ws, double *rho, const double *xs, const double *us, int jac)
{
    for (int i = 0; i < ws->N; ++i) {
        ws->arg[0] = xs + (size_t)i * NX;
        ws->arg[1] = us + (size_t)i * NU;
        ws->arg[2] = ws->data->params;
        ws->res[0] = rho + (size_t)(i + 1) * NR + NMIX;
        if (jac) {
            ws->res[1] = ws->hF + (size_t)i * NI * NX;
            ws->res[2] = ws->hE + (size_t)i * NI * NU;
            tk_input_rows_jac(ws->arg, ws->res, ws->iw, ws->w, 0);
        } else {
            tk_input_rows(ws->arg, ws->res, ws->iw, ws->w, 0);
        }
    }
}

/* linearize.convexify: Q_N += the positive semidefinite part of sym(C_N). For a symmetric A,
 * (A + |A|) / 2 with |A| = V Sigma V^T from the SVD A V = U Sigma (one-sided Jacobi): the
 * eigenvalues' positive parts on the same eigenvectors, unique also for repeated eigenvalues. */
static void convexify(tk_workspace *ws)
{
    double A[XX], B[XX], V[XX], sv[NX];
    for (int a = 0; a < NX; ++a)
        for (int b = 0; b < NX; ++b) A[a * NX + b] = 0.5 * (ws->CN[a * NX + b] + ws->CN[b * NX + a]);
    memcpy(B, A, sizeof A);
    tk_jacobi_svd(NX, NX, B, NX, V, sv, 60);
    for (int a = 0; a < NX; ++a)
        for (int b = 0; b < NX; ++b) {
            double t = 0.0;
            for (int k = 0; k < NX; ++k) t += V[a * NX + k] * sv[k] * V[b * NX + k];
            ws->QN[a * NX + b] += 0.5 * (A[a * NX + b] + t);
        }
}

static double violation_of(const tk_workspace *ws, const double *rho, int ncol);

#if TK_NI > 0 && (TK_R_CONST || TK_P_ZERO)
#error "mixed constraints (TK_NI > 0) need R and P stored per stage: their curvature enters both"
#endif
#if TK_NI > 0
/* Linearizer.add_input_curvature: Q_i, R_i, P_i += the positive semidefinite part of the mixed rows'
 * curvature -sum lam d2rho/dz2, z = (x_i, u_i), with the multipliers mlam of stage i (tk_input_rows_curv),
 * at the stages where one is positive; the part as in convexify, (A + |A|) / 2 by one-sided Jacobi */
static void input_curvature(tk_workspace *ws)
{
    enum { Z = NX + NU };
    double H[Z * Z], A[Z * Z], V[Z * Z], sv[Z];
    for (int i = 0; i < ws->N; ++i) {
        const double *lam = ws->mlam + (size_t)i * NI;
        int any = 0;
        for (int k = 0; k < NI; ++k) any |= lam[k] > 0;
        if (!any) continue;
        ws->arg[0] = ws->xs + (size_t)i * NX;
        ws->arg[1] = ws->us + (size_t)i * NU;
        ws->arg[2] = ws->data->params;
        ws->arg[3] = lam;
        ws->res[0] = H;
        tk_input_rows_curv(ws->arg, ws->res, ws->iw, ws->w, 0);
        for (int a = 0; a < Z; ++a)
            for (int b = 0; b < Z; ++b) A[a * Z + b] = 0.5 * (H[a * Z + b] + H[b * Z + a]);
        memcpy(H, A, sizeof H);
        tk_jacobi_svd(Z, Z, H, Z, V, sv, 60);
        double *Q = ws->Q + (size_t)i * XX, *R = ws->R + (size_t)i * UU, *P = ws->P + (size_t)i * UX;
        for (int a = 0; a < Z; ++a)
            for (int b = 0; b < Z; ++b) {
                double t = 0.0;
                for (int k = 0; k < Z; ++k) t += V[a * Z + k] * sv[k] * V[b * Z + k];
                const double cab = 0.5 * (A[a * Z + b] + t);
                if (a < NX && b < NX) Q[a * NX + b] += cab;
                else if (a >= NX && b >= NX) R[(a - NX) * NU + (b - NX)] += cab;
                else if (a >= NX) P[(a - NX) * NX + b] += cab;
            }
    }
}
#endif

static void linearize(tk_workspace *ws)
{
    const int N = ws->N;
    double cost = 0.0, l;
    for (int i = 0; i < N; ++i) {
        stage_inputs(ws, ws->xs, ws->us, i);
        ws->res[0] = &l;
        ws->res[1] = ws->q + (size_t)i * NX;
        ws->res[2] = ws->Q + (size_t)i * XX;
        ws->res[3] = ws->r + (size_t)i * NU;
        /* R of p alone (TK_R_CONST: the control terms' weights are runtime data) is the same at
         * every stage: computed at the first */
        ws->res[4] = TK_R_CONST ? (i == 0 ? ws->R : NULL) : ws->R + (size_t)i * UU;
        ws->res[5] = TK_P_ZERO ? NULL : ws->P + (size_t)i * UX;
        tk_stage_gn(ws->arg, ws->res, ws->iw, ws->w, 0);
        cost += l;
#if !TK_KINEMATIC
        ws->arg[0] = ws->xs + (size_t)i * NX;
        ws->arg[1] = ws->us + (size_t)i * NU;
        ws->res[0] = ws->A + (size_t)i * XX;
        ws->res[1] = ws->B + (size_t)i * NX * NU;
        tk_dynamics_jac(ws->arg, ws->res, ws->iw, ws->w, 0);
#endif
    }
    terminal_inputs(ws, ws->xs + (size_t)N * NX);
    ws->res[0] = &l;
    ws->res[1] = ws->qN;
    ws->res[2] = ws->QN;
    ws->res[3] = ws->CN;
    tk_terminal_gn(ws->arg, ws->res, ws->iw, ws->w, 0);
    if (ws->opt->curvature) convexify(ws);
    ws->cost = cost + l;
    if (NC) {
        for (int i = 0; i <= N; ++i) {
            clearance_inputs(ws, ws->xs + (size_t)i * NX);
            ws->res[0] = ws->rho + (size_t)i * NR;
            ws->res[1] = ws->drho + (size_t)i * NC * NX;
            tk_clearance_jac(ws->arg, ws->res, ws->iw, ws->w, 0);
        }
    }
    velocity_rows(ws, ws->rho, ws->us);
    if (NI) input_rows(ws, ws->rho, ws->xs, ws->us, 1);
#if TK_NI > 0
    /* with the mixed rows' multipliers of the last step, near feasibility: their curvature (_model) */
    if (ws->have_mlam && violation_of(ws, ws->rho, NR) <= TK_CURVED_FLOOR) input_curvature(ws);
#endif
    /* rows violated at the nominal are elastic while one of them lies deeper than the floor; near
     * feasibility they are pinned instead (ProjectedILQR._model) */
    int n_elastic = 0, deep = 0;
    for (int i = 1; i <= N; ++i)
        for (int c = 0; c < NC; ++c) {
            const double rho = ws->rho[(size_t)i * NR + c];
            n_elastic += rho < -ws->rtol[c];
            deep |= rho < -ws->rtol[c] && rho < -TK_ELASTIC_FLOOR;
        }
    ws->n_elastic = deep ? n_elastic : 0;
    ws->elastic_w = NAN;
    memset(ws->ex, 0, (size_t)N);
    ws->exN = 0;
    ws->proj_valid = 0;  /* a new model: every projection and backward stage is stale */
    ws->bw_valid = 0;
}

/* cost of (xs, us), and its rows into ws->rho_new (clearances at stages 1..N, row 0 from rho0;
 * the velocity rows of us) */
static double evaluate_trial(tk_workspace *ws, const double *xs, const double *us)
{
    const int N = ws->N;
    double cost = 0.0, l;
    for (int i = 0; i < N; ++i) {
        stage_inputs(ws, xs, us, i);
        ws->res[0] = &l;
        tk_stage_cost(ws->arg, ws->res, ws->iw, ws->w, 0);
        cost += l;
    }
    terminal_inputs(ws, xs + (size_t)N * NX);
    ws->res[0] = &l;
    tk_terminal_cost(ws->arg, ws->res, ws->iw, ws->w, 0);
    cost += l;
    if (NC) {
        for (int c = 0; c < NC; ++c) ws->rho_new[c] = ws->rho0[c];  /* x_0 = q0 */
        for (int i = 1; i <= N; ++i) {
            clearance_inputs(ws, xs + (size_t)i * NX);
            ws->res[0] = ws->rho_new + (size_t)i * NR;
            tk_clearance(ws->arg, ws->res, ws->iw, ws->w, 0);
        }
    }
    velocity_rows(ws, ws->rho_new, us);
    if (NI) input_rows(ws, ws->rho_new, xs, us, 0);
    return cost;
}

/* ProjectedILQR.rollout: u_i = ū_i + α k_i + K_i (x_i - x̄_i); x+ = x + dt u (TK_KINEMATIC) or
 * x+ = f(x, u) (the generated tk_dynamics). With K == NULL (the initial path): u_i = ū_i, clipped at
 * the control's bounds if clip; a step's rollout is not clipped (its rows hold it). Writes xs_new,
 * us_new; returns 1 if all states are finite. */
static int rollout(tk_workspace *ws, const double *us_nom, const double *K, const double *k, double alpha, int clip)
{
    const tk_data *D = ws->data;
    const int N = ws->N;
    clip = clip && K == NULL;
    double vmax[NU], x[NX], dxv[NX], u[NU];
    for (int a = 0; a < NU; ++a) vmax[a] = clip ? D->control_limit[a] : INFINITY;
    for (int j = 0; j < NX; ++j) {
        x[j] = D->x0[j];
        ws->xs_new[j] = x[j];
    }
    int finite = 1;
    for (int i = 0; i < N; ++i) {
        const double *ui = us_nom + (size_t)i * NU;
        if (K) {
            const double *xi = ws->xs + (size_t)i * NX, *Ki = K + (size_t)i * UX, *ki = k + (size_t)i * NU;
            for (int j = 0; j < NX; ++j) dxv[j] = x[j] - xi[j];
            for (int a = 0; a < NU; ++a) {
                double fb = 0.0;
                for (int j = 0; j < NX; ++j) fb += Ki[a * NX + j] * dxv[j];
                u[a] = (ui[a] + alpha * ki[a]) + fb;
            }
        } else {
            for (int a = 0; a < NU; ++a) u[a] = ui[a];
        }
        double *un = ws->us_new + (size_t)i * NU, *xn = ws->xs_new + (size_t)(i + 1) * NX;
        for (int a = 0; a < NU; ++a) {
            double v = u[a];
            if (clip) {
                if (v < -vmax[a]) v = -vmax[a];
                if (v > vmax[a]) v = vmax[a];
            }
            un[a] = v;
        }
#if TK_KINEMATIC
        for (int a = 0; a < NX; ++a) xn[a] = x[a] + DT * un[a];
#else
        ws->arg[0] = x;
        ws->arg[1] = un;
        ws->res[0] = xn;
        tk_dynamics(ws->arg, ws->res, ws->iw, ws->w, 0);
#endif
        for (int a = 0; a < NX; ++a) {
            x[a] = xn[a];
            if (!isfinite(x[a])) finite = 0;
        }
    }
    return finite;
}

/* ------------------------------------------------------------------------------------------ */
/* active set (active_set.py)                                                                 */

/* ProjectedILQR.bound and row_tol of every row: the mode's boundary and the row's tolerance for the
 * clearances (tk_data), 0 and tol_joint for the velocity rows, 0 and the row's tolerance (tk_data) for
 * the mixed rows */
static void row_constants(tk_workspace *ws)
{
    const tk_data *D = ws->data;
    for (int c = 0; c < NR; ++c) {
        if (c < NC) {
            ws->bnd[c] = ws->opt->mode == TK_MODE_PIN ? D->rho_b[c] : D->rho_0[c];
            ws->rtol[c] = D->row_tol[c];
        } else {
            ws->bnd[c] = 0.0;
            ws->rtol[c] = c < NMIX ? ws->opt->tol_joint : D->row_tol[NC + c - NMIX];
        }
    }
}

/* ProjectedILQR.targets: delta for every row, the mode's target for the clearances
 * (active_set.targets), the pin -rho for the velocity rows */
static void targets(tk_workspace *ws)
{
    const tk_data *D = ws->data;
    const int field = ws->opt->mode == TK_MODE_FIELD;
    for (int i = 0; i <= ws->N; ++i) {
        const double *rho = ws->rho + (size_t)i * NR;
        double *delta = ws->delta + (size_t)i * NR;
        for (int c = 0; c < NC; ++c) {
            const double v = rho[c];
            double d;
            if (!field) {
                d = D->rho_b[c] - v;
            } else {  /* field_target */
                const double r0 = D->rho_0[c], eps = D->eps_rho[c];
                const double rr = v > eps ? v : eps;
                const double newton = rr * (r0 - rr) / (3 * r0 - 2 * rr);
                d = v < eps ? (eps - v) + newton : newton;
                if (v >= r0) d = r0 - v;
            }
            delta[c] = d;
        }
        for (int c = NC; c < NR; ++c) delta[c] = -rho[c];
    }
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

/* ProjectedILQR.merit: Phi = J + w sum_{i>=1} max(0, -rho - row_tol) over every row (+ w_U sum U of
 * the clearances in mode F); independent of the active set */
static double merit(const tk_workspace *ws, double cost, const double *rho, double w)
{
    const tk_options *o = ws->opt;
    double hard = 0.0;
    for (int i = 1; i <= ws->N; ++i)
        for (int c = 0; c < NR; ++c) hard += pos_part(-rho[(size_t)i * NR + c] - ws->rtol[c]);
    double phi = cost + w * hard;
    if (o->mode == TK_MODE_FIELD) {
        double pot = 0.0;
        for (int i = 1; i <= ws->N; ++i)
            for (int c = 0; c < NC; ++c) pot += khatib_potential(ws, c, rho[(size_t)i * NR + c]);
        phi += o->w_U * pot;
    }
    return phi;
}

/* ProjectedILQR.violation over the first ncol rows of every stage 1..N (np.max, initial 0) */
static double violation_of(const tk_workspace *ws, const double *rho, int ncol)
{
    double v = 0.0;
    for (int i = 1; i <= ws->N; ++i)
        for (int c = 0; c < ncol; ++c) {
            const double x = -rho[(size_t)i * NR + c];
            v = (x > v || isnan(x)) ? x : v;  /* np.max */
        }
    return v;
}

static double violation(const tk_workspace *ws, const double *rho) { return violation_of(ws, rho, NR); }

/* r = the last step's merit change over the one before, capped at TK_TAIL_RATE; 0 before two steps
 * (a change of -1 is none; ilqr.tail_rate) */
static double tail_rate(double before, double last)
{
    if (before <= 0 || last < 0) return 0.0;
    return last / before < TK_TAIL_RATE ? last / before : TK_TAIL_RATE;
}

static int feasible(const tk_workspace *ws, const double *rho)
{
    for (int i = 1; i <= ws->N; ++i)
        for (int c = 0; c < NR; ++c)
            if (!(pos_part(-rho[(size_t)i * NR + c]) <= ws->rtol[c])) return 0;
    return 1;
}

/* Problem.max_violation at (xs, us) with rows rho: clearances over stages 1..N, the mixed rows (of
 * stages 0..N-1, at row stages 1..N), velocity limits, dynamics, x_0 */
static double max_violation(tk_workspace *ws, const double *xs, const double *us, const double *rho)
{
    const int N = ws->N;
    const double *vmax = ws->data->control_limit;
    double v = violation_of(ws, rho, NC);
    for (int i = 1; i <= N; ++i)
        for (int c = NMIX; c < NR; ++c) {
            const double x = -rho[(size_t)i * NR + c];
            v = (x > v || isnan(x)) ? x : v;
        }
    for (int i = 0; i < N; ++i) {
        const double *x = xs + (size_t)i * NX, *u = us + (size_t)i * NU, *xn = x + NX;
        for (int j = 0; j < NU; ++j) {
            const double speed = fabs(u[j]) - vmax[j];
            v = speed > v || isnan(speed) ? speed : v;
        }
#if TK_KINEMATIC
        for (int j = 0; j < NX; ++j) {
            const double defect = fabs(xn[j] - x[j] - DT * u[j]);
            v = defect > v || isnan(defect) ? defect : v;
        }
#else
        double f[NX];
        ws->arg[0] = x;
        ws->arg[1] = u;
        ws->res[0] = f;
        tk_dynamics(ws->arg, ws->res, ws->iw, ws->w, 0);
        for (int j = 0; j < NX; ++j) {
            const double defect = fabs(f[j] - xn[j]);
            v = defect > v || isnan(defect) ? defect : v;
        }
#endif
    }
    for (int j = 0; j < NX; ++j) {
        const double start = fabs(xs[j] - ws->data->x0[j]);
        v = start > v || isnan(start) ? start : v;
    }
    return v;
}

/* model.elastic: clearance row c of stage i >= 1 is violated at the nominal (velocity rows, which
 * bound u_{i-1} alone, are always pinned) */
#define ELASTIC(ws, i, c) ((ws)->n_elastic && (i) > 0 && (c) < NC && (ws)->rho[(size_t)(i) * NR + (c)] < -(ws)->rtol[c])

/* ProjectedILQR._lq_problem, the elastic rows: each adds the quadratic model of its exact penalty,
 * 1/2 beta (rho + g d)^2 with beta = elastic w / max(|rho|, floor) (tk_options.elastic = ilqr.ELASTIC), to the LQ's cost (beta g g^T, beta rho g) of x_i
 * (g = drho; stage N: the terminal blocks), in the order of np.argwhere. The blocks are copied from the model at the first row of a stage. Redone
 * when w changes (the backward pass is then stale). */
static void elastic_lq(tk_workspace *ws, double w)
{
    if (!ws->n_elastic || ws->elastic_w == w) return;
    const int N = ws->N;
    ws->elastic_w = w;
    ws->bw_valid = 0;
    memset(ws->ex, 0, (size_t)N);
    ws->exN = 0;
    for (int i = 1; i <= N; ++i)
        for (int c = 0; c < NC; ++c) {
            if (!ELASTIC(ws, i, c)) continue;
            const double rho = ws->rho[(size_t)i * NR + c], beta = ws->opt->elastic * w / fmax(fabs(rho), TK_ELASTIC_FLOOR), br = beta * rho;
            const double *g = ws->drho + ((size_t)i * NC + c) * NX;
            double *Qb, *qb;
            if (i < N) {
                Qb = ws->Ql + (size_t)i * XX;
                qb = ws->ql + (size_t)i * NX;
                if (!ws->ex[i]) {
                    memcpy(Qb, ws->Q + (size_t)i * XX, sizeof(double) * XX);
                    memcpy(qb, ws->q + (size_t)i * NX, sizeof(double) * NX);
                    ws->ex[i] = 1;
                }
            } else {
                Qb = ws->QNl;
                qb = ws->qNl;
                if (!ws->exN) {
                    memcpy(Qb, ws->QN, sizeof(double) * XX);
                    memcpy(qb, ws->qN, sizeof(double) * NX);
                    ws->exN = 1;
                }
            }
            for (int a = 0; a < NX; ++a) {
                for (int b = 0; b < NX; ++b) Qb[a * NX + b] += beta * (g[a] * g[b]);
                qb[a] += br * g[a];
            }
        }
}

/* active_set.update_active on every row (clearances and velocity rows), the predicted rows being
 * rho + chg (+inf for the elastic rows: never added), crossing below bound - TK_CROSS_TOL: primal-dual step with the secant junction
 * search; writes ws->new_active and replaces ws->samples */
static void update_active(tk_workspace *ws)
{
    const int N1 = ws->N + 1;
    const unsigned char *act = ws->active, *vio = ws->violated;
    unsigned char *nw = ws->new_active;
    const double tau_mu = ws->opt->tau_mu;
#define AT(arr, i, c) ((arr)[(size_t)(i) * NR + (c)])
#define CROSSING(i, c) (!ELASTIC(ws, i, c) && AT(ws->rho, i, c) + AT(ws->chg, i, c) < ws->bnd[c] - TK_CROSS_TOL)
    for (int i = 0; i < N1; ++i)
        for (int c = 0; c < NR; ++c) {
            const size_t ic = (size_t)i * NR + c;
            nw[ic] = act[ic] ? !(ws->lam[ic] < -tau_mu && !vio[ic]) : CROSSING(i, c);
        }
    for (int c = 0; c < NR; ++c) nw[c] = 0;
    int n_moves = 0;
    for (int c = 0; c < NR; ++c) {
        for (int first = 0; first < N1; ++first) {
            if (!AT(act, first, c) || (first > 0 && AT(act, first - 1, c))) continue;
            int last = first;
            while (last + 1 < N1 && AT(act, last + 1, c)) ++last;
            for (int side = 0; side < 2; ++side) {
                const int inward = side == 0 ? 1 : -1, a = side == 0 ? first : last, outside = a - inward;
                const int late = outside >= 1 && outside < N1 && CROSSING(outside, c);
                const int early = !late && AT(ws->lam, a, c) < -tau_mu && !AT(vio, a, c);
                if (!late && !early) continue;
                const double g = AT(ws->lam, a, c);
                long n = 0;
                for (int k = 0; k < ws->n_samples; ++k) {
                    const tk_junction *sm = ws->samples + k;
                    if (sm->c != c || sm->inward != inward || sm->position != a) continue;
                    const double slope = a != sm->a ? (g - sm->g) / (double)(a - sm->a) : 0.0;
                    const double shift = inward * slope > 0 ? (double)(-inward) * g / slope : 0.0;
                    if ((early && shift > 0) || (late && shift < 0)) {
                        double t = fabs(shift);
                        if (t > N1) t = N1;
                        n = (long)nearbyint(t);  /* half to even, as Python's round */
                        if (n < 1) n = 1;
                    }
                    break;
                }
                if (n && early) {  /* release n rows from the junction inward */
                    int j = a;
                    for (long b = 0; b < n; ++b) {
                        if (!(j >= 0 && j < N1 && AT(act, j, c)) || AT(vio, j, c)) break;
                        AT(nw, j, c) = 0;
                        j += inward;
                    }
                } else if (n) {  /* late: of the crossing run outside, add only the n nearest rows */
                    int j = outside;
                    for (long k = 0; j >= 1 && j < N1 && CROSSING(j, c) && !AT(act, j, c); ++k, j -= inward)
                        AT(nw, j, c) = k < n;
                }
                if (n_moves < TK_MAX_JUNCTIONS)
                    ws->moves[n_moves++] = (tk_junction){c, inward, 0, a, g};
            }
            first = last;
        }
    }
    /* where each moved junction is now */
    ws->n_samples = 0;
    for (int k = 0; k < n_moves; ++k) {
        tk_junction mv = ws->moves[k];
        const int c = mv.c, inward = mv.inward;
        int j = mv.a;
        if (AT(nw, j, c)) {
            while (j - inward >= 0 && j - inward < N1 && AT(nw, j - inward, c)) j -= inward;
        } else {
            while (j >= 0 && j < N1 && !AT(nw, j, c)) j += inward;
            if (!(j >= 0 && j < N1)) continue;  /* the arc is gone */
        }
        mv.position = j;
        ws->samples[ws->n_samples++] = mv;
    }
#undef CROSSING
#undef AT
}

/* ------------------------------------------------------------------------------------------ */
/* projection (lq.stack_stage_constraints + projection.project_constraints)                  */

#if TK_KINEMATIC
/* support of Gamma and Theta at stage i: the indices whose row or column is not zero (the
 * kinematic backward stage works on it) */
static void support(tk_workspace *ws, int i)
{
    const double *Theta = ws->Theta + (size_t)i * M, *Gamma = ws->Gamma + (size_t)i * MM;
    int *T = ws->supp + (size_t)i * M, nt = 0;
    for (int a = 0; a < M; ++a) {
        int nz = Theta[a] != 0.0;
        for (int b = 0; b < M; ++b) nz |= Gamma[a * M + b] != 0.0 || Gamma[b * M + a] != 0.0;
        if (nz) T[nt++] = a;
    }
    ws->nsupp[i] = nt;
}
#endif

/* Theta = pinv es, es = e / scale, from the stored pinv and row scales and the current targets
 * (e = delta for both kinds of rows: b = 0); then the support. The end of a projection, and all of
 * it on a new model whose active rows at stage i have constant Jacobians (the SVD, pinv, Z and Gamma
 * stored are still theirs). */
static void stage_targets(tk_workspace *ws, int i)
{
    const int k = ws->nrow[i];
    if (k == 0) return;
    const double *d = ws->delta + (size_t)(i + 1) * NR, *scale = ws->scale + (size_t)i * NR;
    const double *pinv = ws->pinv + (size_t)i * NU * NR;
    const int *idx = ws->rowidx + (size_t)i * NR;
    double es[NR], *Theta = ws->Theta + (size_t)i * NU;
    for (int j = 0; j < k; ++j) es[j] = d[idx[j]] / scale[j];
    for (int a = 0; a < NU; ++a) {
        double t = 0.0;
        for (int j = 0; j < k; ++j) t += pinv[j * NU + a] * es[j];
        Theta[a] = t;
    }
#if TK_KINEMATIC
    support(ws, i);
#endif
}

/* out = c B_i, the row c of C_{i+1} moved onto u_i (lq.stack_stage_constraints' C B): dt c when
 * TK_KINEMATIC */
static inline void row_times_B(const tk_workspace *ws, int i, const double *c, double *out)
{
#if TK_KINEMATIC
    (void)ws;
    (void)i;
    for (int a = 0; a < NU; ++a) out[a] = c[a] * DT;
#else
    const double *B = ws->B + (size_t)i * NX * NU;
    for (int a = 0; a < NU; ++a) out[a] = 0.0;
    for (int j = 0; j < NX; ++j) {
        const double cj = c[j];
        if (cj == 0.0) continue;  /* a window row has one entry */
        for (int a = 0; a < NU; ++a) out[a] += cj * B[j * NU + a];
    }
#endif
}

/* The rows of stage i: E du + F dx = e, first the input rows (the active input rows of row stage
 * i + 1, in column order: a control-bound row's E = -e_j for vmax - u_j, +e_j for vmax + u_j, F = 0;
 * a mixed row's E = drho/du_i, F = drho/dx_i from the model, hE and hF), then the state rows of stage
 * i + 1 that pass the relative-degree test (E = C B, F = C A; dt C and C when TK_KINEMATIC), as
 * lq.stack_stage_constraints stacks Eu_i above C_{i+1} B_i. rowidx holds each row's column (>= NC:
 * an input row, >= NMIX: a mixed row). */
static void project_stage(tk_workspace *ws, int i)
{
    const tk_options *o = ws->opt;
    const unsigned char *act = ws->active + (size_t)(i + 1) * NR;
    const double *C = ws->drho + (size_t)(i + 1) * NC * NX;
    int *idx = ws->rowidx + (size_t)i * NR;
    double *scale = ws->scale + (size_t)i * NR;
    double *Gamma = ws->Gamma + (size_t)i * UX;
    double *Z = ws->Z + (size_t)i * UU, *pinv = ws->pinv + (size_t)i * NU * NR;  /* k x NU (transposed) */
#if TK_KINEMATIC
    const double bnorm = fabs(DT);  /* ||B||_2 */
#else
    const double *B = ws->B + (size_t)i * NX * NU;
#endif

    const double *hE = ws->hE + (size_t)i * NI * NU, *hF = ws->hF + (size_t)i * NI * NX;
    /* input rows, never dropped (they act on u_i: no relative degree to test) */
    int ku = 0;
    double rn[NR], cb[NU];
    for (int c = NC; c < NR; ++c)
        if (act[c]) {
            double n = 1.0;  /* a control-bound row's E is a unit row */
            if (c >= NMIX) {
                double n2 = 0.0;
                for (int a = 0; a < NU; ++a) n2 += hE[(c - NMIX) * NU + a] * hE[(c - NMIX) * NU + a];
                n = sqrt(n2);
            }
            idx[ku] = c;
            rn[ku++] = n;
        }
    /* candidate state rows and the relative-degree test ||c B|| > tau_rd ||C||_2 ||B||_2 (method.md 'Moving rows') */
    int kc = 0;
    double fro2 = 0.0;
    int *cidx = idx + ku;
    double *crn = rn + ku;
    for (int c = 0; c < NC; ++c)
        if (act[c]) {
            double n2 = 0.0;
            row_times_B(ws, i, C + c * NX, cb);
            for (int a = 0; a < NU; ++a) n2 += cb[a] * cb[a];
            for (int j = 0; j < NX; ++j) fro2 += C[c * NX + j] * C[c * NX + j];
            cidx[kc] = c;
            crn[kc++] = sqrt(n2);
        }
    int k = ku;
    if (kc > 0) {
#if TK_KINEMATIC
        const double bfro = bnorm;
#else
        double bfro = 0.0;  /* ||B||_F >= ||B||_2; ||B||_2 itself only when the shortcut does not decide */
        for (int a = 0; a < NX * NU; ++a) bfro += B[a] * B[a];
        bfro = sqrt(bfro);
#endif
        double ref = o->tau_rd * sqrt(fro2) * bfro;  /* ||C||_F >= ||C||_2: passing this keeps the row */
        int all = 1;
        for (int j = 0; j < kc; ++j) all &= crn[j] > ref;
        if (!all) {
            for (int j = 0; j < kc; ++j)
                for (int a = 0; a < NX; ++a) ws->En[j * NX + a] = C[cidx[j] * NX + a];
#if TK_KINEMATIC
            ref = o->tau_rd * tk_norm2(kc, NX, ws->En, NX, ws->nrm) * bnorm;
#else
            ref = o->tau_rd * tk_norm2(kc, NX, ws->En, NX, ws->nrm) * tk_norm2(NX, NU, B, NU, ws->nrm);
#endif
        }
        for (int j = 0; j < kc; ++j)
            if (all || crn[j] > ref) {
                idx[k] = cidx[j];
                rn[k++] = crn[j];
            }
    }
    ws->nrow[i] = k;
    if (k == 0) {
        ws->rank[i] = 0;
        ws->sel[i] = 1;
        return;  /* unconstrained stage: Z = I, Theta = Gamma = 0 (handled in the backward pass) */
    }
    /* row scaling (docs/method.md, 'Projection'): Es = E / ||E_j|| (es = e / ||E_j|| in stage_targets) */
    for (int j = 0; j < k; ++j) {
        scale[j] = rn[j] > o->sigma_floor ? rn[j] : 1.0;
        const int c = idx[j];
        if (c >= NMIX) {
            for (int a = 0; a < NU; ++a) ws->E[j * NU + a] = hE[(c - NMIX) * NU + a] / scale[j];
        } else if (c >= NC) {
            const int joint = (c - NC) / 2;
            const double sign = (c - NC) % 2 ? 1.0 : -1.0;  /* d(vmax -+ u)/du = -+e_j */
            for (int a = 0; a < NU; ++a) ws->E[j * NU + a] = (a == joint ? sign : 0.0) / scale[j];
        } else {
            row_times_B(ws, i, C + c * NX, cb);
            for (int a = 0; a < NU; ++a) ws->E[j * NU + a] = cb[a] / scale[j];
        }
    }
    /* thin SVD by one-sided Jacobi: E <- Es V (orthogonal columns), V full */
    const int sweeps = tk_jacobi_svd(k, NU, ws->E, NU, ws->V, ws->sv, 60);
    ws->sel[i] = sweeps == 0;  /* no rotation: V = I, Z is a selection of columns of I */
    double smax = 0.0;
    for (int j = 0; j < NU; ++j) smax = ws->sv[j] > smax ? ws->sv[j] : smax;
    const double thr = o->tau_rank * (smax > o->sigma_floor ? smax : o->sigma_floor);
    /* pinv = V_r Sigma_r^-1 U_r^T = sum_{sigma_j > thr} v_j (Es v_j)^T / sigma_j^2; Z = the other v_j */
    int rank = 0, p = 0;
    for (int j = 0; j < k; ++j)
        for (int a = 0; a < NU; ++a) pinv[j * NU + a] = 0.0;
    for (int col = 0; col < NU; ++col) {
        if (ws->sv[col] > thr) {
            const double inv2 = 1.0 / (ws->sv[col] * ws->sv[col]);
            for (int a = 0; a < NU; ++a) {
                const double va = ws->V[a * NU + col] * inv2;
                for (int j = 0; j < k; ++j) pinv[j * NU + a] += va * ws->E[j * NU + col];
            }
            ++rank;
        }
    }
    int *F = ws->freeidx + (size_t)i * NU;
    for (int col = 0; col < NU; ++col)
        if (!(ws->sv[col] > thr)) {
            for (int a = 0; a < NU; ++a) Z[a * NU + p] = ws->V[a * NU + col];
            F[p] = col;
            ++p;
        }
    ws->rank[i] = rank;
    /* Gamma = -pinv Fs, Fs = F / scale: F = C A for a state row (TK_KINEMATIC: C, whose columns are
     * structurally sparse, tk_drho_ptr/col: a joint row has one entry), 0 for a control-bound row, hF
     * for a mixed row */
    double PF[UX];
    for (int a = 0; a < UX; ++a) PF[a] = 0.0;
    for (int j = 0; j < k; ++j) {
        const int c = idx[j];
        if (c >= NMIX) {
            for (int b = 0; b < NX; ++b) {
                const double f = hF[(c - NMIX) * NX + b] / scale[j];
                for (int a = 0; a < NU; ++a) PF[a * NX + b] += pinv[j * NU + a] * f;
            }
            continue;
        }
        if (c >= NC) continue;
#if TK_KINEMATIC
        for (int e = tk_drho_ptr[c]; e < tk_drho_ptr[c + 1]; ++e) {
            const int b = tk_drho_col[e];
            const double f = C[c * NX + b] / scale[j];
            for (int a = 0; a < NU; ++a) PF[a * NX + b] += pinv[j * NU + a] * f;
        }
#else
        const double *A = ws->A + (size_t)i * XX;
        double ca[NX];
        for (int b = 0; b < NX; ++b) ca[b] = 0.0;
        for (int e = tk_drho_ptr[c]; e < tk_drho_ptr[c + 1]; ++e) {
            const int jj = tk_drho_col[e];
            const double cj = C[c * NX + jj];
            for (int b = 0; b < NX; ++b) ca[b] += cj * A[jj * NX + b];
        }
        for (int b = 0; b < NX; ++b) {
            const double f = ca[b] / scale[j];
            for (int a = 0; a < NU; ++a) PF[a * NX + b] += pinv[j * NU + a] * f;
        }
#endif
    }
    for (int a = 0; a < UX; ++a) Gamma[a] = -PF[a];
    stage_targets(ws, i);
}

/* Re-project the stages whose active rows changed since the last projection of this model; on a
 * new model, a stage with the same active rows, all of constant Jacobian (joint-window rows of a
 * kinematic problem, control-bound rows; not the mixed rows), only gets new targets. */
static void project(tk_workspace *ws)
{
    ws->proj_hi = -1;
    for (int i = 0; i < ws->N; ++i) {
        const unsigned char *act = ws->active + (size_t)(i + 1) * NR;
        unsigned char *used = ws->proj_active + (size_t)i * NR;
        if (ws->proj_any && memcmp(act, used, NR) == 0) {
            if (ws->proj_valid) continue;
            int constant = 1;  /* a state row's E = C B_i, F = C A_i: constant only where B, A are */
            for (int c = 0; c < NC; ++c) constant &= !act[c] || (TK_KINEMATIC && tk_drho_const[c]);
            for (int c = NMIX; c < NR; ++c) constant &= !act[c];
            if (constant) {
                stage_targets(ws, i);
                continue;
            }
        }
        memcpy(used, act, NR);
        project_stage(ws, i);
        ++ws->n_projected;
        ws->proj_hi = i;
    }
    ws->proj_valid = ws->proj_any = 1;
}

/* ------------------------------------------------------------------------------------------ */
/* backward Riccati pass (lq.backward_pass, docs/method.md, 'Riccati recursion')                    */
/*
 * With A = I, B = dt I, b = 0 the stage quantities of 'Riccati recursion' are those of the full input space,
 *     Hu = R + dt^2 S',  Gu = P + dt S',  gu = r + dt s',
 * seen through the substitution du = Theta + Gamma dx + Z v (docs/method.md, 'Riccati recursion'):
 *     H = Z^T Hu Z,  G = Z^T (Gu + Hu Gamma),  g = Z^T (gu + Hu Theta)
 * (the matrices of lq.backward_pass, computed in fewer operations). Shat = Q_t + A_t^T S' A_t and
 * shat = q_t + A_t^T s_plus only change on the support of Theta and Gamma (the pinned joints for
 * joint-window rows). Joint-window rows give a selection Z (columns of I: the SVD needs no
 * rotation), and the reduced matrices are then gathered, not multiplied. The stages above the
 * highest re-projected one are reused (see solve_lq).
 */

/* Riccati core on the reduced stage, embedded in fixed-size NU x NU arrays: coordinates j with
 * act[j] = 0 are padding (identity rows in H, zero rows in G and g), so every loop has the
 * compile-time extent NU and the padded rows of L, l come out exactly zero.
 * With the Cholesky factor C of H + mu I: L = -(C C^T)^-1 G, l = -(C C^T)^-1 g, and since
 * H L = -G - mu L, the regularised value function of docs/method.md, 'Riccati recursion',
 *     S = Shat + L^T H L + L^T G + G^T L,   s = shat + L^T H l + L^T g + G^T l,
 * reduces to
 *     S = Shat + (G - mu L)^T L,   s = shat + (G - mu L)^T l,
 * where Shat = Q_t + A_t^T S' A_t and shat = q_t + A_t^T s_plus. S is symmetrised as in NumPy.
 * C: NU x NU, G, L: NU x NX, g, l: NU; Shat, S: NX x NX, shat, s: NX.
 * Returns 1 if H + mu I is not positive definite on the active coordinates. */
static inline int riccati_core(double *C, const double *G, const double *g, const unsigned char *act,
                               double mu, const double *Shat, const double *shat, double *S, double *s,
                               double *L, double *l)
{
    double inv[NU], Y[UX], y[NU];
    for (int j = 0; j < NU; ++j)
        if (act[j]) C[j * NU + j] += mu;
    /* Cholesky, lower triangle */
    for (int j = 0; j < NU; ++j) {
        double d = C[j * NU + j];
        for (int k = 0; k < j; ++k) d -= C[j * NU + k] * C[j * NU + k];
        if (!(d > 0.0)) return 1;  /* padding pivots are exactly 1 */
        d = sqrt(d);
        C[j * NU + j] = d;
        inv[j] = 1.0 / d;
        for (int i = j + 1; i < NU; ++i) {
            double v = C[i * NU + j];
            for (int k = 0; k < j; ++k) v -= C[i * NU + k] * C[j * NU + k];
            C[i * NU + j] = v * inv[j];
        }
    }
    /* Y = C^-1 G, y = C^-1 g (rows as vectors: NX independent chains) */
    for (int a = 0; a < NU; ++a) {
        double t = g[a], row[NX];
        for (int b = 0; b < NX; ++b) row[b] = G[a * NX + b];
        for (int c = 0; c < a; ++c) {
            const double cac = C[a * NU + c];
            t -= cac * y[c];
            for (int b = 0; b < NX; ++b) row[b] -= cac * Y[c * NX + b];
        }
        y[a] = t * inv[a];
        for (int b = 0; b < NX; ++b) Y[a * NX + b] = row[b] * inv[a];
    }
    /* L = -C^-T Y, l = -C^-T y */
    for (int a = NU - 1; a >= 0; --a) {
        double t = -y[a], row[NX];
        for (int b = 0; b < NX; ++b) row[b] = -Y[a * NX + b];
        for (int c = a + 1; c < NU; ++c) {
            const double cca = C[c * NU + a];
            t -= cca * l[c];
            for (int b = 0; b < NX; ++b) row[b] -= cca * L[c * NX + b];
        }
        l[a] = t * inv[a];
        for (int b = 0; b < NX; ++b) L[a * NX + b] = row[b] * inv[a];
    }
    /* X = (G - mu L)^T L (symmetric: G^T L = -G^T (H + mu I)^-1 G; only b <= a is formed),
     * x = (G - mu L)^T l */
    double X[XX], x[NX];
    for (int a = 0; a < NX; ++a) {
        x[a] = 0.0;
        for (int b = 0; b <= a; ++b) X[a * NX + b] = 0.0;
    }
    for (int c = 0; c < NU; ++c) {
        for (int a = 0; a < NX; ++a) {
            const double gm = G[c * NX + a] - mu * L[c * NX + a];
            x[a] += gm * l[c];
            for (int b = 0; b <= a; ++b) X[a * NX + b] += gm * L[c * NX + b];
        }
    }
    /* S = sym(Shat) + X, mirrored from the lower triangle */
    for (int a = 0; a < NX; ++a) {
        for (int b = 0; b <= a; ++b)
            S[a * NX + b] = S[b * NX + a] = 0.5 * (Shat[a * NX + b] + Shat[b * NX + a]) + X[a * NX + b];
        s[a] = shat[a] + x[a];
    }
    return 0;
}

/* The constrained stage's policy through its nullspace basis Z (NU x NU, the first p columns free):
 * H = Z^T Hu Z (symmetrised), G = Z^T GG, g = Z^T gg in the first p coordinates (the others padding),
 * the Riccati core, then k = Theta + Z l, K = Gamma + Z L (lq.backward_pass). Hu: NU x NU, GG: NU x NX,
 * gg: NU. Returns 1 if H + mu I is not positive definite. */
static int nullspace_stage(const double *Hu, const double *GG, const double *gg, const double *Z, int p,
                           const double *Th, const double *Ga, double mu, const double *Shat, const double *shat,
                           double *S, double *s, double *K, double *k)
{
    double HZ[UU], C2[UU], G2[UX], g2[NU], L[UX], l[NU];
    unsigned char act[NU];
    for (int a = 0; a < NU; ++a) act[a] = a < p;
    for (int a = 0; a < NU; ++a)
        for (int j = 0; j < NU; ++j) {
            double v = 0.0;
            if (j < p)
                for (int c = 0; c < NU; ++c) v += Hu[a * NU + c] * Z[c * NU + j];
            HZ[a * NU + j] = v;
        }
    for (int j = 0; j < NU; ++j) {
        double t = 0.0;
        if (j < p)
            for (int c = 0; c < NU; ++c) t += Z[c * NU + j] * gg[c];
        g2[j] = t;
        for (int b = 0; b < NX; ++b) {
            double v = 0.0;
            if (j < p)
                for (int c = 0; c < NU; ++c) v += Z[c * NU + j] * GG[c * NX + b];
            G2[j * NX + b] = v;
        }
    }
    for (int j = 0; j < NU; ++j)
        for (int jj = 0; jj <= j; ++jj) {
            double v = (double)(j == jj);
            if (j < p && jj < p) {
                double x = 0.0, w = 0.0;
                for (int c = 0; c < NU; ++c) {
                    x += Z[c * NU + j] * HZ[c * NU + jj];
                    w += Z[c * NU + jj] * HZ[c * NU + j];
                }
                v = 0.5 * (x + w);
            }
            C2[j * NU + jj] = C2[jj * NU + j] = v;
        }
    if (riccati_core(C2, G2, g2, act, mu, Shat, shat, S, s, L, l)) return 1;
    for (int a = 0; a < NU; ++a) {
        double t = 0.0, row[NX];
        for (int b = 0; b < NX; ++b) row[b] = 0.0;
        for (int j = 0; j < p; ++j) {
            t += Z[a * NU + j] * l[j];
            for (int b = 0; b < NX; ++b) row[b] += Z[a * NU + j] * L[j * NX + b];
        }
        k[a] = Th[a] + t;
        for (int b = 0; b < NX; ++b) K[a * NX + b] = Ga[a * NX + b] + row[b];
    }
    return 0;
}

#if TK_KINEMATIC
/* One backward stage; returns 1 if the reduced Hessian + mu I is not positive definite. */
static int stage(tk_workspace *ws, int i, double mu)
{
    double C[MM], G[MM], g[M], Shat[MM], shat[M];
    unsigned char act[M];
    const double *Sn = ws->S + (size_t)(i + 1) * MM, *sn = ws->s + (size_t)(i + 1) * M;
    const double *Q = LQ_Q(ws, i), *q = LQ_q(ws, i);
    const double *R = STAGE_R(ws, i), *r = ws->r + (size_t)i * M;
#if !TK_P_ZERO
    const double *P = ws->P + (size_t)i * MM;
#endif
    double *K = ws->K + (size_t)i * MM, *k = ws->k + (size_t)i * M;
    double *S = ws->S + (size_t)i * MM, *s = ws->s + (size_t)i * M;
    /* full input space: C = Hu = R + dt^2 S', G = Gu = P + dt S', g = gu = r + dt s';
     * Shat = Q + S', shat = q + s' (the unconstrained A_t = I) */
    for (int a = 0; a < M; ++a) {
        act[a] = 1;
        g[a] = r[a] + DT * sn[a];
        shat[a] = q[a] + sn[a];
        for (int b = 0; b < M; ++b) {
            const double ds = DT * Sn[a * M + b];
#if TK_R_DIAG
            C[a * M + b] = ds * DT;
#else
            C[a * M + b] = R[a * M + b] + ds * DT;
#endif
#if TK_P_ZERO
            G[a * M + b] = ds;
#else
            G[a * M + b] = P[a * M + b] + ds;
#endif
            Shat[a * M + b] = Q[a * M + b] + Sn[a * M + b];
        }
#if TK_R_DIAG
        C[a * M + a] += R[a * M + a];
#endif
    }
    if (ws->nrow[i] == 0) return riccati_core(C, G, g, act, mu, Shat, shat, S, s, K, k);

    /* constrained: du = Theta + Gamma dx + Z v; Theta and Gamma vanish outside the support T */
    const int p = M - ws->rank[i];
    const double *Th = ws->Theta + (size_t)i * M, *Ga = ws->Gamma + (size_t)i * MM;
    const int *T = ws->supp + (size_t)i * M, nt = ws->nsupp[i];
    unsigned char inT[M];
    for (int a = 0; a < M; ++a) inT[a] = 0;
    for (int c = 0; c < nt; ++c) inT[T[c]] = 1;
    double At[MM], W[MM], sp[M], rth[M];  /* At, W: nt x nt and M x nt blocks on the support */
    for (int cc = 0; cc < nt; ++cc)
        for (int bb = 0; bb < nt; ++bb) At[cc * M + bb] = (cc == bb) + DT * Ga[T[cc] * M + T[bb]];
    /* W = S' A_t on the columns T; sp = s' + S' (dt Theta); r_theta = r + R Theta on T */
    for (int a = 0; a < M; ++a) {
        double u = sn[a];
        for (int cc = 0; cc < nt; ++cc) u += Sn[a * M + T[cc]] * (DT * Th[T[cc]]);
        sp[a] = u;
        for (int bb = 0; bb < nt; ++bb) {
            double v = 0.0;
            for (int cc = 0; cc < nt; ++cc) v += Sn[a * M + T[cc]] * At[cc * M + bb];
            W[a * M + bb] = v;
        }
    }
    for (int cc = 0; cc < nt; ++cc) {
        double t = r[T[cc]];
        for (int ee = 0; ee < nt; ++ee) t += R[T[cc] * M + T[ee]] * Th[T[ee]];
        rth[cc] = t;
    }
    /* Shat = Q + A_t^T S' A_t + Gamma^T R Gamma (+ Gamma^T P + P^T Gamma);
     * shat = q + Gamma^T r_theta (+ P^T Theta) + A_t^T sp */
    for (int a = 0; a < M; ++a) {
        if (!inT[a]) {
            for (int bb = 0; bb < nt; ++bb) Shat[a * M + T[bb]] = Q[a * M + T[bb]] + W[a * M + bb];
            shat[a] = q[a] + sp[a];
        }
    }
    for (int aa = 0; aa < nt; ++aa) {
        const int a = T[aa];
        double row[M];
        for (int b = 0; b < M; ++b) row[b] = 0.0;
        for (int cc = 0; cc < nt; ++cc) {
            const double atc = At[cc * M + aa];
            for (int b = 0; b < M; ++b) row[b] += atc * Sn[T[cc] * M + b];
        }
        for (int bb = 0; bb < nt; ++bb) {
            double v = 0.0;
            for (int cc = 0; cc < nt; ++cc) v += At[cc * M + aa] * W[T[cc] * M + bb];
            row[T[bb]] = v;
        }
        for (int bb = 0; bb < nt; ++bb) {
            double v = 0.0;
            for (int cc = 0; cc < nt; ++cc) {
                double rg = 0.0;
                for (int ee = 0; ee < nt; ++ee) rg += R[T[cc] * M + T[ee]] * Ga[T[ee] * M + T[bb]];
                v += Ga[T[cc] * M + a] * rg;
            }
            row[T[bb]] += v;
        }
        for (int b = 0; b < M; ++b) Shat[a * M + b] = Q[a * M + b] + row[b];
        double t = q[a], u = 0.0;
        for (int cc = 0; cc < nt; ++cc) {
            t += Ga[T[cc] * M + a] * rth[cc];
            u += At[cc * M + aa] * sp[T[cc]];
        }
        shat[a] = t + u;
    }
#if !TK_P_ZERO
    for (int a = 0; a < M; ++a) {
        double t = 0.0;
        for (int cc = 0; cc < nt; ++cc) t += P[T[cc] * M + a] * Th[T[cc]];
        shat[a] += t;
    }
    for (int aa = 0; aa < nt; ++aa) {
        const int a = T[aa];
        for (int b = 0; b < M; ++b) {
            double v = 0.0;
            for (int cc = 0; cc < nt; ++cc) v += Ga[T[cc] * M + a] * P[T[cc] * M + b];
            Shat[a * M + b] += v;
            Shat[b * M + a] += v;
        }
    }
#endif
    /* g += Hu Theta, G += Hu Gamma (columns T); C still holds Hu */
    for (int a = 0; a < M; ++a) {
        double t = 0.0;
        for (int cc = 0; cc < nt; ++cc) t += C[a * M + T[cc]] * Th[T[cc]];
        g[a] += t;
        for (int bb = 0; bb < nt; ++bb) {
            double v = 0.0;
            for (int cc = 0; cc < nt; ++cc) v += C[a * M + T[cc]] * Ga[T[cc] * M + T[bb]];
            G[a * M + T[bb]] += v;
        }
    }
    double L[MM], l[M];
    if (ws->sel[i]) {
        /* Z = columns F of I: the fixed coordinates become padding */
        for (int a = 0; a < M; ++a) act[a] = 0;
        const int *F = ws->freeidx + (size_t)i * M;
        for (int j = 0; j < p; ++j) act[F[j]] = 1;
        for (int a = 0; a < M; ++a)
            if (!act[a]) {
                g[a] = 0.0;
                for (int b = 0; b < M; ++b) {
                    G[a * M + b] = 0.0;
                    C[a * M + b] = C[b * M + a] = 0.0;
                }
                C[a * M + a] = 1.0;
            }
        if (riccati_core(C, G, g, act, mu, Shat, shat, S, s, L, l)) return 1;
        for (int a = 0; a < M; ++a) {
            k[a] = Th[a] + l[a];
            for (int b = 0; b < M; ++b) K[a * M + b] = Ga[a * M + b] + L[a * M + b];
        }
        return 0;
    }
    /* general Z (C holds Hu, G and g the substituted GG and gg) */
    return nullspace_stage(C, G, g, ws->Z + (size_t)i * MM, p, Th, Ga, mu, Shat, shat, S, s, K, k);
}

#else
/* One backward stage with the dense A_i, B_i of the model (lq.backward_pass, 'Riccati recursion'); returns 1 if
 * the reduced Hessian + mu I is not positive definite. With the full input space's
 *     Hu = R + B^T S' B,  Gu = P + B^T S' A,  gu = r + B^T s',
 * the substitution du = Theta + Gamma dx + Z v (A_t = A + B Gamma, b_t = B Theta) gives
 *     H = Z^T Hu Z,  G = Z^T (Gu + Hu Gamma),  g = Z^T (gu + Hu Theta),
 *     Shat = Q + Gamma^T R Gamma + Gamma^T P + P^T Gamma + A_t^T S' A_t,
 *     shat = q + Gamma^T (r + R Theta) + P^T Theta + A_t^T (s' + S' b_t)
 * (the matrices of lq.backward_pass, in fewer operations). */
static int stage(tk_workspace *ws, int i, double mu)
{
    const double *Sn = ws->S + (size_t)(i + 1) * XX, *sn = ws->s + (size_t)(i + 1) * NX;
    const double *A = ws->A + (size_t)i * XX, *B = ws->B + (size_t)i * NX * NU;
    const double *Q = LQ_Q(ws, i), *q = LQ_q(ws, i);
    const double *R = STAGE_R(ws, i), *r = ws->r + (size_t)i * NU;
    double *K = ws->K + (size_t)i * UX, *k = ws->k + (size_t)i * NU;
    double *S = ws->S + (size_t)i * XX, *s = ws->s + (size_t)i * NX;
    double SA[XX], SB[NX * NU], Hu[UU], Gu[UX], gu[NU], Shat[XX], shat[NX];
    unsigned char act[NU];
    /* SA = S' A, SB = S' B */
    for (int a = 0; a < NX; ++a) {
        for (int b = 0; b < NX; ++b) SA[a * NX + b] = 0.0;
        for (int b = 0; b < NU; ++b) SB[a * NU + b] = 0.0;
        for (int c = 0; c < NX; ++c) {
            const double sac = Sn[a * NX + c];
            for (int b = 0; b < NX; ++b) SA[a * NX + b] += sac * A[c * NX + b];
            for (int b = 0; b < NU; ++b) SB[a * NU + b] += sac * B[c * NU + b];
        }
    }
    /* Hu = R + B^T SB (symmetrised), Gu = P + B^T SA, gu = r + B^T s' */
    for (int a = 0; a < NU; ++a) {
        double t = r[a];
        for (int c = 0; c < NX; ++c) t += B[c * NU + a] * sn[c];
        gu[a] = t;
        for (int b = 0; b < NX; ++b) {
#if TK_P_ZERO
            double v = 0.0;
#else
            double v = ws->P[(size_t)i * UX + a * NX + b];
#endif
            for (int c = 0; c < NX; ++c) v += B[c * NU + a] * SA[c * NX + b];
            Gu[a * NX + b] = v;
        }
        for (int b = 0; b <= a; ++b) {
            double v = 0.0, w = 0.0;
            for (int c = 0; c < NX; ++c) {
                v += B[c * NU + a] * SB[c * NU + b];
                w += B[c * NU + b] * SB[c * NU + a];
            }
            Hu[a * NU + b] = Hu[b * NU + a] = 0.5 * ((R[a * NU + b] + v) + (R[b * NU + a] + w));
        }
    }
    if (ws->nrow[i] == 0) {
        /* Z = I, Theta = Gamma = 0: Shat = Q + A^T SA, shat = q + A^T s' */
        for (int a = 0; a < NX; ++a) {
            double t = q[a];
            for (int c = 0; c < NX; ++c) t += A[c * NX + a] * sn[c];
            shat[a] = t;
            for (int b = 0; b < NX; ++b) {
                double v = Q[a * NX + b];
                for (int c = 0; c < NX; ++c) v += A[c * NX + a] * SA[c * NX + b];
                Shat[a * NX + b] = v;
            }
        }
        for (int a = 0; a < NU; ++a) act[a] = 1;
        return riccati_core(Hu, Gu, gu, act, mu, Shat, shat, S, s, K, k);
    }
    const int p = NU - ws->rank[i];
    const double *Th = ws->Theta + (size_t)i * NU, *Ga = ws->Gamma + (size_t)i * UX, *Z = ws->Z + (size_t)i * UU;
    /* A_t = A + B Gamma, S'A_t = SA + SB Gamma, b_t = B Theta, s_plus = s' + S' b_t */
    double At[XX], SAt[XX], bt[NX], sp[NX];
    for (int a = 0; a < NX; ++a) {
        double t = 0.0;
        for (int c = 0; c < NU; ++c) t += B[a * NU + c] * Th[c];
        bt[a] = t;
        for (int b = 0; b < NX; ++b) {
            double v = A[a * NX + b], w = SA[a * NX + b];
            for (int c = 0; c < NU; ++c) {
                v += B[a * NU + c] * Ga[c * NX + b];
                w += SB[a * NU + c] * Ga[c * NX + b];
            }
            At[a * NX + b] = v;
            SAt[a * NX + b] = w;
        }
    }
    for (int a = 0; a < NX; ++a) {
        double t = sn[a];
        for (int c = 0; c < NX; ++c) t += Sn[a * NX + c] * bt[c];
        sp[a] = t;
    }
    /* RG = R Gamma (+ P), rth = r + R Theta */
    double RG[UX], rth[NU];
    for (int a = 0; a < NU; ++a) {
        double t = r[a];
        for (int c = 0; c < NU; ++c) t += R[a * NU + c] * Th[c];
        rth[a] = t;
        for (int b = 0; b < NX; ++b) {
            double v = 0.0;
            for (int c = 0; c < NU; ++c) v += R[a * NU + c] * Ga[c * NX + b];
            RG[a * NX + b] = v;
        }
    }
    /* Shat = Q + Gamma^T (R Gamma) + Gamma^T P + P^T Gamma + A_t^T S'A_t; shat = q + Gamma^T rth + P^T Theta
     * + A_t^T sp */
    for (int a = 0; a < NX; ++a) {
        double t = q[a];
        for (int c = 0; c < NU; ++c) t += Ga[c * NX + a] * rth[c];
#if !TK_P_ZERO
        const double *P = ws->P + (size_t)i * UX;
        for (int c = 0; c < NU; ++c) t += P[c * NX + a] * Th[c];
#endif
        for (int c = 0; c < NX; ++c) t += At[c * NX + a] * sp[c];
        shat[a] = t;
        for (int b = 0; b < NX; ++b) {
            double v = Q[a * NX + b];
            for (int c = 0; c < NU; ++c) {
                v += Ga[c * NX + a] * RG[c * NX + b];
#if !TK_P_ZERO
                v += Ga[c * NX + a] * P[c * NX + b] + P[c * NX + a] * Ga[c * NX + b];
#endif
            }
            for (int c = 0; c < NX; ++c) v += At[c * NX + a] * SAt[c * NX + b];
            Shat[a * NX + b] = v;
        }
    }
    /* gg = gu + Hu Theta, GG = Gu + Hu Gamma; then H = Z^T Hu Z, G = Z^T GG, g = Z^T gg in the first p
     * coordinates (the others padding) */
    double gg[NU], GG[UX];
    for (int a = 0; a < NU; ++a) {
        double t = gu[a];
        for (int c = 0; c < NU; ++c) t += Hu[a * NU + c] * Th[c];
        gg[a] = t;
        for (int b = 0; b < NX; ++b) {
            double v = Gu[a * NX + b];
            for (int c = 0; c < NU; ++c) v += Hu[a * NU + c] * Ga[c * NX + b];
            GG[a * NX + b] = v;
        }
    }
    return nullspace_stage(Hu, GG, gg, Z, p, Th, Ga, mu, Shat, shat, S, s, K, k);
}
#endif

/* Backward pass for stages hi..0 (stages above hi are still valid). Returns 1 on failure. */
static int backward(tk_workspace *ws, double mu, int hi)
{
    const int N = ws->N;
    if (hi >= N - 1) {
        hi = N - 1;
        double *S = ws->S + (size_t)N * XX, *s = ws->s + (size_t)N * NX;
        for (int a = 0; a < NX; ++a) {
            const double *QN = ws->exN ? ws->QNl : ws->QN, *qN = ws->exN ? ws->qNl : ws->qN;
            for (int b = 0; b < NX; ++b) S[a * NX + b] = 0.5 * (QN[a * NX + b] + QN[b * NX + a]);
            s[a] = qN[a];
        }
    }
    for (int i = hi; i >= 0; --i) {
        ++ws->n_backward_stages;
#if defined(__GNUC__)
        if (i >= 2) {  /* the sweep runs down in memory, which hardware prefetchers follow poorly */
            const char *pq = (const char *)(ws->Q + (size_t)(i - 2) * XX);
            for (size_t off = 0; off < sizeof(double) * XX; off += 64) __builtin_prefetch(pq + off);
        }
#endif
        if (stage(ws, i, mu)) return 1;
    }
    return 0;
}

/* ------------------------------------------------------------------------------------------ */
/* linear forward pass, multipliers (lq.forward_pass_linear, lq.row_multipliers)                */

/* ProjectedILQR.row_change: drho dx for the clearances (drho rows are structurally sparse),
 * -du_j / +du_j for the velocity rows and E du + F dx for the mixed rows of stage i - 1 at row stages
 * i = 1..N (0 at stage 0), into chg ((N + 1) * NR) */
static void row_change(const tk_workspace *ws, const double *dx, const double *du, double *chg_all)
{
    for (int i = 0; i <= ws->N; ++i) {
        double t[NCA];
        double *chg = chg_all + (size_t)i * NR;
        tk_drho_times(ws->drho + (size_t)i * NC * NX, dx + (size_t)i * NX, t);
        for (int c = 0; c < NC; ++c) chg[c] = t[c];
        if (i == 0) {
            for (int c = NC; c < NR; ++c) chg[c] = 0.0;
        } else {
            const double *u = du + (size_t)(i - 1) * NU;
            for (int j = 0; j < NU; ++j) {
                chg[NC + 2 * j] = -u[j];
                chg[NC + 2 * j + 1] = u[j];
            }
            const double *x = dx + (size_t)(i - 1) * NX;
            for (int k = 0; k < NI; ++k) {
                const double *E = ws->hE + ((size_t)(i - 1) * NI + k) * NU, *F = ws->hF + ((size_t)(i - 1) * NI + k) * NX;
                double e = 0.0, f = 0.0;
                for (int a = 0; a < NU; ++a) e += E[a] * u[a];
                for (int a = 0; a < NX; ++a) f += F[a] * x[a];
                chg[NMIX + k] = e + f;
            }
        }
    }
}

/* dx_{i+1} = A_i dx_i + B_i du_i (dx + dt du when TK_KINEMATIC) */
static inline void propagate(const tk_workspace *ws, int i, const double *x, const double *u, double *xn)
{
#if TK_KINEMATIC
    (void)ws;
    (void)i;
    for (int a = 0; a < NX; ++a) xn[a] = x[a] + DT * u[a];
#else
    const double *A = ws->A + (size_t)i * XX, *B = ws->B + (size_t)i * NX * NU;
    for (int a = 0; a < NX; ++a) {
        double t = 0.0, v = 0.0;
        for (int b = 0; b < NX; ++b) t += A[a * NX + b] * x[b];
        for (int b = 0; b < NU; ++b) v += B[a * NU + b] * u[b];
        xn[a] = t + v;
    }
#endif
}

static void forward_and_multipliers(tk_workspace *ws)
{
    const int N = ws->N;
    double *dx = ws->dx, *du = ws->du;
    for (int a = 0; a < NX; ++a) dx[a] = 0.0;
    for (int i = 0; i < N; ++i) {
        const double *Ki = ws->K + (size_t)i * UX, *ki = ws->k + (size_t)i * NU, *x = dx + (size_t)i * NX;
        double *u = du + (size_t)i * NU, *xn = dx + (size_t)(i + 1) * NX;
        for (int a = 0; a < NU; ++a) {
            double fb = 0.0;
            for (int b = 0; b < NX; ++b) fb += Ki[a * NX + b] * x[b];
            u[a] = ki[a] + fb;
        }
        propagate(ws, i, x, u, xn);
    }
    /* lam = -nu for the active rows (0 elsewhere, and for rows not enforced); lam_max = the largest
     * over the active rows, initial 0 (np.max(lam[active], initial=0.0): NaN propagates) */
    const size_t n1 = (size_t)(N + 1) * NR;
    for (size_t ic = 0; ic < n1; ++ic) ws->lam[ic] = 0.0;
    double lam_max = 0.0;
    for (int i = 0; i < N; ++i) {
        const int k = ws->nrow[i];
        if (!k) continue;
        /* the gradient on du_i: r + R du + P dx + B^T (s' + S' dx') (lq.row_multipliers) */
        const double *Sn = ws->S + (size_t)(i + 1) * XX, *sn = ws->s + (size_t)(i + 1) * NX;
        const double *xn = dx + (size_t)(i + 1) * NX, *u = du + (size_t)i * NU;
        const double *r = ws->r + (size_t)i * NU, *R = STAGE_R(ws, i);
        double grad[NU], cs[NX];
        for (int a = 0; a < NX; ++a) {
            double t = sn[a];
            for (int b = 0; b < NX; ++b) t += Sn[a * NX + b] * xn[b];
            cs[a] = t;
        }
        for (int a = 0; a < NU; ++a) {
#if TK_R_DIAG
            double t = r[a] + R[a * NU + a] * u[a];
#else
            double t = r[a];
            for (int b = 0; b < NU; ++b) t += R[a * NU + b] * u[b];
#endif
#if !TK_P_ZERO
            const double *P = ws->P + (size_t)i * UX, *x = dx + (size_t)i * NX;
            for (int b = 0; b < NX; ++b) t += P[a * NX + b] * x[b];
#endif
#if TK_KINEMATIC
            grad[a] = t + DT * cs[a];
#else
            const double *B = ws->B + (size_t)i * NX * NU;
            double bc = 0.0;
            for (int b = 0; b < NX; ++b) bc += B[b * NU + a] * cs[b];
            grad[a] = t + bc;
#endif
        }
        const double *pinv = ws->pinv + (size_t)i * NU * NR;
        const double *scale = ws->scale + (size_t)i * NR;
        const int *idx = ws->rowidx + (size_t)i * NR;
        for (int j = 0; j < k; ++j) {
            double t = 0.0;
            for (int a = 0; a < NU; ++a) t += pinv[j * NU + a] * grad[a];
            const double nu = -t / scale[j];  /* state row: nu_state[i + 1]; input row: nu_input[i] */
            const double lam = -nu;
            ws->lam[(size_t)(i + 1) * NR + idx[j]] = lam;
            lam_max = (lam > lam_max || isnan(lam)) ? lam : lam_max;
        }
    }
    ws->lam_max = lam_max;
    row_change(ws, dx, du, ws->chg);
}

/* ProjectedILQR.elastic_depth: sum max(0, -(rho + chg)) over the elastic rows, their violation after
 * the step of the last LQ solve to first order */
static double elastic_depth(const tk_workspace *ws)
{
    double after = 0.0;
    for (int i = 1; i <= ws->N; ++i)
        for (int c = 0; c < NC; ++c)
            if (ELASTIC(ws, i, c)) {
                const size_t ic = (size_t)i * NR + c;
                after += pos_part(-(ws->rho[ic] + ws->chg[ic]));
            }
    return after;
}

/* ProjectedILQR.deepens: the step of the last LQ solve leaves the elastic rows no less violated to
 * first order, sum max(0, -(rho + chg)) >= sum -rho over them */
static int deepens(const tk_workspace *ws)
{
    double before = 0.0;
    for (int i = 1; i <= ws->N; ++i)
        for (int c = 0; c < NC; ++c)
            if (ELASTIC(ws, i, c)) before += -ws->rho[(size_t)i * NR + c];
    return elastic_depth(ws) >= before;
}

/* The cost model's change along the step (dx, du) of ws: its linear part g.d and its quadratic part
 * 1/2 d^T H d (ProjectedILQR.model_decrease's) */
static void cost_change(const tk_workspace *ws, double *linear_out, double *quadratic_out)
{
    const int N = ws->N;
    const double *dx = ws->dx, *du = ws->du;
    double lq = 0.0, lr = 0.0, qQ = 0.0, qR = 0.0, qP = 0.0;
    for (int i = 0; i < N; ++i) {
        const double *x = dx + (size_t)i * NX, *u = du + (size_t)i * NU;
        const double *q = ws->q + (size_t)i * NX, *r = ws->r + (size_t)i * NU;
        const double *Q = ws->Q + (size_t)i * XX, *R = STAGE_R(ws, i);
#if TK_KINEMATIC  /* NX = NU: one loop, in the order the tests' bitwise-identical benchmarks were set with */
        for (int a = 0; a < M; ++a) {
            lq += q[a] * x[a];
            lr += r[a] * u[a];
            double Qx = 0.0;
            for (int b = 0; b < M; ++b) Qx += Q[a * M + b] * x[b];
            qQ += x[a] * Qx;
#if TK_R_DIAG
            qR += u[a] * (R[a * M + a] * u[a]);
#else
            double Ru = 0.0;
            for (int b = 0; b < M; ++b) Ru += R[a * M + b] * u[b];
            qR += u[a] * Ru;
#endif
#if !TK_P_ZERO
            const double *P = ws->P + (size_t)i * MM;
            double Px = 0.0;
            for (int b = 0; b < M; ++b) Px += P[a * M + b] * x[b];
            qP += u[a] * Px;
#endif
        }
#else
        for (int a = 0; a < NX; ++a) {
            lq += q[a] * x[a];
            double Qx = 0.0;
            for (int b = 0; b < NX; ++b) Qx += Q[a * NX + b] * x[b];
            qQ += x[a] * Qx;
        }
        for (int a = 0; a < NU; ++a) {
            lr += r[a] * u[a];
            double Ru = 0.0;
            for (int b = 0; b < NU; ++b) Ru += R[a * NU + b] * u[b];
            qR += u[a] * Ru;
#if !TK_P_ZERO
            const double *P = ws->P + (size_t)i * UX;
            double Px = 0.0;
            for (int b = 0; b < NX; ++b) Px += P[a * NX + b] * x[b];
            qP += u[a] * Px;
#endif
        }
#endif
    }
    const double *xN = dx + (size_t)N * NX;
    double lN = 0.0, qN = 0.0;
    for (int a = 0; a < NX; ++a) {
        lN += ws->qN[a] * xN[a];
        double Qx = 0.0;
        for (int b = 0; b < NX; ++b) Qx += ws->QN[a * NX + b] * xN[b];
        qN += xN[a] * Qx;
    }
    *linear_out = (lq + lr) + lN;
    *quadratic_out = ((0.5 * qQ + 0.5 * qR) + qP) + 0.5 * qN;
}

/* ProjectedILQR.model_decrease: (pred, slope) of the merit with weight w along the step (dx, du)
 * of the last LQ solve. pred = m(0) - m(d) of the quadratic model plus the penalty's change; slope =
 * the merit's directional derivative. Rows of stages 1..N. */
static void model_decrease(const tk_workspace *ws, double w, double *pred, double *slope)
{
    const int N = ws->N;
    double linear, quadratic;
    cost_change(ws, &linear, &quadratic);
    /* the penalty counts what lies past each row's tolerance: past = rho + row_tol; in the slope, rows
     * past the tolerance count their change, and so does a row that the shortest step tried
     * (alpha_min) already pushes past it (kink) */
    const double amin = ws->opt->alpha_min;
    double pen = 0.0, neg = 0.0, kink = 0.0, pot = 0.0;
    for (int i = 1; i <= N; ++i)
        for (int c = 0; c < NR; ++c) {
            const size_t ic = (size_t)i * NR + c;
            const double past = ws->rho[ic] + ws->rtol[c], ch = ws->chg[ic];
            pen += pos_part(-(past + ch)) - pos_part(-past);
            neg += past < 0 ? -ch : 0.0;
            kink += past >= 0 && past + amin * ch < 0 ? -ch : 0.0;
        }
    const double penalty = w * pen, penalty_slope = w * (neg + kink);
    double potential = 0.0;
    if (ws->opt->mode == TK_MODE_FIELD) {
        for (int i = 1; i <= N; ++i)
            for (int c = 0; c < NC; ++c) {
                const size_t ic = (size_t)i * NR + c;
                pot += khatib_slope(ws, c, ws->rho[ic]) * ws->chg[ic];
            }
        potential = ws->opt->w_U * pot;
    }
    *pred = -(((linear + quadratic) + penalty) + potential);
    *slope = (linear + penalty_slope) + potential;
}

/* ProjectedILQR._solve_lq: project, backward with the mu schedule, linear forward + multipliers.
 * Returns 1 on success; *mu is updated. */
static int solve_lq(tk_workspace *ws, double *mu)
{
    const tk_options *o = ws->opt;
    double t0 = now();
    project(ws);
    double t1 = now();
    ws->t_proj += t1 - t0;
    int ok;
    for (;;) {
        ++ws->n_backward;
        /* stages above the highest re-projected one are unchanged if mu is */
        const int hi = ws->bw_valid && ws->bw_mu == *mu ? ws->proj_hi : ws->N - 1;
        ok = !backward(ws, *mu, hi);
        ws->bw_valid = ok;
        ws->bw_mu = *mu;
        if (ok || *mu >= o->mu_max) break;
        double m2 = 10 * *mu;
        m2 = m2 > o->mu_min ? m2 : o->mu_min;
        *mu = m2 < o->mu_max ? m2 : o->mu_max;
    }
    double t2 = now();
    ws->t_bw += t2 - t1;
    if (ok) forward_and_multipliers(ws);
    ws->t_fw += now() - t2;
    return ok;
}

/* 64-bit hash of an active set (FNV-1a over 8-byte words, each followed by a xor-shift so that
 * every byte reaches every bit) */
static uint64_t active_hash(const unsigned char *a, size_t n)
{
    uint64_t h = 14695981039346656037ULL;
    size_t k = 0;
    for (; k + 8 <= n; k += 8) {
        uint64_t v;
        memcpy(&v, a + k, 8);
        h = (h ^ v) * 1099511628211ULL;
        h ^= h >> 29;
    }
    for (; k < n; ++k) h = (h ^ a[k]) * 1099511628211ULL;
    h ^= h >> 32;
    return h;
}

/* ProjectedILQR._one_per_input: of a window row and a velocity row of its joint at one stage
 * (parallel rows: pinned together they conflict), keep one in prop: the window row when both are
 * proposed, unless the velocity row alone was active in old (NULL: none was). Joint by joint, the
 * upper velocity row before the lower, as NumPy's pairs (joints without a limit have inert rows). */
static void one_per_input(const tk_workspace *ws, const unsigned char *old, unsigned char *prop)
{
    for (int i = 0; i <= ws->N; ++i) {
        unsigned char *p = prop + (size_t)i * NR;
        const unsigned char *a = old ? old + (size_t)i * NR : NULL;
        for (int j = 0; j < NU; ++j)
            for (int side = 0; side < 2; ++side) {
                const int v = NC + 2 * j + side;
                if (!p[v]) continue;
                int window_new = 0, window_old = 0, any = 0;
                for (int c = 0; c < NC; ++c)
                    if (tk_row_window_joint[c] == j) {
                        any = 1;
                        window_new |= p[c];
                        window_old |= a ? a[c] : 0;
                    }
                if (!any || !window_new) continue;  /* not both proposed */
                if (a && a[v] && !window_old) {     /* the velocity row alone was active: it stays */
                    for (int c = 0; c < NC; ++c)
                        if (tk_row_window_joint[c] == j) p[c] = 0;
                } else {
                    p[v] = 0;
                }
            }
    }
}

/* ------------------------------------------------------------------------------------------ */
/* the elastic QP of a step (l1qp.py)                                                          */

#define TK_QP_MAX_ITER 100    /* l1qp.MAX_ITER */
#define TK_QP_KAPPA 1e-2      /* l1qp.KAPPA */
#define TK_QP_FRACTION 0.995  /* l1qp.FRACTION */
#define TK_QP_GAP 1e-11       /* l1qp.GAP */
#define TK_QP_GAP_STEP 1e-6   /* l1qp.GAP_STEP */
#define TK_QP_RESIDUAL 1e-6   /* l1qp.RESIDUAL */

/* a row of the QP: stages 1..N, finite (a joint without a velocity limit has inert +inf rows), and
 * w > 0 (at w = 0 a slack costs nothing: no row constrains the step, l1qp.solve) */
#define QP_ROW(ws, i, c) ((ws)->qp_w > 0 && (i) > 0 && isfinite((ws)->rho[(size_t)(i) * NR + (c)]))

/* the Newton system's cross term of stage i: the model's P, plus the mixed rows' W E F^T (qp_newton) */
#if TK_NI > 0
#define QP_P(ws, i) ((ws)->Pq + (size_t)(i) * UX)
#define QP_HAS_P 1
#elif !TK_P_ZERO
#define QP_P(ws, i) ((ws)->P + (size_t)(i) * UX)
#define QP_HAS_P 1
#else
#define QP_HAS_P 0
#endif

#if TK_KINEMATIC
/* l1qp.riccati for A = I, B = DT I: the LQ of blocks Qt, qv (stages 0..N), Rt, rv (0..N-1), QP_P;
 * writes Kn, ddx, ddu; returns 0, or 1 where a Quu is not positive definite */
static int qp_riccati(tk_workspace *ws)
{
    const int N = ws->N;
    double V[MM], v[M], Quu[MM], rhs[M * (M + 1)];
    memcpy(V, ws->Qt + (size_t)N * MM, sizeof V);
    memcpy(v, ws->qv + (size_t)N * M, sizeof v);
    for (int i = N - 1; i >= 0; --i) {
        const double *Rt = ws->Rt + (size_t)i * MM, *ru = ws->rv + (size_t)i * M;
        for (int a = 0; a < M; ++a) {
            for (int b = 0; b < M; ++b) {
                const double BtV = DT * V[a * M + b];
                Quu[a * M + b] = Rt[a * M + b] + BtV * DT;
#if QP_HAS_P
                rhs[a * (M + 1) + b] = QP_P(ws, i)[a * M + b] + BtV;
#else
                rhs[a * (M + 1) + b] = BtV;
#endif
            }
            rhs[a * (M + 1) + M] = ru[a] + DT * v[a];
        }
        if (tk_chol(M, Quu, M)) return 1;
        tk_chol_solve(M, Quu, M, rhs, M + 1, M + 1);
        double *K = ws->Kn + (size_t)i * MM, *k = ws->kn + (size_t)i * M;
        for (int a = 0; a < M; ++a) {
            for (int b = 0; b < M; ++b) K[a * M + b] = -rhs[a * (M + 1) + b];
            k[a] = -rhs[a * (M + 1) + M];
        }
        /* V = Q + V + Qux^T K, symmetrised; v = q + v + Qux^T k (Qux = P + DT V, from rhs's copy) */
        double Qux[MM], Vn[MM];
        for (int a = 0; a < M; ++a)
            for (int b = 0; b < M; ++b) {
#if QP_HAS_P
                Qux[a * M + b] = QP_P(ws, i)[a * M + b] + DT * V[a * M + b];
#else
                Qux[a * M + b] = DT * V[a * M + b];
#endif
            }
        const double *Q = ws->Qt + (size_t)i * MM, *q = ws->qv + (size_t)i * M;
        for (int a = 0; a < M; ++a)
            for (int b = 0; b < M; ++b) {
                double t = 0.0;
                for (int c = 0; c < M; ++c) t += Qux[c * M + a] * K[c * M + b];
                Vn[a * M + b] = (Q[a * M + b] + V[a * M + b]) + t;
            }
        for (int a = 0; a < M; ++a) {
            double t = 0.0;
            for (int c = 0; c < M; ++c) t += Qux[c * M + a] * k[c];
            v[a] = (q[a] + v[a]) + t;
        }
        for (int a = 0; a < M; ++a)
            for (int b = 0; b < M; ++b) V[a * M + b] = 0.5 * (Vn[a * M + b] + Vn[b * M + a]);
    }
    for (int a = 0; a < M; ++a) ws->ddx[a] = 0.0;
    for (int i = 0; i < N; ++i) {
        const double *K = ws->Kn + (size_t)i * MM, *k = ws->kn + (size_t)i * M, *x = ws->ddx + (size_t)i * M;
        double *u = ws->ddu + (size_t)i * M, *xn = ws->ddx + (size_t)(i + 1) * M;
        for (int a = 0; a < M; ++a) {
            double fb = 0.0;
            for (int b = 0; b < M; ++b) fb += K[a * M + b] * x[b];
            u[a] = fb + k[a];
        }
        for (int a = 0; a < M; ++a) xn[a] = x[a] + DT * u[a];
    }
    return 0;
}

#else
/* l1qp.riccati with the model's dense A_i, B_i: the LQ of blocks Qt, qv (stages 0..N), Rt, rv (0..N-1),
 * QP_P; writes Kn, ddx, ddu; returns 0, or 1 where a Quu is not positive definite */
static int qp_riccati(tk_workspace *ws)
{
    const int N = ws->N;
    double V[XX], v[NX], Quu[UU], rhs[NU * (NX + 1)], BtV[UX], Qux[UX], Vn[XX], VA[XX];
    memcpy(V, ws->Qt + (size_t)N * XX, sizeof V);
    memcpy(v, ws->qv + (size_t)N * NX, sizeof v);
    for (int i = N - 1; i >= 0; --i) {
        const double *A = ws->A + (size_t)i * XX, *B = ws->B + (size_t)i * NX * NU;
        const double *Rt = ws->Rt + (size_t)i * UU, *ru = ws->rv + (size_t)i * NU;
        for (int a = 0; a < NU; ++a)
            for (int b = 0; b < NX; ++b) {
                double t = 0.0;
                for (int c = 0; c < NX; ++c) t += B[c * NU + a] * V[c * NX + b];
                BtV[a * NX + b] = t;
            }
        for (int a = 0; a < NU; ++a) {
            for (int b = 0; b < NU; ++b) {
                double t = Rt[a * NU + b];
                for (int c = 0; c < NX; ++c) t += BtV[a * NX + c] * B[c * NU + b];
                Quu[a * NU + b] = t;
            }
            for (int b = 0; b < NX; ++b) {
#if QP_HAS_P
                double t = QP_P(ws, i)[a * NX + b];
#else
                double t = 0.0;
#endif
                for (int c = 0; c < NX; ++c) t += BtV[a * NX + c] * A[c * NX + b];
                Qux[a * NX + b] = t;
                rhs[a * (NX + 1) + b] = t;
            }
            double t = ru[a];
            for (int c = 0; c < NX; ++c) t += B[c * NU + a] * v[c];
            rhs[a * (NX + 1) + NX] = t;
        }
        if (tk_chol(NU, Quu, NU)) return 1;
        tk_chol_solve(NU, Quu, NU, rhs, NX + 1, NX + 1);
        double *K = ws->Kn + (size_t)i * UX, *k = ws->kn + (size_t)i * NU;
        for (int a = 0; a < NU; ++a) {
            for (int b = 0; b < NX; ++b) K[a * NX + b] = -rhs[a * (NX + 1) + b];
            k[a] = -rhs[a * (NX + 1) + NX];
        }
        /* V = Q + A^T V A + Qux^T K, symmetrised; v = q + A^T v + Qux^T k */
        const double *Q = ws->Qt + (size_t)i * XX, *q = ws->qv + (size_t)i * NX;
        for (int a = 0; a < NX; ++a)
            for (int b = 0; b < NX; ++b) {
                double t = 0.0;
                for (int c = 0; c < NX; ++c) t += V[a * NX + c] * A[c * NX + b];
                VA[a * NX + b] = t;
            }
        for (int a = 0; a < NX; ++a)
            for (int b = 0; b < NX; ++b) {
                double t = 0.0, u = 0.0;
                for (int c = 0; c < NX; ++c) t += A[c * NX + a] * VA[c * NX + b];
                for (int c = 0; c < NU; ++c) u += Qux[c * NX + a] * K[c * NX + b];
                Vn[a * NX + b] = (Q[a * NX + b] + t) + u;
            }
        double vn[NX];
        for (int a = 0; a < NX; ++a) {
            double t = 0.0, u = 0.0;
            for (int c = 0; c < NX; ++c) t += A[c * NX + a] * v[c];
            for (int c = 0; c < NU; ++c) u += Qux[c * NX + a] * k[c];
            vn[a] = (q[a] + t) + u;
        }
        memcpy(v, vn, sizeof v);
        for (int a = 0; a < NX; ++a)
            for (int b = 0; b < NX; ++b) V[a * NX + b] = 0.5 * (Vn[a * NX + b] + Vn[b * NX + a]);
    }
    for (int a = 0; a < NX; ++a) ws->ddx[a] = 0.0;
    for (int i = 0; i < N; ++i) {
        const double *K = ws->Kn + (size_t)i * UX, *k = ws->kn + (size_t)i * NU, *x = ws->ddx + (size_t)i * NX;
        double *u = ws->ddu + (size_t)i * NU, *xn = ws->ddx + (size_t)(i + 1) * NX;
        for (int a = 0; a < NU; ++a) {
            double fb = 0.0;
            for (int b = 0; b < NX; ++b) fb += K[a * NX + b] * x[b];
            u[a] = fb + k[a];
        }
        propagate(ws, i, x, u, xn);
    }
    return 0;
}
#endif

/* ProjectedILQR.elastic_step's h0: the row minus its boundary, 0 for a row short of its boundary but
 * within its tolerance (the merit does not count it: the QP keeps it from going deeper, and does
 * not pay cost to restore it); plus the second-order correction's shift while soc_shift */
static inline double qp_h0(const tk_workspace *ws, size_t ic, int c)
{
    const double h = ws->rho[ic] - ws->bnd[c];
    const double h0 = h < 0.0 && ws->rho[ic] + ws->rtol[c] >= 0.0 ? 0.0 : h;
    return ws->soc_shift ? h0 + ws->soc_e[ic] : h0;
}

/* l1qp.solve's newton: the Newton step at the QP iterate (ipdx, ipdu, qs, qt, ql, qn) for the
 * complementarity target (and, with corr, Mehrotra's terms qds qdl, qdt qdn of the affine step);
 * writes ddx, ddu, Kn and the directions qds, qdt, qdl, qdn; returns 1 where a Quu is not positive
 * definite */
static int qp_newton(tk_workspace *ws, double mu, double target, int corr)
{
    const int N = ws->N;
    const size_t n1 = (size_t)(N + 1) * NR;
    row_change(ws, ws->ipdx, ws->ipdu, ws->pg);
    for (size_t ic = 0; ic < n1; ++ic) {
        const int i = (int)(ic / NR), c = (int)(ic % NR);
        if (!QP_ROW(ws, i, c)) continue;
        const double s = ws->ps[ic], t = ws->pt[ic], lam = ws->pl[ic], nu = ws->pn[ic];
        const double rp = (qp_h0(ws, ic, c) + ws->pg[ic]) + t - s;
        const double cs = corr ? ws->pds[ic] * ws->pdl[ic] : 0.0, ct = corr ? ws->pdt[ic] * ws->pdn[ic] : 0.0;
        ws->pa[ic] = (target - s * lam - cs) / s;
        ws->pb[ic] = (target - t * nu - ct) / t;
        ws->pS[ic] = lam / s;
        ws->pT[ic] = nu / t;
        ws->prp[ic] = rp;
    }
    /* the blocks: the model's, the gradient at the iterate, and each row's W g g^T and -coef g */
    for (int i = 0; i <= N; ++i) {
        double *Qt = ws->Qt + (size_t)i * XX, *q = ws->qv + (size_t)i * NX;
        const double *Q = i < N ? ws->Q + (size_t)i * XX : ws->QN, *q0 = i < N ? ws->q + (size_t)i * NX : ws->qN;
        const double *x = ws->ipdx + (size_t)i * NX;
        memcpy(Qt, Q, sizeof(double) * XX);
        for (int a = 0; a < NX; ++a) {
            double t = 0.0;
            for (int b = 0; b < NX; ++b) t += Q[a * NX + b] * x[b];
            q[a] = q0[a] + t;
        }
        if (i < N) {
            const double *R = STAGE_R(ws, i), *u = ws->ipdu + (size_t)i * NU, *r0 = ws->r + (size_t)i * NU;
            double *Rt = ws->Rt + (size_t)i * UU, *r = ws->rv + (size_t)i * NU;
            for (int a = 0; a < NU; ++a)
                for (int b = 0; b < NU; ++b) Rt[a * NU + b] = R[a * NU + b] + (a == b ? mu : 0.0);
#if TK_NI > 0 && TK_P_ZERO
            for (int a = 0; a < UX; ++a) QP_P(ws, i)[a] = 0.0;
#elif TK_NI > 0
            memcpy(QP_P(ws, i), ws->P + (size_t)i * UX, sizeof(double) * UX);
#endif
#if TK_KINEMATIC  /* NX = NU: one loop */
            for (int a = 0; a < M; ++a) {
                double t = 0.0, p = 0.0;
                for (int b = 0; b < M; ++b) t += Rt[a * M + b] * u[b];
#if !TK_P_ZERO
                const double *P = ws->P + (size_t)i * MM;
                for (int b = 0; b < M; ++b) p += P[a * M + b] * x[b];
                double pu = 0.0;
                for (int b = 0; b < M; ++b) pu += P[b * M + a] * u[b];
                q[a] += pu;
#endif
                r[a] = (r0[a] + t) + p;
            }
#else
#if !TK_P_ZERO
            const double *P = ws->P + (size_t)i * UX;
            for (int a = 0; a < NX; ++a) {
                double pu = 0.0;
                for (int b = 0; b < NU; ++b) pu += P[b * NX + a] * u[b];
                q[a] += pu;
            }
#endif
            for (int a = 0; a < NU; ++a) {
                double t = 0.0, p = 0.0;
                for (int b = 0; b < NU; ++b) t += Rt[a * NU + b] * u[b];
#if !TK_P_ZERO
                for (int b = 0; b < NX; ++b) p += P[a * NX + b] * x[b];
#endif
                r[a] = (r0[a] + t) + p;
            }
#endif
        }
    }
    for (size_t ic = 0; ic < n1; ++ic) {
        const int i = (int)(ic / NR), c = (int)(ic % NR);
        if (!QP_ROW(ws, i, c)) continue;
        const double S = ws->pS[ic], T = ws->pT[ic], a = ws->pa[ic], b = ws->pb[ic];
        const double W = S * T / (S + T);
        const double coef = ws->pl[ic] + a - S * (a + b + T * ws->prp[ic]) / (S + T);
        if (c < NC) {
            const double *g = ws->drho + ((size_t)i * NC + c) * NX;
            double *Qt = ws->Qt + (size_t)i * XX, *q = ws->qv + (size_t)i * NX;
            for (int a2 = 0; a2 < NX; ++a2) {
                for (int b2 = 0; b2 < NX; ++b2) Qt[a2 * NX + b2] += W * (g[a2] * g[b2]);
                q[a2] -= coef * g[a2];
            }
        } else if (c < NMIX) {  /* velocity row of u_{i-1}: gradient -e_j (upper) or +e_j (lower) */
            const int j = (c - NC) / 2;
            const double sign = (c - NC) % 2 ? 1.0 : -1.0;
            ws->Rt[(size_t)(i - 1) * UU + j * NU + j] += W;
            ws->rv[(size_t)(i - 1) * NU + j] -= coef * sign;
        } else {  /* mixed row of stage i - 1, gradient (F, E) on (dx_{i-1}, du_{i-1}) */
#if TK_NI > 0
            const size_t s0 = (size_t)(i - 1), kk = (size_t)(c - NMIX);
            const double *F = ws->hF + (s0 * NI + kk) * NX, *E = ws->hE + (s0 * NI + kk) * NU;
            double *Qt = ws->Qt + s0 * XX, *q = ws->qv + s0 * NX, *Rt = ws->Rt + s0 * UU, *r = ws->rv + s0 * NU;
            double *P = QP_P(ws, s0);
            for (int a2 = 0; a2 < NX; ++a2) {
                for (int b2 = 0; b2 < NX; ++b2) Qt[a2 * NX + b2] += W * (F[a2] * F[b2]);
                q[a2] -= coef * F[a2];
            }
            for (int a2 = 0; a2 < NU; ++a2) {
                for (int b2 = 0; b2 < NU; ++b2) Rt[a2 * NU + b2] += W * (E[a2] * E[b2]);
                for (int b2 = 0; b2 < NX; ++b2) P[a2 * NX + b2] += W * (E[a2] * F[b2]);
                r[a2] -= coef * E[a2];
            }
#endif
        }
    }
    if (qp_riccati(ws)) return 1;
    row_change(ws, ws->ddx, ws->ddu, ws->pg);
    for (size_t ic = 0; ic < n1; ++ic) {
        const int i = (int)(ic / NR), c = (int)(ic % NR);
        if (!QP_ROW(ws, i, c)) continue;
        const double S = ws->pS[ic], T = ws->pT[ic], dg = ws->pg[ic];
        const double ds = (T * dg + ws->pa[ic] + ws->pb[ic] + T * ws->prp[ic]) / (S + T);
        const double dt = ds - dg - ws->prp[ic];
        ws->pds[ic] = ds;
        ws->pdt[ic] = dt;
        ws->pdl[ic] = ws->pa[ic] - S * ds;
        ws->pdn[ic] = -ws->pdl[ic];  /* nu = w - lambda exactly (l1qp.solve's newton) */
    }
    return 0;
}

/* l1qp.solve's fraction: the largest step in [0, 1] keeping v + alpha dv >= (1 - FRACTION) v */
static double qp_fraction(const tk_workspace *ws, const double *v, const double *dv)
{
    double alpha = INFINITY;
    for (int i = 1; i <= ws->N; ++i)
        for (int c = 0; c < NR; ++c) {
            const size_t ic = (size_t)i * NR + c;
            if (QP_ROW(ws, i, c) && dv[ic] < 0) {
                const double a = -TK_QP_FRACTION * v[ic] / dv[ic];
                alpha = a < alpha ? a : alpha;
            }
        }
    return alpha < 1.0 ? alpha : 1.0;
}

static double qp_gap(const tk_workspace *ws, const double *s, const double *t, const double *l, const double *n,
                     int rows)
{
    double g = 0.0;
    for (int i = 1; i <= ws->N; ++i)
        for (int c = 0; c < NR; ++c) {
            const size_t ic = (size_t)i * NR + c;
            if (QP_ROW(ws, i, c)) g += s[ic] * l[ic] + t[ic] * n[ic];
        }
    return rows ? g / (2.0 * rows) : 0.0;
}

/* l1qp.solve and ProjectedILQR.elastic_step: the S-l1QP step with weight w and regularisation mu,
 * by the interior point (Mehrotra). On return ws->dx, du, K, k, chg hold the step (the backward
 * pass's cache is spent), ws->active and new_active the rows at their boundary in it (one per
 * input), *lam_max the largest multiplier of a row it meets. Returns 1 if the step is accurate
 * enough to be taken (gap <= TK_QP_GAP_STEP). */
static int elastic_qp(tk_workspace *ws, double w, double mu, double *lam_max)
{
    const int N = ws->N;
    const size_t n1 = (size_t)(N + 1) * NR;
    ws->qp_w = w;
    int rows = 0;
    for (size_t ic = 0; ic < n1; ++ic) {
        const int i = (int)(ic / NR), c = (int)(ic % NR);
        ws->ps[ic] = ws->pt[ic] = ws->pl[ic] = ws->pn[ic] = 0.0;
        ws->pds[ic] = ws->pdt[ic] = ws->pdl[ic] = ws->pdn[ic] = 0.0;
        if (!QP_ROW(ws, i, c)) continue;
        ++rows;
        const double h = qp_h0(ws, ic, c);
        const double t = (-h > 0.0 ? -h : 0.0) + TK_QP_KAPPA, s = h + t;
        const double l = TK_QP_KAPPA * w / s < 0.5 * w ? TK_QP_KAPPA * w / s : 0.5 * w;
        ws->pt[ic] = t;
        ws->ps[ic] = s;
        ws->pl[ic] = l;
        ws->pn[ic] = w - l;
    }
    memset(ws->ipdx, 0, sizeof(double) * (size_t)(N + 1) * NX);
    memset(ws->ipdu, 0, sizeof(double) * (size_t)N * NU);
    memset(ws->ipK, 0, sizeof(double) * (size_t)N * UX);
    double gap = qp_gap(ws, ws->ps, ws->pt, ws->pl, ws->pn, rows);
    if (!rows && !qp_newton(ws, mu, 0.0, 0)) {
        memcpy(ws->ipdx, ws->ddx, sizeof(double) * (size_t)(N + 1) * NX);
        memcpy(ws->ipdu, ws->ddu, sizeof(double) * (size_t)N * NU);
        memcpy(ws->ipK, ws->Kn, sizeof(double) * (size_t)N * UX);
    }
    for (int it = 0; rows && gap > TK_QP_GAP && it < TK_QP_MAX_ITER; ++it) {
        ++ws->n_backward;
        if (qp_newton(ws, mu, 0.0, 0)) break;
        double ap = qp_fraction(ws, ws->ps, ws->pds), ad = qp_fraction(ws, ws->pl, ws->pdl);
        double a2 = qp_fraction(ws, ws->pt, ws->pdt), d2 = qp_fraction(ws, ws->pn, ws->pdn);
        ap = a2 < ap ? a2 : ap;
        ad = d2 < ad ? d2 : ad;
        for (size_t ic = 0; ic < n1; ++ic) {
            ws->ts[ic] = ws->ps[ic] + ap * ws->pds[ic];
            ws->tt[ic] = ws->pt[ic] + ap * ws->pdt[ic];
            ws->tl[ic] = ws->pl[ic] + ad * ws->pdl[ic];
            ws->tn[ic] = ws->pn[ic] + ad * ws->pdn[ic];
        }
        const double ratio = qp_gap(ws, ws->ts, ws->tt, ws->tl, ws->tn, rows) / gap;
        const double sigma = ratio * ratio * ratio;
        ++ws->n_backward;
        if (qp_newton(ws, mu, sigma * gap, 1)) break;
        ap = qp_fraction(ws, ws->ps, ws->pds);
        ad = qp_fraction(ws, ws->pl, ws->pdl);
        a2 = qp_fraction(ws, ws->pt, ws->pdt);
        d2 = qp_fraction(ws, ws->pn, ws->pdn);
        ap = a2 < ap ? a2 : ap;
        ad = d2 < ad ? d2 : ad;
        for (size_t j = 0; j < (size_t)(N + 1) * NX; ++j) ws->tdx[j] = ws->ipdx[j] + ap * ws->ddx[j];
        for (size_t j = 0; j < (size_t)N * NU; ++j) ws->tdu[j] = ws->ipdu[j] + ap * ws->ddu[j];
        for (size_t ic = 0; ic < n1; ++ic) {
            ws->ts[ic] = ws->ps[ic] + ap * ws->pds[ic];
            ws->tt[ic] = ws->pt[ic] + ap * ws->pdt[ic];
            ws->tl[ic] = ws->pl[ic] + ad * ws->pdl[ic];
            ws->tn[ic] = ws->pn[ic] + ad * ws->pdn[ic];
        }
        /* the trial's primal residual: a trial past RESIDUAL (rounding grown with the weights) is refused */
        row_change(ws, ws->tdx, ws->tdu, ws->pg);
        double residual = 0.0;
        for (size_t ic = 0; ic < n1; ++ic) {
            const int i = (int)(ic / NR), c = (int)(ic % NR);
            if (!QP_ROW(ws, i, c)) continue;
            const double e = fabs((qp_h0(ws, ic, c) + ws->pg[ic]) + ws->tt[ic] - ws->ts[ic]);
            residual = e > residual || isnan(e) ? e : residual;
        }
        if (!(residual <= TK_QP_RESIDUAL)) break;
        memcpy(ws->ipdx, ws->tdx, sizeof(double) * (size_t)(N + 1) * NX);
        memcpy(ws->ipdu, ws->tdu, sizeof(double) * (size_t)N * NU);
        memcpy(ws->ipK, ws->Kn, sizeof(double) * (size_t)N * UX);
        memcpy(ws->ps, ws->ts, sizeof(double) * n1);
        memcpy(ws->pt, ws->tt, sizeof(double) * n1);
        memcpy(ws->pl, ws->tl, sizeof(double) * n1);
        memcpy(ws->pn, ws->tn, sizeof(double) * n1);
        gap = qp_gap(ws, ws->ps, ws->pt, ws->pl, ws->pn, rows);
    }
    /* the step and its policy, k = du - K dx */
    int finite = 1;
    memcpy(ws->dx, ws->ipdx, sizeof(double) * (size_t)(N + 1) * NX);
    memcpy(ws->du, ws->ipdu, sizeof(double) * (size_t)N * NU);
    memcpy(ws->K, ws->ipK, sizeof(double) * (size_t)N * UX);
    for (int i = 0; i < N; ++i)
        for (int a = 0; a < NU; ++a) {
            double fb = 0.0;
            for (int b = 0; b < NX; ++b) fb += ws->K[(size_t)i * UX + a * NX + b] * ws->dx[(size_t)i * NX + b];
            ws->k[(size_t)i * NU + a] = ws->du[(size_t)i * NU + a] - fb;
            finite &= isfinite(ws->du[(size_t)i * NU + a]);
        }
    ws->bw_valid = 0;
    row_change(ws, ws->dx, ws->du, ws->chg);
    double lmax = 0.0;
    for (int i = 0; i <= N; ++i)
        for (int c = 0; c < NR; ++c) {
            const size_t ic = (size_t)i * NR + c;
            ws->active[ic] = i > 0 && (ws->rho[ic] - ws->bnd[c]) + ws->chg[ic] <= TK_CROSS_TOL;
            if (QP_ROW(ws, i, c) && ws->pt[ic] <= TK_CROSS_TOL && (ws->pl[ic] > lmax || isnan(ws->pl[ic])))
                lmax = ws->pl[ic];
        }
    one_per_input(ws, NULL, ws->active);
    memcpy(ws->new_active, ws->active, n1);
    *lam_max = lmax;
    /* the certificate of a stationary nominal (l1qp.solve's bound) */
    double linear, quadratic, uu = 0.0, pen0 = 0.0, pen = 0.0;
    cost_change(ws, &linear, &quadratic);
    for (size_t j = 0; j < (size_t)N * NU; ++j) uu += ws->du[j] * ws->du[j];
    for (size_t ic = 0; ic < n1; ++ic) {
        const int i = (int)(ic / NR), c = (int)(ic % NR);
        if (!QP_ROW(ws, i, c)) continue;
        const double h = qp_h0(ws, ic, c);
        pen0 += pos_part(-h);
        pen += pos_part(-(h + ws->chg[ic]));
    }
    ws->qp_bound = (-((linear + quadratic) + 0.5 * mu * uu) + w * (pen0 - pen)) + 2.0 * rows * gap;
    return finite && gap <= TK_QP_GAP_STEP;
}

/* ProjectedILQR.step: LQ step with primal-dual active-set re-solves, weight w of the exact penalty
 * (also that of the elastic rows' penalty model in the LQ). The elastic rows leave the active set
 * first. The loop ends when the rule keeps the rows (*settled); when it proposes a set seen before in
 * this step, or after max_inner solves, the step is the elastic QP's (elastic_qp, *elastic = 1, one
 * more solve). Returns the success of the solution ws holds; sets *inner (solves), *settled (the
 * rule kept its rows, or the elastic QP was solved), *lam_max (0 on failure) and *restore
 * (lambda . delta over the rows of a settled projected solution, else 0); ws->active holds the rows
 * of the solution, ws->new_active the proposed rows. */
static int step(tk_workspace *ws, double *mu, double w, int *inner_out, int *settled, double *lam_max,
                double *restore, int *elastic)
{
    const tk_options *o = ws->opt;
    const size_t n1 = (size_t)(ws->N + 1) * NR;
    for (int i = 0; i <= ws->N; ++i)
        for (int c = 0; c < NR; ++c) {
            const size_t ic = (size_t)i * NR + c;
            ws->violated[ic] = ws->rho[ic] < ws->bnd[c] - ws->rtol[c];
            if (ELASTIC(ws, i, c)) ws->active[ic] = 0;  /* violated rows enter as penalties, not rows */
        }
    elastic_lq(ws, w);
    ws->n_samples = 0;  /* secant samples belong to one model */
    int n_seen = 0;
    ws->seen[n_seen++] = active_hash(ws->active, n1);
    int inner;
    *settled = 0;
    *restore = 0.0;
    *elastic = 0;
    for (inner = 1; inner <= o->max_inner; ++inner) {
        if (!solve_lq(ws, mu)) {
            memcpy(ws->new_active, ws->active, n1);
            *inner_out = inner;
            *lam_max = 0.0;
            return 0;
        }
        const double lmax = ws->lam_max;
        update_active(ws);
        one_per_input(ws, ws->active, ws->new_active);
        if (memcmp(ws->new_active, ws->active, n1) == 0) {
            /* the linear cost change that moving the rows to their targets costs (lambda . delta) */
            double r = 0.0;
            for (size_t ic = 0; ic < n1; ++ic)
                if (ws->active[ic]) r += ws->lam[ic] * ws->delta[ic];
            *settled = 1;
            *inner_out = inner;
            *lam_max = lmax;
            *restore = r;
            return 1;
        }
        const uint64_t h = active_hash(ws->new_active, n1);
        int repeated = 0;
        for (int s = 0; s < n_seen && !repeated; ++s) repeated = ws->seen[s] == h;
        if (repeated || inner == o->max_inner) break;
        if (n_seen < TK_MAX_SEEN) ws->seen[n_seen++] = h;
        memcpy(ws->active, ws->new_active, n1);
    }
    *elastic = 1;
    const int ok = elastic_qp(ws, w, *mu, lam_max);
    *settled = ok;
    *inner_out = inner + 1;
    return ok;
}

/* ProjectedILQR.input_multipliers into out (N x NI): max(0, lambda) of the mixed rows, lambda = -nu of
 * the held rows of a projected solution (ws->lam, 0 for the free ones), the elastic QP's lambda */
static void input_multipliers(const tk_workspace *ws, int elastic, double *out)
{
    const double *lam = elastic ? ws->pl : ws->lam;
    for (int i = 0; i < ws->N; ++i)
        for (int k = 0; k < NI; ++k) out[(size_t)i * NI + k] = pos_part(lam[(size_t)(i + 1) * NR + NMIX + k]);
}

/* ProjectedILQR.second_order: from the rows of the full step (rho_new) of the solution ws holds,
 * the solution of its second-order correction into ws: 1, or 0 if the solve failed, or -1 (ws
 * untouched) where it does not apply (no row past its tolerance that the step's model kept within
 * it; for a projected step, none of its held rows). The held rows' targets move to soc_delta - e
 * (the step's targets, kept by the caller), the elastic QP's rows by e (soc_shift),
 * e = rho_new - (rho + chg). */
/* second_order's test: e = rho_new - (rho + chg) into soc_e; 1 if a row of stages 1..N past its
 * tolerance in rho_new was within it in the step's model (for a projected step, a held row) */
static int soc_missed(tk_workspace *ws, int elastic)
{
    const size_t n1 = (size_t)(ws->N + 1) * NR;
    int missed = 0;
    for (size_t ic = 0; ic < n1; ++ic) {
        const int c = (int)(ic % NR);
        const double pred = ws->rho[ic] + ws->chg[ic], r = ws->rho_new[ic];
        ws->soc_e[ic] = isfinite(r) && isfinite(pred) ? r - pred : 0.0;
        if (ic >= NR && r < -ws->rtol[c] && pred >= -ws->rtol[c] && (elastic || ws->active[ic])) missed = 1;
    }
    return missed;
}

static int second_order(tk_workspace *ws, int elastic, double mu, double w)
{
    const size_t n1 = (size_t)(ws->N + 1) * NR;
    if (!soc_missed(ws, elastic)) return -1;
    if (elastic) {
        double unused;
        ws->soc_shift = 1;
        const int ok = elastic_qp(ws, w, mu, &unused);
        ws->soc_shift = 0;
        return ok;
    }
    for (size_t ic = 0; ic < n1; ++ic)
        ws->delta[ic] = ws->active[ic] ? ws->soc_delta[ic] - ws->soc_e[ic] : ws->soc_delta[ic];
    for (int i = 0; i < ws->N; ++i) stage_targets(ws, i);  /* the same rows: only Theta moves */
    ws->bw_valid = 0;
    elastic_lq(ws, w);
    double m = mu;
    return solve_lq(ws, &m);
}

/* ProjectedILQR.line_search: Armijo on the merit, Phi(alpha) <= Phi(0) + c1 alpha slope; where the
 * full step fails, up to TK_SOC_MAX second-order corrections (second_order), each from the last
 * trial's rows while each lowers its largest violation to TK_SOC_SHRINK, are tested the same way
 * before the step is cut. On success xs_new/us_new/rho_new hold the step, ws the solution taken
 * (K, k; a correction's, or the step's restored) and mlam_step its mixed rows' multipliers. */
static int line_search(tk_workspace *ws, double phi, double slope, double w, int elastic, double mu,
                       double *alpha_out, double *phi_out, double *cost_out)
{
    const tk_options *o = ws->opt;
    const int N = ws->N;
    const size_t n1 = (size_t)(N + 1) * NR;
    if (NI) input_multipliers(ws, elastic, ws->mlam_step);
    double alpha = 1.0;
    while (alpha >= o->alpha_min) {
        ++ws->n_rollouts;
        if (rollout(ws, ws->us, ws->K, ws->k, alpha, 0)) {
            const double cost = evaluate_trial(ws, ws->xs_new, ws->us_new);
            const double phi_new = merit(ws, cost, ws->rho_new, w);
            if (isfinite(phi_new) && phi_new <= phi + o->c1 * alpha * slope) {
                *alpha_out = alpha;
                *phi_out = phi_new;
                *cost_out = cost;
                return 1;
            }
            if (alpha == 1.0 && soc_missed(ws, elastic)) {
                /* keep the step (its policy, targets and rows) while its corrections are tried */
                memcpy(ws->soc_K, ws->K, sizeof(double) * (size_t)N * UX);
                memcpy(ws->soc_k, ws->k, sizeof(double) * (size_t)N * NU);
                memcpy(ws->soc_delta, ws->delta, sizeof(double) * n1);
                memcpy(ws->soc_active, ws->active, n1);
                memcpy(ws->soc_new_active, ws->new_active, n1);
                double viol = violation(ws, ws->rho_new);
                int accepted = 0, tried = 0;
                for (int n = 0; n < TK_SOC_MAX && !accepted; ++n) {
                    const int done = second_order(ws, elastic, mu, w);
                    tried |= done >= 0;
                    if (done <= 0) break;
                    memcpy(ws->active, ws->soc_active, n1);  /* the step's rows (elastic_qp sets them) */
                    memcpy(ws->new_active, ws->soc_new_active, n1);
                    ++ws->n_rollouts;
                    if (!rollout(ws, ws->us, ws->K, ws->k, 1.0, 0)) break;
                    const double cost_c = evaluate_trial(ws, ws->xs_new, ws->us_new);
                    const double phi_c = merit(ws, cost_c, ws->rho_new, w);
                    if (isfinite(phi_c) && phi_c <= phi + o->c1 * slope) {
                        accepted = 1;
                        *alpha_out = 1.0;
                        *phi_out = phi_c;
                        *cost_out = cost_c;
                        break;
                    }
                    const double before = viol;
                    viol = violation(ws, ws->rho_new);
                    if (!(viol <= TK_SOC_SHRINK * before)) break;
                }
                if (tried) {  /* the step's targets and rows again; its projections' targets too */
                    memcpy(ws->delta, ws->soc_delta, sizeof(double) * n1);
                    memcpy(ws->active, ws->soc_active, n1);
                    memcpy(ws->new_active, ws->soc_new_active, n1);
                    if (!elastic)
                        for (int i = 0; i < N; ++i) stage_targets(ws, i);
                    ws->bw_valid = 0;
                }
                if (accepted) {
                    if (NI) input_multipliers(ws, elastic, ws->mlam_step);
                    return 1;
                }
                memcpy(ws->K, ws->soc_K, sizeof(double) * (size_t)N * UX);
                memcpy(ws->k, ws->soc_k, sizeof(double) * (size_t)N * NU);
            }
        }
        alpha /= 2;
    }
    return 0;
}

/* ------------------------------------------------------------------------------------------ */
/* Problem.cost and Problem.max_violation of a given trajectory                                 */

void tk_evaluate(tk_workspace *ws, const tk_data *D, const double *xs, const double *us, double *cost,
                 double *max_viol)
{
    ws->data = D;
    if (NC) {  /* row 0 at x_0, as linearize() would give it */
        clearance_inputs(ws, xs);
        ws->res[0] = ws->rho0;
        tk_clearance(ws->arg, ws->res, ws->iw, ws->w, 0);
    }
    *cost = evaluate_trial(ws, xs, us);
    *max_viol = max_violation(ws, xs, us, ws->rho_new);
}

/* ------------------------------------------------------------------------------------------ */
/* ProjectedILQR.solve                                                                          */

/* ProjectedILQR._failed_start: no finite initial rollout; the result stays at x0 with zero controls
 * (at the torque level not a trajectory: max_violation reports the defect), iterations 0 */
static int failed_start(tk_workspace *ws, tk_output *out, double t_start)
{
    const int N = ws->N;
    for (int i = 0; i <= N; ++i) memcpy(ws->xs + (size_t)i * NX, ws->data->x0, sizeof(double) * NX);
    memset(ws->us, 0, sizeof(double) * (size_t)N * NU);
    memcpy(out->xs, ws->xs, sizeof(double) * (size_t)(N + 1) * NX);
    memcpy(out->us, ws->us, sizeof(double) * (size_t)N * NU);
    if (NC) {
        clearance_inputs(ws, ws->xs);
        ws->res[0] = ws->rho0;
        tk_clearance(ws->arg, ws->res, ws->iw, ws->w, 0);
    }
    out->cost = evaluate_trial(ws, ws->xs, ws->us);
    out->max_violation = max_violation(ws, ws->xs, ws->us, ws->rho_new);
    out->iterations = out->active_rows = 0;
    out->status = TK_FAILED;
    out->time_linearize = out->time_project = out->time_backward = out->time_forward = 0.0;
    out->n_backward = out->n_rollouts = out->n_backward_stages = out->n_projected = 0;
    out->time_total = now() - t_start;
    return TK_FAILED;
}

int tk_solve(tk_workspace *ws, const tk_options *o, const tk_data *D, const double *us_init, tk_output *out)
{
    const double t_start = now();
    const int N = ws->N;
    const size_t n1 = (size_t)(N + 1) * NR;
    ws->opt = o;
    ws->data = D;
    ws->t_lin = ws->t_proj = ws->t_bw = ws->t_fw = 0.0;
    ws->n_backward = ws->n_rollouts = ws->n_backward_stages = ws->n_projected = 0;
    ws->proj_any = 0;
    ws->soc_shift = ws->have_mlam = 0;
    memset(out->K, 0, sizeof(double) * (size_t)N * UX);
    row_constants(ws);

    /* the initial path clipped at the control's bounds; where that diverges (fetch_torque_limited's
     * Adapt path by computed torque went to NaN clipped), the controls as given (ProjectedILQR.solve);
     * where that diverges too, status TK_FAILED at x0 with zero controls */
    int finite = rollout(ws, us_init, NULL, NULL, 0.0, o->clip_velocity);
    if (!finite && o->clip_velocity) finite = rollout(ws, us_init, NULL, NULL, 0.0, 0);
    memcpy(ws->xs, ws->xs_new, sizeof(double) * (size_t)(N + 1) * NX);
    memcpy(ws->us, ws->us_new, sizeof(double) * (size_t)N * NU);
    if (!finite) return failed_start(ws, out, t_start);
    double t0 = now();
    linearize(ws);
    ws->t_lin += now() - t0;
    for (int c = 0; c < NC; ++c) ws->rho0[c] = ws->rho[c];
    /* rows at or past their boundary; row 0 inactive (x_0 is fixed) */
    for (int i = 0; i <= N; ++i)
        for (int c = 0; c < NR; ++c) {
            const size_t ic = (size_t)i * NR + c;
            ws->active[ic] = i > 0 && ws->rho[ic] < ws->bnd[c] + ws->rtol[c];
        }
    one_per_input(ws, NULL, ws->active);
    double mu = o->mu0;
    double w = o->w_h;  /* exact-penalty weight: never below twice the largest holding multiplier */
    int status = TK_MAX_ITERATIONS, it = 0;
    double change_before = -1.0, change_last = -1.0;  /* the merit changes of the last two steps (-1: none) */
    for (it = 0; it < o->max_iter; ++it) {
        targets(ws);
        memcpy(ws->prev_active, ws->active, n1);
        int inner = 0, rows_settled = 0, elastic = 0;
        double lam_max = 0.0, restore = 0.0;
        int ok = step(ws, &mu, w, &inner, &rows_settled, &lam_max, &restore, &elastic);
        /* penalty steering: a step that leaves the elastic rows no less violated raises w tenfold
         * (from 0: to TK_W_STEER_MIN), kept where it makes them at least TK_STEER_GAIN less deep; else
         * the held rows fix the step and it is taken at the weight before (ilqr.py's loop) */
        double depth = ok && ws->n_elastic ? elastic_depth(ws) : 0.0;
        while (ok && ws->n_elastic && w < TK_W_MAX && deepens(ws)) {
            const double w_before = w, mu_before = mu;
            w = 10 * w > TK_W_STEER_MIN ? 10 * w : TK_W_STEER_MIN;
            memcpy(ws->active, ws->prev_active, n1);
            int extra = 0;
            ok = step(ws, &mu, w, &extra, &rows_settled, &lam_max, &restore, &elastic);
            inner += extra;
            if (ok && elastic_depth(ws) >= (1 - TK_STEER_GAIN) * depth) {
                w = w_before;
                mu = mu_before;
                memcpy(ws->active, ws->prev_active, n1);
                extra = 0;
                ok = step(ws, &mu, w, &extra, &rows_settled, &lam_max, &restore, &elastic);
                inner += extra;
                break;
            }
            if (ok) depth = elastic_depth(ws);
        }
        if (rows_settled && 2 * lam_max > w) w = 2 * lam_max;  /* max(w, 2 lam_max), settled steps only */
        const double phi = merit(ws, ws->cost, ws->rho, w);
        const double stop = o->tol * (1 + fabs(phi));
        /* a linear tail leaves change / (1 - r) where a step's change is small: the stop tests
         * compare to stop (1 - r) what they measure (ilqr.tail_rate) */
        const double stop_flat = stop * (1 - tail_rate(change_before, change_last));
        int found = 0;
        int flat = 0;
        double alpha = 0.0, phi_new = 0.0, cost_new = 0.0, pred = NAN, slope = NAN;
        int fresh = 1, refreshed = 0;  /* the step's first evaluation: the flatness test applies */
        for (int rep = 0; rep <= o->max_mu_increases; ++rep) {  /* on a failed search: more regularisation */
            if (!ok) break;
            model_decrease(ws, w, &pred, &slope);
            if (fresh && (elastic ? ws->qp_bound <= stop_flat
                                  : fabs(slope - restore) <= stop_flat && restore >= -stop_flat)) {
                /* the projected step's first-order effect is only that of moving its rows to their
                 * targets (g.d = lambda.delta - d^T H d for the LQ's solution): d^T H d ~ 0, stationary
                 * unless that move itself lowers the merit by more than stop_flat;
                 * the elastic QP certifies that no step lowers its objective by more than stop. A step
                 * shrunk by a large mu is flat wherever it is: it is first solved again at mu0 */
                if (mu > o->mu0 && !refreshed) {
                    refreshed = 1;
                    mu = o->mu0;
                    memcpy(ws->active, ws->prev_active, n1);
                    int extra = 0;
                    ok = step(ws, &mu, w, &extra, &rows_settled, &lam_max, &restore, &elastic);
                    inner += extra;
                    continue;
                }
                flat = 1;
                break;
            }
            if ((slope >= 0 || pred < -stop) && !elastic) {
                /* a projected step that is no descent direction, or whose full step the merit's model
                 * says increases the merit (merged rows that do not hold): the elastic QP's step */
                double unused;
                ok = elastic_qp(ws, w, mu, &unused);
                elastic = fresh = 1;
                rows_settled = ok;
                restore = 0.0;
                continue;
            }
            if (slope >= 0 && elastic && mu > o->mu0 && !refreshed) {
                /* an elastic step that is no descent direction at a large mu: the decrease left lies
                 * below the interior point's accuracy, which more mu does not mend: again at mu0 */
                double unused;
                refreshed = 1;
                mu = o->mu0;
                ok = elastic_qp(ws, w, mu, &unused);
                fresh = 1;
                rows_settled = ok;
                continue;
            }
            if (slope < 0) {
                t0 = now();
                found = line_search(ws, phi, slope, w, elastic, mu, &alpha, &phi_new, &cost_new);
                ws->t_fw += now() - t0;
                if (found) break;
            }
            fresh = 0;
            double m2 = 10 * mu;
            m2 = m2 > o->mu_min ? m2 : o->mu_min;
            mu = m2 < o->mu_max ? m2 : o->mu_max;
            if (elastic) {
                double unused;
                ok = elastic_qp(ws, w, mu, &unused);
            } else {
                elastic_lq(ws, w);  /* w may have grown since the step */
                ok = solve_lq(ws, &mu);
            }
        }
        int nact = 0;
        for (size_t ic = 0; ic < n1; ++ic) nact += ws->active[ic];
        out->h_cost[it] = ws->cost;
        out->h_merit[it] = phi;
        out->h_violation[it] = violation(ws, ws->rho);
        out->h_active_rows[it] = nact;
        out->h_step[it] = found ? alpha : 0.0;
        out->h_regularization[it] = mu;
        out->h_inner_solves[it] = inner;
        out->h_predicted[it] = pred;
        out->h_slope[it] = slope;
        out->h_penalty[it] = w;
        const int feas = feasible(ws, ws->rho);
        if (!found) {
            /* no descent left: a stationary, feasible nominal with settled rows is converged */
            const int stationary = ok && flat;
            status = feas && stationary && rows_settled ? TK_CONVERGED : TK_LINE_SEARCH_FAILED;
            ++it;
            break;
        }
        memcpy(out->K, ws->K, sizeof(double) * (size_t)N * UX);
        if (NI) {  /* the multipliers of the mixed rows whose curvature the next model takes */
            memcpy(ws->mlam, ws->mlam_step, sizeof(double) * (size_t)N * NI);
            ws->have_mlam = 1;
        }
        /* Levenberg-Marquardt schedule: a full step that realised at least TK_RATIO of the model's
         * decrease relaxes the regularisation; one that realised less, or a step cut to a quarter
         * or less, raises it for the next model */
        if (alpha == 1.0 && phi - phi_new >= TK_RATIO * pred) {
            mu = mu / 10 > o->mu_min ? mu / 10 : o->mu_min;
        } else if (alpha == 1.0) {
            mu = 10 * mu < o->mu_max ? 10 * mu : o->mu_max;
        } else if (alpha <= 0.25) {
            const double f = 1 / alpha > 10 ? 1 / alpha : 10;
            const double m2 = f * mu;
            mu = m2 < o->mu_max ? m2 : o->mu_max;
        }
        memcpy(ws->xs, ws->xs_new, sizeof(double) * (size_t)(N + 1) * NX);
        memcpy(ws->us, ws->us_new, sizeof(double) * (size_t)N * NU);
        ws->cost = cost_new;  /* the trial's evaluation, until (unless) the next model replaces it */
        memcpy(ws->rho, ws->rho_new, sizeof(double) * n1);
        const int settled = rows_settled && memcmp(ws->active, ws->prev_active, n1) == 0;
        memcpy(ws->active, ws->new_active, n1);  /* the next iteration starts from the proposed rows */
        /* a full step (a cut one changes little) whose change, with the linear tail that would follow
         * it, is small */
        change_before = change_last;
        change_last = fabs(phi - phi_new);
        const int small = alpha == 1.0 && change_last / (1 - tail_rate(change_before, change_last)) <= stop;
        if (settled && small && feasible(ws, ws->rho_new)) {
            status = TK_CONVERGED;
            ++it;
            break;
        }
        if (it + 1 < o->max_iter) {  /* the model of the next iteration (none after the last) */
            t0 = now();
            linearize(ws);
            ws->t_lin += now() - t0;
        }
    }
    for (int c = 0; c < NC; ++c)
        if (ws->rho0[c] < -D->row_tol[c]) status = TK_INFEASIBLE_START;
    int nact = 0;
    for (size_t ic = 0; ic < n1; ++ic) nact += ws->active[ic];
    memcpy(out->xs, ws->xs, sizeof(double) * (size_t)(N + 1) * NX);
    memcpy(out->us, ws->us, sizeof(double) * (size_t)N * NU);
    out->cost = ws->cost;
    out->max_violation = max_violation(ws, ws->xs, ws->us, ws->rho);  /* rho: last model or accepted trial */
    out->iterations = it;
    out->status = status;
    out->active_rows = nact;
    out->time_linearize = ws->t_lin;
    out->time_project = ws->t_proj;
    out->time_backward = ws->t_bw;
    out->time_forward = ws->t_fw;
    out->n_backward = ws->n_backward;
    out->n_rollouts = ws->n_rollouts;
    out->n_backward_stages = ws->n_backward_stages;
    out->n_projected = ws->n_projected;
    out->time_total = now() - t_start;
    return status;
}

/* ------------------------------------------------------------------------------------------ */
/* the closed-loop rollout of a second-order initial path (planner.methods.closed_loop_rollout)  */

void tk_closed_loop(tk_workspace *ws, int n, double dt, int torque, const double *x_start, const double *q_ref,
                    const double *v_ref, const double *a_ref, double kp, double kd, const double *vmax,
                    const double *umax, double *xs, double *us)
{
    const int nq = TK_NQ;
    double x[NX], a[TK_NQ], u[TK_NU], h[TK_NQ], zero[TK_NQ];
    for (int j = 0; j < nq; ++j) zero[j] = 0.0;
    for (int j = 0; j < NX; ++j) xs[j] = x[j] = x_start[j];
    for (int i = 0; i < n; ++i) {
        const double *q = x, *v = x + nq;
        for (int j = 0; j < nq; ++j) {
            const double cmd = (a_ref[i * nq + j] + kp * (q_ref[i * nq + j] - q[j])) + kd * (v_ref[i * nq + j] - v[j]);
            const double lo = (-vmax[j] - v[j]) / dt, hi = (vmax[j] - v[j]) / dt;
            const double t = cmd < lo ? lo : cmd;  /* np.clip: the max, then the min (hi where lo > hi) */
            a[j] = t > hi ? hi : t;
        }
        if (torque) {
            ws->arg[0] = q;
            ws->arg[1] = v;
            ws->arg[2] = a;
            ws->res[0] = u;
            tk_rnea(ws->arg, ws->res, ws->iw, ws->w, 0);
            int over = 0;
            for (int j = 0; j < nq; ++j) over |= fabs(u[j]) > umax[j];
            if (over) {  /* scale the commanded acceleration into the efforts: u = h + s (u - h) */
                ws->arg[2] = zero;
                ws->res[0] = h;
                tk_rnea(ws->arg, ws->res, ws->iw, ws->w, 0);
                double scale = INFINITY;
                for (int j = 0; j < nq; ++j) {
                    const double Ma = u[j] - h[j];
                    const double room = Ma > 0 ? (umax[j] - h[j]) / Ma : (Ma < 0 ? (-umax[j] - h[j]) / Ma : INFINITY);
                    scale = room < scale || isnan(room) ? room : scale;
                }
                scale = scale < 0.0 ? 0.0 : (scale > 1.0 ? 1.0 : scale);
                for (int j = 0; j < nq; ++j) u[j] = h[j] + scale * (u[j] - h[j]);
            }
        } else {
            for (int j = 0; j < nq; ++j) u[j] = a[j];
        }
        for (int j = 0; j < TK_NU; ++j) {
            const double c = u[j] < -umax[j] ? -umax[j] : (u[j] > umax[j] ? umax[j] : u[j]);
            us[(size_t)i * TK_NU + j] = u[j] = c;
        }
        ws->arg[0] = x;
        ws->arg[1] = u;
        ws->res[0] = xs + (size_t)(i + 1) * NX;
        tk_dynamics(ws->arg, ws->res, ws->iw, ws->w, 0);
        for (int j = 0; j < NX; ++j) x[j] = xs[(size_t)(i + 1) * NX + j];
    }
}
