/* The elastic QP of a step (l1qp.py): the S-l1QP by an interior point (Mehrotra), over one Riccati
 * recursion per Newton system. */
#include "core.h"

/* ------------------------------------------------------------------------------------------ */
/* the elastic QP of a step (l1qp.py)                                                          */



/* a row of the QP: stages 1..N, finite (a joint without a velocity limit has inert +inf rows), and
 * w > 0 (at w = 0 a slack costs nothing: no row constrains the step, l1qp.solve) */
#define QP_ROW(ws, i, c) ((ws)->qp.w > 0 && (i) > 0 && isfinite((ws)->model.rho[(size_t)(i) * NR + (c)]))

/* the Newton system's cross term of stage i: the model's P, plus the mixed rows' W E F^T (qp_newton);
 * none (not read) where P is structurally zero and there are no mixed rows */
#define QP_HAS_P (TK_NI > 0 || !TK_P_ZERO)
#define QP_P(ws, i) ((TK_NI > 0 ? (ws)->qp.Pq : (ws)->model.P) + (QP_HAS_P ? (size_t)(i) * UX : 0))

/* l1qp.riccati: the LQ of blocks Qt, qv (stages 0..N), Rt, rv (0..N-1), QP_P over the model's dynamics
 * (A = I, B = dt I when TK_KINEMATIC: the products with A and B are those of core.h); writes Kn, ddx,
 * ddu; returns 0, or 1 where a Quu is not positive definite */
static int qp_riccati(tk_workspace *ws)
{
    const int N = ws->N;
    double V[XX], v[NX], Vn[XX], vn[NX], VA[XX], AtVA[XX], Atv[NX];
    double BtV[UX], Btv[NU], Quu[UU], Qux[UX], rhs[NU * (NX + 1)];
    memcpy(V, ws->qp.Qt + (size_t)N * XX, sizeof V);
    memcpy(v, ws->qp.qv + (size_t)N * NX, sizeof v);
    for (int i = N - 1; i >= 0; --i) {
        const double *Rt = ws->qp.Rt + (size_t)i * UU, *ru = ws->qp.rv + (size_t)i * NU;
        /* Quu = Rt + B^T V B, Qux = P + B^T V A; the right side [Qux, ru + B^T v] */
        Bt_times(ws, i, V, NX, NULL, BtV);
        times_B(ws, i, BtV, NU, Rt, Quu);
        times_A(ws, i, BtV, NU, QP_HAS_P ? QP_P(ws, i) : NULL, Qux);
        Bt_times(ws, i, v, 1, ru, Btv);
        for (int a = 0; a < NU; ++a) {
            for (int b = 0; b < NX; ++b) rhs[a * (NX + 1) + b] = Qux[a * NX + b];
            rhs[a * (NX + 1) + NX] = Btv[a];
        }
        if (tk_chol(NU, Quu, NU)) return 1;
        tk_chol_solve(NU, Quu, NU, rhs, NX + 1, NX + 1);
        double *K = ws->qp.Kn + (size_t)i * UX, *k = ws->qp.kn + (size_t)i * NU;
        for (int a = 0; a < NU; ++a) {
            for (int b = 0; b < NX; ++b) K[a * NX + b] = -rhs[a * (NX + 1) + b];
            k[a] = -rhs[a * (NX + 1) + NX];
        }
        /* V = Q + A^T V A + Qux^T K, symmetrised; v = q + A^T v + Qux^T k */
        const double *Q = ws->qp.Qt + (size_t)i * XX, *q = ws->qp.qv + (size_t)i * NX;
        times_A(ws, i, V, NX, NULL, VA);
        At_times(ws, i, VA, NX, AtVA);
        At_times(ws, i, v, 1, Atv);
        for (int a = 0; a < NX; ++a)
            for (int b = 0; b < NX; ++b) {
                double u = 0.0;
                for (int c = 0; c < NU; ++c) u += Qux[c * NX + a] * K[c * NX + b];
                Vn[a * NX + b] = (Q[a * NX + b] + AtVA[a * NX + b]) + u;
            }
        for (int a = 0; a < NX; ++a) {
            double u = 0.0;
            for (int c = 0; c < NU; ++c) u += Qux[c * NX + a] * k[c];
            vn[a] = (q[a] + Atv[a]) + u;
        }
        memcpy(v, vn, sizeof v);
        for (int a = 0; a < NX; ++a)
            for (int b = 0; b < NX; ++b) V[a * NX + b] = 0.5 * (Vn[a * NX + b] + Vn[b * NX + a]);
    }
    for (int a = 0; a < NX; ++a) ws->qp.ddx[a] = 0.0;
    for (int i = 0; i < N; ++i) {
        const double *K = ws->qp.Kn + (size_t)i * UX, *k = ws->qp.kn + (size_t)i * NU, *x = ws->qp.ddx + (size_t)i * NX;
        double *u = ws->qp.ddu + (size_t)i * NU, *xn = ws->qp.ddx + (size_t)(i + 1) * NX;
        for (int a = 0; a < NU; ++a) {
            double fb = 0.0;
            for (int b = 0; b < NX; ++b) fb += K[a * NX + b] * x[b];
            u[a] = fb + k[a];
        }
        propagate(ws, i, x, u, xn);
    }
    return 0;
}

