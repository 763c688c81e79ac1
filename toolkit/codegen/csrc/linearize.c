/* The problem's kernels over a trajectory (linearize.py, Problem.cost / clearances / max_violation): the
 * rollout, the local model, the cost and rows of a trial, tk_evaluate. */
#include "core.h"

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

void clearance_inputs(tk_workspace *ws, const double *x)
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
            ws->res[1] = ws->model.hF + (size_t)i * NI * NX;
            ws->res[2] = ws->model.hE + (size_t)i * NI * NU;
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
        for (int b = 0; b < NX; ++b) A[a * NX + b] = 0.5 * (ws->model.CN[a * NX + b] + ws->model.CN[b * NX + a]);
    memcpy(B, A, sizeof A);
    tk_jacobi_svd(NX, NX, B, NX, V, sv, 60);
    for (int a = 0; a < NX; ++a)
        for (int b = 0; b < NX; ++b) {
            double t = 0.0;
            for (int k = 0; k < NX; ++k) t += V[a * NX + k] * sv[k] * V[b * NX + k];
            ws->model.QN[a * NX + b] += 0.5 * (A[a * NX + b] + t);
        }
}

#if TK_NI > 0 && (TK_R_CONST || TK_P_ZERO)
#error "mixed constraints (TK_NI > 0) need R and P stored per stage: their curvature enters both"
#endif
/* Linearizer.add_input_curvature: Q_i, R_i, P_i += the positive semidefinite part of the mixed rows'
 * curvature -sum lam d2rho/dz2, z = (x_i, u_i), with the multipliers mlam of stage i (tk_input_rows_curv),
 * at the stages where one is positive; the part as in convexify, (A + |A|) / 2 by one-sided Jacobi */
static void input_curvature(tk_workspace *ws)
{
    enum { Z = NX + NU };
    double H[Z * Z], A[Z * Z], V[Z * Z], sv[Z];
    for (int i = 0; i < ws->N; ++i) {
        const double *lam = ws->model.mlam + (size_t)i * NI;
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
        double *Q = ws->model.Q + (size_t)i * XX, *R = ws->model.R + (size_t)i * UU, *P = ws->model.P + (size_t)i * UX;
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

void linearize(tk_workspace *ws)
{
    const int N = ws->N;
    double cost = 0.0, l;
    for (int i = 0; i < N; ++i) {
        stage_inputs(ws, ws->xs, ws->us, i);
        ws->res[0] = &l;
        ws->res[1] = ws->model.q + (size_t)i * NX;
        ws->res[2] = ws->model.Q + (size_t)i * XX;
        ws->res[3] = ws->model.r + (size_t)i * NU;
        /* R of p alone (TK_R_CONST: the control terms' weights are runtime data) is the same at
         * every stage: computed at the first */
        ws->res[4] = TK_R_CONST ? (i == 0 ? ws->model.R : NULL) : ws->model.R + (size_t)i * UU;
        ws->res[5] = TK_P_ZERO ? NULL : ws->model.P + (size_t)i * UX;
        tk_stage_gn(ws->arg, ws->res, ws->iw, ws->w, 0);
        cost += l;
        if (!TK_KINEMATIC) {  /* A = I, B = dt I are not stored */
            ws->arg[0] = ws->xs + (size_t)i * NX;
            ws->arg[1] = ws->us + (size_t)i * NU;
            ws->res[0] = ws->model.A + (size_t)i * XX;
            ws->res[1] = ws->model.B + (size_t)i * NX * NU;
            tk_dynamics_jac(ws->arg, ws->res, ws->iw, ws->w, 0);
        }
    }
    terminal_inputs(ws, ws->xs + (size_t)N * NX);
    ws->res[0] = &l;
    ws->res[1] = ws->model.qN;
    ws->res[2] = ws->model.QN;
    ws->res[3] = ws->model.CN;
    tk_terminal_gn(ws->arg, ws->res, ws->iw, ws->w, 0);
    if (ws->opt->curvature) convexify(ws);
    ws->model.cost = cost + l;
    if (NC) {
        for (int i = 0; i <= N; ++i) {
            clearance_inputs(ws, ws->xs + (size_t)i * NX);
            ws->res[0] = ws->model.rho + (size_t)i * NR;
            ws->res[1] = ws->model.drho + (size_t)i * NC * NX;
            tk_clearance_jac(ws->arg, ws->res, ws->iw, ws->w, 0);
        }
    }
    velocity_rows(ws, ws->model.rho, ws->us);
    if (NI) input_rows(ws, ws->model.rho, ws->xs, ws->us, 1);
    /* with the mixed rows' multipliers of the last step, near feasibility: their curvature (_model) */
    if (NI && ws->model.have_mlam && violation_of(ws, ws->model.rho, NR) <= TK_CURVED_FLOOR) input_curvature(ws);
    /* rows violated at the nominal are elastic while one of them lies deeper than the floor; near
     * feasibility they are pinned instead (ProjectedILQR._model) */
    int n_elastic = 0, deep = 0;
    for (int i = 1; i <= N; ++i)
        for (int c = 0; c < NC; ++c) {
            const double rho = ws->model.rho[(size_t)i * NR + c];
            n_elastic += rho < -ws->act.rtol[c];
            deep |= rho < -ws->act.rtol[c] && rho < -TK_ELASTIC_FLOOR;
        }
    ws->elastic.n = deep ? n_elastic : 0;
    ws->elastic.w = NAN;
    memset(ws->elastic.ex, 0, (size_t)N);
    ws->elastic.exN = 0;
    ws->proj.valid = 0;  /* a new model: every projection and backward stage is stale */
    ws->lq.bw_valid = 0;
}

/* cost of (xs, us), and its rows into ws->rho_new (clearances at stages 1..N, row 0 from rho0;
 * the velocity rows of us) */
double evaluate_trial(tk_workspace *ws, const double *xs, const double *us)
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
        for (int c = 0; c < NC; ++c) ws->rho_new[c] = ws->model.rho0[c];  /* x_0 = q0 */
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
int rollout(tk_workspace *ws, const double *us_nom, const double *K, const double *k, double alpha, int clip)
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
        dynamics_step(ws, x, un, xn);
        for (int a = 0; a < NX; ++a) {
            x[a] = xn[a];
            if (!isfinite(x[a])) finite = 0;
        }
    }
    return finite;
}

