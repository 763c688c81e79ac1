/* Merit and line search (ilqr.py): the exact-penalty merit, violations, the merit model's decrease, the
 * second-order correction and the Armijo line search. */
#include "core.h"

/* ProjectedILQR.merit: Phi = J + w sum_{i>=1} max(0, -rho - row_tol) over every row (+ w_U sum U of
 * the clearances in mode F); independent of the active set */
double merit(const tk_workspace *ws, double cost, const double *rho, double w)
{
    const tk_options *o = ws->opt;
    double hard = 0.0;
    for (int i = 1; i <= ws->N; ++i)
        for (int c = 0; c < NR; ++c) hard += pos_part(-rho[(size_t)i * NR + c] - ws->act.rtol[c]);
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
double violation_of(const tk_workspace *ws, const double *rho, int ncol)
{
    double v = 0.0;
    for (int i = 1; i <= ws->N; ++i)
        for (int c = 0; c < ncol; ++c) {
            const double x = -rho[(size_t)i * NR + c];
            v = (x > v || isnan(x)) ? x : v;  /* np.max */
        }
    return v;
}

double violation(const tk_workspace *ws, const double *rho) { return violation_of(ws, rho, NR); }

/* r = the last step's merit change over the one before, capped at TK_TAIL_RATE; 0 before two steps
 * (a change of -1 is none; ilqr.tail_rate) */
double tail_rate(double before, double last)
{
    if (before <= 0 || last < 0) return 0.0;
    return last / before < TK_TAIL_RATE ? last / before : TK_TAIL_RATE;
}

int feasible(const tk_workspace *ws, const double *rho)
{
    for (int i = 1; i <= ws->N; ++i)
        for (int c = 0; c < NR; ++c)
            if (!(pos_part(-rho[(size_t)i * NR + c]) <= ws->act.rtol[c])) return 0;
    return 1;
}

/* ProjectedILQR.elastic_depth: sum max(0, -(rho + chg)) over the elastic rows, their violation after
 * the step of the last LQ solve to first order */
double elastic_depth(const tk_workspace *ws)
{
    double after = 0.0;
    for (int i = 1; i <= ws->N; ++i)
        for (int c = 0; c < NC; ++c)
            if (ELASTIC(ws, i, c)) {
                const size_t ic = (size_t)i * NR + c;
                after += pos_part(-(ws->model.rho[ic] + ws->lq.chg[ic]));
            }
    return after;
}

/* ProjectedILQR.deepens: the step of the last LQ solve leaves the elastic rows no less violated to
 * first order, sum max(0, -(rho + chg)) >= sum -rho over them */
int deepens(const tk_workspace *ws)
{
    double before = 0.0;
    for (int i = 1; i <= ws->N; ++i)
        for (int c = 0; c < NC; ++c)
            if (ELASTIC(ws, i, c)) before += -ws->model.rho[(size_t)i * NR + c];
    return elastic_depth(ws) >= before;
}

/* The cost model's change along the step (dx, du) of ws: its linear part g.d and its quadratic part
 * 1/2 d^T H d (ProjectedILQR.model_decrease's) */
void cost_change(const tk_workspace *ws, double *linear_out, double *quadratic_out)
{
    const int N = ws->N;
    const double *dx = ws->lq.dx, *du = ws->lq.du;
    double lq = 0.0, lr = 0.0, qQ = 0.0, qR = 0.0, qP = 0.0;
    for (int i = 0; i < N; ++i) {
        const double *x = dx + (size_t)i * NX, *u = du + (size_t)i * NU;
        const double *q = ws->model.q + (size_t)i * NX, *r = ws->model.r + (size_t)i * NU;
        const double *Q = ws->model.Q + (size_t)i * XX, *R = STAGE_R(ws, i);
        const double *P = STAGE_P(ws, i);
        /* each sum takes its terms in the order of a (the kinematic code's one loop over NX = NU gave the
         * same); with a diagonal R the kinematic code takes R's diagonal, the dense code sums the row */
        for (int a = 0; a < NX; ++a) {
            lq += q[a] * x[a];
            double Qx = 0.0;
            for (int b = 0; b < NX; ++b) Qx += Q[a * NX + b] * x[b];
            qQ += x[a] * Qx;
        }
        for (int a = 0; a < NU; ++a) {
            lr += r[a] * u[a];
            double Ru = 0.0;
            if (TK_KINEMATIC && TK_R_DIAG)
                Ru = R[a * NU + a] * u[a];
            else
                for (int b = 0; b < NU; ++b) Ru += R[a * NU + b] * u[b];
            qR += u[a] * Ru;
            if (!TK_P_ZERO) {
                double Px = 0.0;
                for (int b = 0; b < NX; ++b) Px += P[a * NX + b] * x[b];
                qP += u[a] * Px;
            }
        }
    }
    const double *xN = dx + (size_t)N * NX;
    double lN = 0.0, qN = 0.0;
    for (int a = 0; a < NX; ++a) {
        lN += ws->model.qN[a] * xN[a];
        double Qx = 0.0;
        for (int b = 0; b < NX; ++b) Qx += ws->model.QN[a * NX + b] * xN[b];
        qN += xN[a] * Qx;
    }
    *linear_out = (lq + lr) + lN;
    *quadratic_out = ((0.5 * qQ + 0.5 * qR) + qP) + 0.5 * qN;
}

/* ProjectedILQR.model_decrease: (pred, slope) of the merit with weight w along the step (dx, du)
 * of the last LQ solve. pred = m(0) - m(d) of the quadratic model plus the penalty's change; slope =
 * the merit's directional derivative. Rows of stages 1..N. */
void model_decrease(const tk_workspace *ws, double w, double *pred, double *slope)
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
            const double past = ws->model.rho[ic] + ws->act.rtol[c], ch = ws->lq.chg[ic];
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
                pot += khatib_slope(ws, c, ws->model.rho[ic]) * ws->lq.chg[ic];
            }
        potential = ws->opt->w_U * pot;
    }
    *pred = -(((linear + quadratic) + penalty) + potential);
    *slope = (linear + penalty_slope) + potential;
}


