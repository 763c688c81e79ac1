/* The solve loop (ProjectedILQR.step and ProjectedILQR.solve, ilqr.py): the active-set re-solves of a step,
 * penalty steering, the stop tests, the mu schedule; and the closed-loop rollout of a second-order
 * initial path. */
#include "core.h"

/* ProjectedILQR.step: LQ step with primal-dual active-set re-solves, weight w of the exact penalty
 * (also that of the elastic rows' penalty model in the LQ). The elastic rows leave the active set
 * first. The loop ends when the rule keeps the rows (*settled); when it proposes a set seen before in
 * this step, or after max_inner solves, the step is the elastic QP's (elastic_qp, *elastic = 1, one
 * more solve). Returns the success of the solution ws holds; sets *inner (solves), *settled (the
 * rule kept its rows, or the elastic QP was solved), *lam_max (0 on failure) and *restore
 * (lambda . delta over the rows of a settled projected solution, else 0); ws->act.active holds the rows
 * of the solution, ws->act.new_active the proposed rows. */
static int step(tk_workspace *ws, double *mu, double w, int *inner_out, int *settled, double *lam_max,
                double *restore, int *elastic)
{
    const tk_options *o = ws->opt;
    const size_t n1 = (size_t)(ws->N + 1) * NR;
    for (int i = 0; i <= ws->N; ++i)
        for (int c = 0; c < NR; ++c) {
            const size_t ic = (size_t)i * NR + c;
            ws->act.violated[ic] = ws->model.rho[ic] < ws->act.bnd[c] - ws->act.rtol[c];
            if (ELASTIC(ws, i, c)) ws->act.active[ic] = 0;  /* violated rows enter as penalties, not rows */
        }
    elastic_lq(ws, w);
    ws->act.n_samples = 0;  /* secant samples belong to one model */
    int n_seen = 0;
    ws->act.seen[n_seen++] = active_hash(ws->act.active, n1);
    int inner;
    *settled = 0;
    *restore = 0.0;
    *elastic = 0;
    for (inner = 1; inner <= o->max_inner; ++inner) {
        if (!solve_lq(ws, mu)) {
            memcpy(ws->act.new_active, ws->act.active, n1);
            *inner_out = inner;
            *lam_max = 0.0;
            return 0;
        }
        const double lmax = ws->lq.lam_max;
        update_active(ws);
        one_per_input(ws, ws->act.active, ws->act.new_active);
        if (memcmp(ws->act.new_active, ws->act.active, n1) == 0) {
            /* the linear cost change that moving the rows to their targets costs (lambda . delta) */
            double r = 0.0;
            for (size_t ic = 0; ic < n1; ++ic)
                if (ws->act.active[ic]) r += ws->lq.lam[ic] * ws->act.delta[ic];
            *settled = 1;
            *inner_out = inner;
            *lam_max = lmax;
            *restore = r;
            return 1;
        }
        const uint64_t h = active_hash(ws->act.new_active, n1);
        int repeated = 0;
        for (int s = 0; s < n_seen && !repeated; ++s) repeated = ws->act.seen[s] == h;
        if (repeated || inner == o->max_inner) break;
        if (n_seen < TK_MAX_SEEN) ws->act.seen[n_seen++] = h;
        memcpy(ws->act.active, ws->act.new_active, n1);
    }
    *elastic = 1;
    const int ok = elastic_qp(ws, w, *mu, lam_max);
    *settled = ok;
    *inner_out = inner + 1;
    return ok;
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
        ws->res[0] = ws->model.rho0;
        tk_clearance(ws->arg, ws->res, ws->iw, ws->w, 0);
    }
    out->cost = evaluate_trial(ws, ws->xs, ws->us);
    out->max_violation = problem_max_violation(ws, ws->xs, ws->us, ws->rho_new);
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
    ws->stats.t_lin = ws->stats.t_proj = ws->stats.t_bw = ws->stats.t_fw = 0.0;
    ws->stats.n_backward = ws->stats.n_rollouts = ws->stats.n_backward_stages = ws->stats.n_projected = 0;
    ws->proj.any = 0;
    ws->soc.shift = ws->model.have_mlam = 0;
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
    ws->stats.t_lin += now() - t0;
    for (int c = 0; c < NC; ++c) ws->model.rho0[c] = ws->model.rho[c];
    /* rows at or past their boundary; row 0 inactive (x_0 is fixed) */
    for (int i = 0; i <= N; ++i)
        for (int c = 0; c < NR; ++c) {
            const size_t ic = (size_t)i * NR + c;
            ws->act.active[ic] = i > 0 && ws->model.rho[ic] < ws->act.bnd[c] + ws->act.rtol[c];
        }
    one_per_input(ws, NULL, ws->act.active);
    double mu = o->mu0;
    double w = o->w_h;  /* exact-penalty weight: never below twice the largest holding multiplier */
    int status = TK_MAX_ITERATIONS, it = 0;
    double change_before = -1.0, change_last = -1.0;  /* the merit changes of the last two steps (-1: none) */
    for (it = 0; it < o->max_iter; ++it) {
        targets(ws);
        memcpy(ws->act.prev_active, ws->act.active, n1);
        int inner = 0, rows_settled = 0, elastic = 0;
        double lam_max = 0.0, restore = 0.0;
        int ok = step(ws, &mu, w, &inner, &rows_settled, &lam_max, &restore, &elastic);
        /* penalty steering: a step that leaves the elastic rows no less violated raises w tenfold
         * (from 0: to TK_W_STEER_MIN), kept where it makes them at least TK_STEER_GAIN less deep; else
         * the held rows fix the step and it is taken at the weight before (ilqr.py's loop) */
        double depth = ok && ws->elastic.n ? elastic_depth(ws) : 0.0;
        while (ok && ws->elastic.n && w < TK_W_MAX && deepens(ws)) {
            const double w_before = w, mu_before = mu;
            w = 10 * w > TK_W_STEER_MIN ? 10 * w : TK_W_STEER_MIN;
            memcpy(ws->act.active, ws->act.prev_active, n1);
            int extra = 0;
            ok = step(ws, &mu, w, &extra, &rows_settled, &lam_max, &restore, &elastic);
            inner += extra;
            if (ok && elastic_depth(ws) >= (1 - TK_STEER_GAIN) * depth) {
                w = w_before;
                mu = mu_before;
                memcpy(ws->act.active, ws->act.prev_active, n1);
                extra = 0;
                ok = step(ws, &mu, w, &extra, &rows_settled, &lam_max, &restore, &elastic);
                inner += extra;
                break;
            }
            if (ok) depth = elastic_depth(ws);
        }
        if (rows_settled && 2 * lam_max > w) w = 2 * lam_max;  /* max(w, 2 lam_max), settled steps only */
        const double phi = merit(ws, ws->model.cost, ws->model.rho, w);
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
            if (fresh && (elastic ? ws->qp.bound <= stop_flat
                                  : fabs(slope - restore) <= stop_flat && restore >= -stop_flat)) {
                /* the projected step's first-order effect is only that of moving its rows to their
                 * targets (g.d = lambda.delta - d^T H d for the LQ's solution): d^T H d ~ 0, stationary
                 * unless that move itself lowers the merit by more than stop_flat;
                 * the elastic QP certifies that no step lowers its objective by more than stop. A step
                 * shrunk by a large mu is flat wherever it is: it is first solved again at mu0 */
                if (mu > o->mu0 && !refreshed) {
                    refreshed = 1;
                    mu = o->mu0;
                    memcpy(ws->act.active, ws->act.prev_active, n1);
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
                ws->stats.t_fw += now() - t0;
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
        for (size_t ic = 0; ic < n1; ++ic) nact += ws->act.active[ic];
        out->h_cost[it] = ws->model.cost;
        out->h_merit[it] = phi;
        out->h_violation[it] = violation(ws, ws->model.rho);
        out->h_active_rows[it] = nact;
        out->h_step[it] = found ? alpha : 0.0;
        out->h_regularization[it] = mu;
        out->h_inner_solves[it] = inner;
        out->h_predicted[it] = pred;
        out->h_slope[it] = slope;
        out->h_penalty[it] = w;
        const int feas = feasible(ws, ws->model.rho);
        if (!found) {
            /* no descent left: a stationary, feasible nominal with settled rows is converged */
            const int stationary = ok && flat;
            status = feas && stationary && rows_settled ? TK_CONVERGED : TK_LINE_SEARCH_FAILED;
            ++it;
            break;
        }
        memcpy(out->K, ws->lq.K, sizeof(double) * (size_t)N * UX);
        if (NI) {  /* the multipliers of the mixed rows whose curvature the next model takes */
            memcpy(ws->model.mlam, ws->model.mlam_step, sizeof(double) * (size_t)N * NI);
            ws->model.have_mlam = 1;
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
        ws->model.cost = cost_new;  /* the trial's evaluation, until (unless) the next model replaces it */
        memcpy(ws->model.rho, ws->rho_new, sizeof(double) * n1);
        const int settled = rows_settled && memcmp(ws->act.active, ws->act.prev_active, n1) == 0;
        memcpy(ws->act.active, ws->act.new_active, n1);  /* the next iteration starts from the proposed rows */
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
            ws->stats.t_lin += now() - t0;
        }
    }
    for (int c = 0; c < NC; ++c)
        if (ws->model.rho0[c] < -D->row_tol[c]) status = TK_INFEASIBLE_START;
    int nact = 0;
    for (size_t ic = 0; ic < n1; ++ic) nact += ws->act.active[ic];
    memcpy(out->xs, ws->xs, sizeof(double) * (size_t)(N + 1) * NX);
    memcpy(out->us, ws->us, sizeof(double) * (size_t)N * NU);
    out->cost = ws->model.cost;
    out->max_violation = problem_max_violation(ws, ws->xs, ws->us, ws->model.rho);  /* rho: last model or accepted trial */
    out->iterations = it;
    out->status = status;
    out->active_rows = nact;
    out->time_linearize = ws->stats.t_lin;
    out->time_project = ws->stats.t_proj;
    out->time_backward = ws->stats.t_bw;
    out->time_forward = ws->stats.t_fw;
    out->n_backward = ws->stats.n_backward;
    out->n_rollouts = ws->stats.n_rollouts;
    out->n_backward_stages = ws->stats.n_backward_stages;
    out->n_projected = ws->stats.n_projected;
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
