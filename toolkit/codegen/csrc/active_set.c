/* The active set (active_set.py): the rows' boundaries and tolerances, their targets, the primal-dual
 * update with the secant junction search, one row per input, the active sets' hashes. */
#include "core.h"

/* ------------------------------------------------------------------------------------------ */
/* active set (active_set.py)                                                                 */

/* ProjectedILQR.bound and row_tol of every row: the mode's boundary and the row's tolerance for the
 * clearances (tk_data), 0 and tol_joint for the velocity rows, 0 and the row's tolerance (tk_data) for
 * the mixed rows */
void row_constants(tk_workspace *ws)
{
    const tk_data *D = ws->data;
    for (int c = 0; c < NR; ++c) {
        if (c < NC) {
            ws->act.bnd[c] = ws->opt->mode == TK_MODE_PIN ? D->rho_b[c] : D->rho_0[c];
            ws->act.rtol[c] = D->row_tol[c];
        } else {
            ws->act.bnd[c] = 0.0;
            ws->act.rtol[c] = c < NMIX ? ws->opt->tol_joint : D->row_tol[NC + c - NMIX];
        }
    }
}

/* ProjectedILQR.targets: delta for every row, the mode's target for the clearances
 * (active_set.targets), the pin -rho for the velocity rows */
void targets(tk_workspace *ws)
{
    const tk_data *D = ws->data;
    const int field = ws->opt->mode == TK_MODE_FIELD;
    for (int i = 0; i <= ws->N; ++i) {
        const double *rho = ws->model.rho + (size_t)i * NR;
        double *delta = ws->act.delta + (size_t)i * NR;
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

/* active_set.update_active on every row (clearances and velocity rows), the predicted rows being
 * rho + chg (+inf for the elastic rows: never added), crossing below bound - TK_CROSS_TOL: primal-dual step with the secant junction
 * search; writes ws->act.new_active and replaces ws->act.samples */
void update_active(tk_workspace *ws)
{
    const int N1 = ws->N + 1;
    const unsigned char *act = ws->act.active, *vio = ws->act.violated;
    unsigned char *nw = ws->act.new_active;
    const double tau_mu = ws->opt->tau_mu;
#define AT(arr, i, c) ((arr)[(size_t)(i) * NR + (c)])
#define CROSSING(i, c) (!ELASTIC(ws, i, c) && AT(ws->model.rho, i, c) + AT(ws->lq.chg, i, c) < ws->act.bnd[c] - TK_CROSS_TOL)
    for (int i = 0; i < N1; ++i)
        for (int c = 0; c < NR; ++c) {
            const size_t ic = (size_t)i * NR + c;
            nw[ic] = act[ic] ? !(ws->lq.lam[ic] < -tau_mu && !vio[ic]) : CROSSING(i, c);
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
                const int early = !late && AT(ws->lq.lam, a, c) < -tau_mu && !AT(vio, a, c);
                if (!late && !early) continue;
                const double g = AT(ws->lq.lam, a, c);
                long n = 0;
                for (int k = 0; k < ws->act.n_samples; ++k) {
                    const tk_junction *sm = ws->act.samples + k;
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
                    ws->act.moves[n_moves++] = (tk_junction){c, inward, 0, a, g};
            }
            first = last;
        }
    }
    /* where each moved junction is now */
    ws->act.n_samples = 0;
    for (int k = 0; k < n_moves; ++k) {
        tk_junction mv = ws->act.moves[k];
        const int c = mv.c, inward = mv.inward;
        int j = mv.a;
        if (AT(nw, j, c)) {
            while (j - inward >= 0 && j - inward < N1 && AT(nw, j - inward, c)) j -= inward;
        } else {
            while (j >= 0 && j < N1 && !AT(nw, j, c)) j += inward;
            if (!(j >= 0 && j < N1)) continue;  /* the arc is gone */
        }
        mv.position = j;
        ws->act.samples[ws->act.n_samples++] = mv;
    }
#undef CROSSING
#undef AT
}

/* 64-bit hash of an active set (FNV-1a over 8-byte words, each followed by a xor-shift so that
 * every byte reaches every bit) */
uint64_t active_hash(const unsigned char *a, size_t n)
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
void one_per_input(const tk_workspace *ws, const unsigned char *old, unsigned char *prop)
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