/* ProjectedILQR.input_multipliers into out (N x NI): max(0, lambda) of the mixed rows, lambda = -nu of
 * the held rows of a projected solution (ws->lq.lam, 0 for the free ones), the elastic QP's lambda */
static void input_multipliers(const tk_workspace *ws, int elastic, double *out)
{
    const double *lam = elastic ? ws->qp.pl : ws->lq.lam;
    for (int i = 0; i < ws->N; ++i)
        for (int k = 0; k < NI; ++k) out[(size_t)i * NI + k] = pos_part(lam[(size_t)(i + 1) * NR + NMIX + k]);
}

/* ProjectedILQR.second_order: from the rows of the full step (rho_new) of the solution ws holds,
 * the solution of its second-order correction into ws: 1, or 0 if the solve failed, or -1 (ws
 * untouched) where it does not apply (no row past its tolerance that the step's model kept within
 * it; for a projected step, none of its held rows). The held rows' targets move to soc.delta - e
 * (the step's targets, kept by the caller), the elastic QP's rows by e (soc.shift),
 * e = rho_new - (rho + chg). */
/* second_order's test: e = rho_new - (rho + chg) into soc.e; 1 if a row of stages 1..N past its
 * tolerance in rho_new was within it in the step's model (for a projected step, a held row) */
static int soc_missed(tk_workspace *ws, int elastic)
{
    const size_t n1 = (size_t)(ws->N + 1) * NR;
    int missed = 0;
    for (size_t ic = 0; ic < n1; ++ic) {
        const int c = (int)(ic % NR);
        const double pred = ws->model.rho[ic] + ws->lq.chg[ic], r = ws->rho_new[ic];
        ws->soc.e[ic] = isfinite(r) && isfinite(pred) ? r - pred : 0.0;
        if (ic >= NR && r < -ws->act.rtol[c] && pred >= -ws->act.rtol[c] && (elastic || ws->act.active[ic])) missed = 1;
    }
    return missed;
}