/* Problem.max_violation at (xs, us) with rows rho: clearances over stages 1..N, the mixed rows (of
 * stages 0..N-1, at row stages 1..N), velocity limits, dynamics, x_0 */
double problem_max_violation(tk_workspace *ws, const double *xs, const double *us, const double *rho)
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
        if (TK_KINEMATIC) {  /* the defect as (x+ - x) - dt u */
            for (int j = 0; j < NX; ++j) {
                const double defect = fabs(xn[j] - x[j] - DT * u[j]);
                v = defect > v || isnan(defect) ? defect : v;
            }
            continue;
        }
        double f[NX];
        dynamics_step(ws, x, u, f);
        for (int j = 0; j < NX; ++j) {
            const double defect = fabs(f[j] - xn[j]);
            v = defect > v || isnan(defect) ? defect : v;
        }
    }
    for (int j = 0; j < NX; ++j) {
        const double start = fabs(xs[j] - ws->data->x0[j]);
        v = start > v || isnan(start) ? start : v;
    }
    return v;
}

/* ------------------------------------------------------------------------------------------ */
/* Problem.cost and Problem.max_violation of a given trajectory                                 */

void tk_evaluate(tk_workspace *ws, const tk_data *D, const double *xs, const double *us, double *cost,
                 double *max_viol)
{
    ws->data = D;
    if (NC) {  /* row 0 at x_0, as linearize() would give it */
        clearance_inputs(ws, xs);
        ws->res[0] = ws->model.rho0;
        tk_clearance(ws->arg, ws->res, ws->iw, ws->w, 0);
    }
    *cost = evaluate_trial(ws, xs, us);
    *max_viol = problem_max_violation(ws, xs, us, ws->rho_new);
}