/* ProjectedILQR.elastic_step's h0: the row minus its boundary, 0 for a row short of its boundary but
 * within its tolerance (the merit does not count it: the QP keeps it from going deeper, and does
 * not pay cost to restore it); plus the second-order correction's shift while soc.shift */
static inline double qp_h0(const tk_workspace *ws, size_t ic, int c)
{
    const double h = ws->model.rho[ic] - ws->act.bnd[c];
    const double h0 = h < 0.0 && ws->model.rho[ic] + ws->act.rtol[c] >= 0.0 ? 0.0 : h;
    return ws->soc.shift ? h0 + ws->soc.e[ic] : h0;
}

/* l1qp.solve's newton: the Newton step at the QP iterate (ipdx, ipdu, qs, qt, ql, qn) for the
 * complementarity target (and, with corr, Mehrotra's terms qds qdl, qdt qdn of the affine step);
 * writes ddx, ddu, Kn and the directions qds, qdt, qdl, qdn; returns 1 where a Quu is not positive
 * definite */
static int qp_newton(tk_workspace *ws, double mu, double target, int corr)
{
    const int N = ws->N;
    const size_t n1 = (size_t)(N + 1) * NR;
    row_change(ws, ws->qp.ipdx, ws->qp.ipdu, ws->qp.pg);
    for (size_t ic = 0; ic < n1; ++ic) {
        const int i = (int)(ic / NR), c = (int)(ic % NR);
        if (!QP_ROW(ws, i, c)) continue;
        const double s = ws->qp.ps[ic], t = ws->qp.pt[ic], lam = ws->qp.pl[ic], nu = ws->qp.pn[ic];
        const double rp = (qp_h0(ws, ic, c) + ws->qp.pg[ic]) + t - s;
        const double cs = corr ? ws->qp.pds[ic] * ws->qp.pdl[ic] : 0.0, ct = corr ? ws->qp.pdt[ic] * ws->qp.pdn[ic] : 0.0;
        ws->qp.pa[ic] = (target - s * lam - cs) / s;
        ws->qp.pb[ic] = (target - t * nu - ct) / t;
        ws->qp.pS[ic] = lam / s;
        ws->qp.pT[ic] = nu / t;
        ws->qp.prp[ic] = rp;
    }
    /* the blocks: the model's, the gradient at the iterate, and each row's W g g^T and -coef g */
    for (int i = 0; i <= N; ++i) {
        double *Qt = ws->qp.Qt + (size_t)i * XX, *q = ws->qp.qv + (size_t)i * NX;
        const double *Q = i < N ? ws->model.Q + (size_t)i * XX : ws->model.QN, *q0 = i < N ? ws->model.q + (size_t)i * NX : ws->model.qN;
        const double *x = ws->qp.ipdx + (size_t)i * NX;
        memcpy(Qt, Q, sizeof(double) * XX);
        for (int a = 0; a < NX; ++a) {
            double t = 0.0;
            for (int b = 0; b < NX; ++b) t += Q[a * NX + b] * x[b];
            q[a] = q0[a] + t;
        }
        if (i < N) {
            const double *R = STAGE_R(ws, i), *u = ws->qp.ipdu + (size_t)i * NU, *r0 = ws->model.r + (size_t)i * NU;
            double *Rt = ws->qp.Rt + (size_t)i * UU, *r = ws->qp.rv + (size_t)i * NU;
            for (int a = 0; a < NU; ++a)
                for (int b = 0; b < NU; ++b) Rt[a * NU + b] = R[a * NU + b] + (a == b ? mu : 0.0);
            const double *P = STAGE_P(ws, i);
            if (NI) {  /* the cross term starts as the model's: the mixed rows add theirs below */
                if (TK_P_ZERO)
                    for (int a = 0; a < UX; ++a) QP_P(ws, i)[a] = 0.0;
                else
                    memcpy(QP_P(ws, i), P, sizeof(double) * UX);
            }
            if (TK_KINEMATIC) {  /* NX = NU: one loop */
                for (int a = 0; a < M; ++a) {
                    double t = 0.0, p = 0.0;
                    for (int b = 0; b < M; ++b) t += Rt[a * M + b] * u[b];
                    if (!TK_P_ZERO) {
                        for (int b = 0; b < M; ++b) p += P[a * M + b] * x[b];
                        double pu = 0.0;
                        for (int b = 0; b < M; ++b) pu += P[b * M + a] * u[b];
                        q[a] += pu;
                    }
                    r[a] = (r0[a] + t) + p;
                }
                continue;
            }
            for (int a = 0; a < NX && !TK_P_ZERO; ++a) {
                double pu = 0.0;
                for (int b = 0; b < NU; ++b) pu += P[b * NX + a] * u[b];
                q[a] += pu;
            }
            for (int a = 0; a < NU; ++a) {
                double t = 0.0, p = 0.0;
                for (int b = 0; b < NU; ++b) t += Rt[a * NU + b] * u[b];
                for (int b = 0; b < NX && !TK_P_ZERO; ++b) p += P[a * NX + b] * x[b];
                r[a] = (r0[a] + t) + p;
            }
        }
    }
    for (size_t ic = 0; ic < n1; ++ic) {
        const int i = (int)(ic / NR), c = (int)(ic % NR);
        if (!QP_ROW(ws, i, c)) continue;
        const double S = ws->qp.pS[ic], T = ws->qp.pT[ic], a = ws->qp.pa[ic], b = ws->qp.pb[ic];
        const double W = S * T / (S + T);
        const double coef = ws->qp.pl[ic] + a - S * (a + b + T * ws->qp.prp[ic]) / (S + T);
        if (c < NC) {
            const double *g = ws->model.drho + ((size_t)i * NC + c) * NX;
            double *Qt = ws->qp.Qt + (size_t)i * XX, *q = ws->qp.qv + (size_t)i * NX;
            for (int a2 = 0; a2 < NX; ++a2) {
                for (int b2 = 0; b2 < NX; ++b2) Qt[a2 * NX + b2] += W * (g[a2] * g[b2]);
                q[a2] -= coef * g[a2];
            }
        } else if (c < NMIX) {  /* velocity row of u_{i-1}: gradient -e_j (upper) or +e_j (lower) */
            const int j = (c - NC) / 2;
            const double sign = (c - NC) % 2 ? 1.0 : -1.0;
            ws->qp.Rt[(size_t)(i - 1) * UU + j * NU + j] += W;
            ws->qp.rv[(size_t)(i - 1) * NU + j] -= coef * sign;
        } else {  /* mixed row of stage i - 1, gradient (F, E) on (dx_{i-1}, du_{i-1}) (none when TK_NI = 0) */
            const size_t s0 = (size_t)(i - 1), kk = (size_t)(c - NMIX);
            const double *F = ws->model.hF + (s0 * NI + kk) * NX, *E = ws->model.hE + (s0 * NI + kk) * NU;
            double *Qt = ws->qp.Qt + s0 * XX, *q = ws->qp.qv + s0 * NX, *Rt = ws->qp.Rt + s0 * UU, *r = ws->qp.rv + s0 * NU;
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
        }
    }
    if (qp_riccati(ws)) return 1;
    row_change(ws, ws->qp.ddx, ws->qp.ddu, ws->qp.pg);
    for (size_t ic = 0; ic < n1; ++ic) {
        const int i = (int)(ic / NR), c = (int)(ic % NR);
        if (!QP_ROW(ws, i, c)) continue;
        const double S = ws->qp.pS[ic], T = ws->qp.pT[ic], dg = ws->qp.pg[ic];
        const double ds = (T * dg + ws->qp.pa[ic] + ws->qp.pb[ic] + T * ws->qp.prp[ic]) / (S + T);
        const double dt = ds - dg - ws->qp.prp[ic];
        ws->qp.pds[ic] = ds;
        ws->qp.pdt[ic] = dt;
        ws->qp.pdl[ic] = ws->qp.pa[ic] - S * ds;
        ws->qp.pdn[ic] = -ws->qp.pdl[ic];  /* nu = w - lambda exactly (l1qp.solve's newton) */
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
 * by the interior point (Mehrotra). On return ws->lq.dx, du, K, k, chg hold the step (the backward
 * pass's cache is spent), ws->act.active and new_active the rows at their boundary in it (one per
 * input), *lam_max the largest multiplier of a row it meets. Returns 1 if the step is accurate
 * enough to be taken (gap <= TK_QP_GAP_STEP). */
int elastic_qp(tk_workspace *ws, double w, double mu, double *lam_max)
{
    const int N = ws->N;
    const size_t n1 = (size_t)(N + 1) * NR;
    ws->qp.w = w;
    int rows = 0;
    for (size_t ic = 0; ic < n1; ++ic) {
        const int i = (int)(ic / NR), c = (int)(ic % NR);
        ws->qp.ps[ic] = ws->qp.pt[ic] = ws->qp.pl[ic] = ws->qp.pn[ic] = 0.0;
        ws->qp.pds[ic] = ws->qp.pdt[ic] = ws->qp.pdl[ic] = ws->qp.pdn[ic] = 0.0;
        if (!QP_ROW(ws, i, c)) continue;
        ++rows;
        const double h = qp_h0(ws, ic, c);
        const double t = (-h > 0.0 ? -h : 0.0) + TK_QP_KAPPA, s = h + t;
        const double l = TK_QP_KAPPA * w / s < 0.5 * w ? TK_QP_KAPPA * w / s : 0.5 * w;
        ws->qp.pt[ic] = t;
        ws->qp.ps[ic] = s;
        ws->qp.pl[ic] = l;
        ws->qp.pn[ic] = w - l;
    }
    memset(ws->qp.ipdx, 0, sizeof(double) * (size_t)(N + 1) * NX);
    memset(ws->qp.ipdu, 0, sizeof(double) * (size_t)N * NU);
    memset(ws->qp.ipK, 0, sizeof(double) * (size_t)N * UX);
    double gap = qp_gap(ws, ws->qp.ps, ws->qp.pt, ws->qp.pl, ws->qp.pn, rows);
    if (!rows && !qp_newton(ws, mu, 0.0, 0)) {
        memcpy(ws->qp.ipdx, ws->qp.ddx, sizeof(double) * (size_t)(N + 1) * NX);
        memcpy(ws->qp.ipdu, ws->qp.ddu, sizeof(double) * (size_t)N * NU);
        memcpy(ws->qp.ipK, ws->qp.Kn, sizeof(double) * (size_t)N * UX);
    }
    for (int it = 0; rows && gap > TK_QP_GAP && it < TK_QP_MAX_ITER; ++it) {
        ++ws->stats.n_backward;
        if (qp_newton(ws, mu, 0.0, 0)) break;
        double ap = qp_fraction(ws, ws->qp.ps, ws->qp.pds), ad = qp_fraction(ws, ws->qp.pl, ws->qp.pdl);
        double a2 = qp_fraction(ws, ws->qp.pt, ws->qp.pdt), d2 = qp_fraction(ws, ws->qp.pn, ws->qp.pdn);
        ap = a2 < ap ? a2 : ap;
        ad = d2 < ad ? d2 : ad;
        for (size_t ic = 0; ic < n1; ++ic) {
            ws->qp.ts[ic] = ws->qp.ps[ic] + ap * ws->qp.pds[ic];
            ws->qp.tt[ic] = ws->qp.pt[ic] + ap * ws->qp.pdt[ic];
            ws->qp.tl[ic] = ws->qp.pl[ic] + ad * ws->qp.pdl[ic];
            ws->qp.tn[ic] = ws->qp.pn[ic] + ad * ws->qp.pdn[ic];
        }
        const double ratio = qp_gap(ws, ws->qp.ts, ws->qp.tt, ws->qp.tl, ws->qp.tn, rows) / gap;
        const double sigma = ratio * ratio * ratio;
        ++ws->stats.n_backward;
        if (qp_newton(ws, mu, sigma * gap, 1)) break;
        ap = qp_fraction(ws, ws->qp.ps, ws->qp.pds);
        ad = qp_fraction(ws, ws->qp.pl, ws->qp.pdl);
        a2 = qp_fraction(ws, ws->qp.pt, ws->qp.pdt);
        d2 = qp_fraction(ws, ws->qp.pn, ws->qp.pdn);
        ap = a2 < ap ? a2 : ap;
        ad = d2 < ad ? d2 : ad;
        for (size_t j = 0; j < (size_t)(N + 1) * NX; ++j) ws->qp.tdx[j] = ws->qp.ipdx[j] + ap * ws->qp.ddx[j];
        for (size_t j = 0; j < (size_t)N * NU; ++j) ws->qp.tdu[j] = ws->qp.ipdu[j] + ap * ws->qp.ddu[j];
        for (size_t ic = 0; ic < n1; ++ic) {
            ws->qp.ts[ic] = ws->qp.ps[ic] + ap * ws->qp.pds[ic];
            ws->qp.tt[ic] = ws->qp.pt[ic] + ap * ws->qp.pdt[ic];
            ws->qp.tl[ic] = ws->qp.pl[ic] + ad * ws->qp.pdl[ic];
            ws->qp.tn[ic] = ws->qp.pn[ic] + ad * ws->qp.pdn[ic];
        }
        /* the trial's primal residual: a trial past RESIDUAL (rounding grown with the weights) is refused */
        row_change(ws, ws->qp.tdx, ws->qp.tdu, ws->qp.pg);
        double residual = 0.0;
        for (size_t ic = 0; ic < n1; ++ic) {
            const int i = (int)(ic / NR), c = (int)(ic % NR);
            if (!QP_ROW(ws, i, c)) continue;
            const double e = fabs((qp_h0(ws, ic, c) + ws->qp.pg[ic]) + ws->qp.tt[ic] - ws->qp.ts[ic]);
            residual = e > residual || isnan(e) ? e : residual;
        }
        if (!(residual <= TK_QP_RESIDUAL)) break;
        memcpy(ws->qp.ipdx, ws->qp.tdx, sizeof(double) * (size_t)(N + 1) * NX);
        memcpy(ws->qp.ipdu, ws->qp.tdu, sizeof(double) * (size_t)N * NU);
        memcpy(ws->qp.ipK, ws->qp.Kn, sizeof(double) * (size_t)N * UX);
        memcpy(ws->qp.ps, ws->qp.ts, sizeof(double) * n1);
        memcpy(ws->qp.pt, ws->qp.tt, sizeof(double) * n1);
        memcpy(ws->qp.pl, ws->qp.tl, sizeof(double) * n1);
        memcpy(ws->qp.pn, ws->qp.tn, sizeof(double) * n1);
        gap = qp_gap(ws, ws->qp.ps, ws->qp.pt, ws->qp.pl, ws->qp.pn, rows);
    }
    /* the step and its policy, k = du - K dx */
    int finite = 1;
    memcpy(ws->lq.dx, ws->qp.ipdx, sizeof(double) * (size_t)(N + 1) * NX);
    memcpy(ws->lq.du, ws->qp.ipdu, sizeof(double) * (size_t)N * NU);
    memcpy(ws->lq.K, ws->qp.ipK, sizeof(double) * (size_t)N * UX);
    for (int i = 0; i < N; ++i)
        for (int a = 0; a < NU; ++a) {
            double fb = 0.0;
            for (int b = 0; b < NX; ++b) fb += ws->lq.K[(size_t)i * UX + a * NX + b] * ws->lq.dx[(size_t)i * NX + b];
            ws->lq.k[(size_t)i * NU + a] = ws->lq.du[(size_t)i * NU + a] - fb;
            finite &= isfinite(ws->lq.du[(size_t)i * NU + a]);
        }
    ws->lq.bw_valid = 0;
    row_change(ws, ws->lq.dx, ws->lq.du, ws->lq.chg);
    double lmax = 0.0;
    for (int i = 0; i <= N; ++i)
        for (int c = 0; c < NR; ++c) {
            const size_t ic = (size_t)i * NR + c;
            ws->act.active[ic] = i > 0 && (ws->model.rho[ic] - ws->act.bnd[c]) + ws->lq.chg[ic] <= TK_CROSS_TOL;
            if (QP_ROW(ws, i, c) && ws->qp.pt[ic] <= TK_CROSS_TOL && (ws->qp.pl[ic] > lmax || isnan(ws->qp.pl[ic])))
                lmax = ws->qp.pl[ic];
        }
    one_per_input(ws, NULL, ws->act.active);
    memcpy(ws->act.new_active, ws->act.active, n1);
    *lam_max = lmax;
    /* the certificate of a stationary nominal (l1qp.solve's bound) */
    double linear, quadratic, uu = 0.0, pen0 = 0.0, pen = 0.0;
    cost_change(ws, &linear, &quadratic);
    for (size_t j = 0; j < (size_t)N * NU; ++j) uu += ws->lq.du[j] * ws->lq.du[j];
    for (size_t ic = 0; ic < n1; ++ic) {
        const int i = (int)(ic / NR), c = (int)(ic % NR);
        if (!QP_ROW(ws, i, c)) continue;
        const double h = qp_h0(ws, ic, c);
        pen0 += pos_part(-h);
        pen += pos_part(-(h + ws->lq.chg[ic]));
    }
    ws->qp.bound = (-((linear + quadratic) + 0.5 * mu * uu) + w * (pen0 - pen)) + 2.0 * rows * gap;
    return finite && gap <= TK_QP_GAP_STEP;
}