static int second_order(tk_workspace *ws, int elastic, double mu, double w)
{
    const size_t n1 = (size_t)(ws->N + 1) * NR;
    if (!soc_missed(ws, elastic)) return -1;
    if (elastic) {
        double unused;
        ws->soc.shift = 1;
        const int ok = elastic_qp(ws, w, mu, &unused);
        ws->soc.shift = 0;
        return ok;
    }
    for (size_t ic = 0; ic < n1; ++ic)
        ws->act.delta[ic] = ws->act.active[ic] ? ws->soc.delta[ic] - ws->soc.e[ic] : ws->soc.delta[ic];
    for (int i = 0; i < ws->N; ++i) stage_targets(ws, i);  /* the same rows: only Theta moves */
    ws->lq.bw_valid = 0;
    elastic_lq(ws, w);
    double m = mu;
    return solve_lq(ws, &m);
}

/* ProjectedILQR.line_search: Armijo on the merit, Phi(alpha) <= Phi(0) + c1 alpha slope; where the
 * full step fails, up to TK_SOC_MAX second-order corrections (second_order), each from the last
 * trial's rows while each lowers its largest violation to TK_SOC_SHRINK, are tested the same way
 * before the step is cut. On success xs_new/us_new/rho_new hold the step, ws the solution taken
 * (K, k; a correction's, or the step's restored) and mlam_step its mixed rows' multipliers. */
int line_search(tk_workspace *ws, double phi, double slope, double w, int elastic, double mu,
                       double *alpha_out, double *phi_out, double *cost_out)
{
    const tk_options *o = ws->opt;
    const int N = ws->N;
    const size_t n1 = (size_t)(N + 1) * NR;
    if (NI) input_multipliers(ws, elastic, ws->model.mlam_step);
    double alpha = 1.0;
    while (alpha >= o->alpha_min) {
        ++ws->stats.n_rollouts;
        if (rollout(ws, ws->us, ws->lq.K, ws->lq.k, alpha, 0)) {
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
                memcpy(ws->soc.K, ws->lq.K, sizeof(double) * (size_t)N * UX);
                memcpy(ws->soc.k, ws->lq.k, sizeof(double) * (size_t)N * NU);
                memcpy(ws->soc.delta, ws->act.delta, sizeof(double) * n1);
                memcpy(ws->soc.active, ws->act.active, n1);
                memcpy(ws->soc.new_active, ws->act.new_active, n1);
                double viol = violation(ws, ws->rho_new);
                int accepted = 0, tried = 0;
                for (int n = 0; n < TK_SOC_MAX && !accepted; ++n) {
                    const int done = second_order(ws, elastic, mu, w);
                    tried |= done >= 0;
                    if (done <= 0) break;
                    memcpy(ws->act.active, ws->soc.active, n1);  /* the step's rows (elastic_qp sets them) */
                    memcpy(ws->act.new_active, ws->soc.new_active, n1);
                    ++ws->stats.n_rollouts;
                    if (!rollout(ws, ws->us, ws->lq.K, ws->lq.k, 1.0, 0)) break;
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
                    memcpy(ws->act.delta, ws->soc.delta, sizeof(double) * n1);
                    memcpy(ws->act.active, ws->soc.active, n1);
                    memcpy(ws->act.new_active, ws->soc.new_active, n1);
                    if (!elastic)
                        for (int i = 0; i < N; ++i) stage_targets(ws, i);
                    ws->lq.bw_valid = 0;
                }
                if (accepted) {
                    if (NI) input_multipliers(ws, elastic, ws->model.mlam_step);
                    return 1;
                }
                memcpy(ws->lq.K, ws->soc.K, sizeof(double) * (size_t)N * UX);
                memcpy(ws->lq.k, ws->soc.k, sizeof(double) * (size_t)N * NU);
            }
        }
        alpha /= 2;
    }
    return 0;
}
