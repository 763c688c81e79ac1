/* The projected LQ (lq.py): the elastic rows' penalty blocks, the regularised Riccati backward pass, the
 * linear forward pass with the rows' multipliers, and the mu schedule of one solve (_solve_lq). */
#include "core.h"

/* ProjectedILQR._lq_problem, the elastic rows: each adds the quadratic model of its exact penalty,
 * 1/2 beta (rho + g d)^2 with beta = elastic w / max(|rho|, floor) (tk_options.elastic = ilqr.ELASTIC), to the LQ's cost (beta g g^T, beta rho g) of x_i
 * (g = drho; stage N: the terminal blocks), in the order of np.argwhere. The blocks are copied from the model at the first row of a stage. Redone
 * when w changes (the backward pass is then stale). */
void elastic_lq(tk_workspace *ws, double w)
{
    if (!ws->elastic.n || ws->elastic.w == w) return;
    const int N = ws->N;
    ws->elastic.w = w;
    ws->lq.bw_valid = 0;
    memset(ws->elastic.ex, 0, (size_t)N);
    ws->elastic.exN = 0;
    for (int i = 1; i <= N; ++i)
        for (int c = 0; c < NC; ++c) {
            if (!ELASTIC(ws, i, c)) continue;
            const double rho = ws->model.rho[(size_t)i * NR + c], beta = ws->opt->elastic * w / fmax(fabs(rho), TK_ELASTIC_FLOOR), br = beta * rho;
            const double *g = ws->model.drho + ((size_t)i * NC + c) * NX;
            double *Qb, *qb;
            if (i < N) {
                Qb = ws->elastic.Ql + (size_t)i * XX;
                qb = ws->elastic.ql + (size_t)i * NX;
                if (!ws->elastic.ex[i]) {
                    memcpy(Qb, ws->model.Q + (size_t)i * XX, sizeof(double) * XX);
                    memcpy(qb, ws->model.q + (size_t)i * NX, sizeof(double) * NX);
                    ws->elastic.ex[i] = 1;
                }
            } else {
                Qb = ws->elastic.QNl;
                qb = ws->elastic.qNl;
                if (!ws->elastic.exN) {
                    memcpy(Qb, ws->model.QN, sizeof(double) * XX);
                    memcpy(qb, ws->model.qN, sizeof(double) * NX);
                    ws->elastic.exN = 1;
                }
            }
            for (int a = 0; a < NX; ++a) {
                for (int b = 0; b < NX; ++b) Qb[a * NX + b] += beta * (g[a] * g[b]);
                qb[a] += br * g[a];
            }
        }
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

/* The backward stage comes in two specialisations, unlike the elastic QP's recursion (l1qp.c), which
 * is written once over core.h's products with A and B: the kinematic stage sums only over the support
 * of Theta and Gamma and gathers a selection Z (0.85 us per stage at N = 5000, the hot loop of the
 * solve), and the dense stage over all of x and u. One stage over the dynamics interface would add
 * the support's exact zeros in another order (not bitwise the same) and cost the kinematic stage its
 * sparsity. Both share riccati_core and nullspace_stage. */
#if TK_KINEMATIC
/* One backward stage; returns 1 if the reduced Hessian + mu I is not positive definite. */
static int stage(tk_workspace *ws, int i, double mu)
{
    double C[MM], G[MM], g[M], Shat[MM], shat[M];
    unsigned char act[M];
    const double *Sn = ws->lq.S + (size_t)(i + 1) * MM, *sn = ws->lq.s + (size_t)(i + 1) * M;
    const double *Q = LQ_Q(ws, i), *q = LQ_q(ws, i);
    const double *R = STAGE_R(ws, i), *r = ws->model.r + (size_t)i * M;
    const double *P = STAGE_P(ws, i);
    double *K = ws->lq.K + (size_t)i * MM, *k = ws->lq.k + (size_t)i * M;
    double *S = ws->lq.S + (size_t)i * MM, *s = ws->lq.s + (size_t)i * M;
    /* full input space: C = Hu = R + dt^2 S', G = Gu = P + dt S', g = gu = r + dt s';
     * Shat = Q + S', shat = q + s' (the unconstrained A_t = I) */
    for (int a = 0; a < M; ++a) {
        act[a] = 1;
        g[a] = r[a] + DT * sn[a];
        shat[a] = q[a] + sn[a];
        for (int b = 0; b < M; ++b) {
            const double ds = DT * Sn[a * M + b];
            C[a * M + b] = TK_R_DIAG ? ds * DT : R[a * M + b] + ds * DT;  /* a diagonal R: added below */
            G[a * M + b] = TK_P_ZERO ? ds : P[a * M + b] + ds;
            Shat[a * M + b] = Q[a * M + b] + Sn[a * M + b];
        }
        if (TK_R_DIAG) C[a * M + a] += R[a * M + a];
    }
    if (ws->proj.nrow[i] == 0) return riccati_core(C, G, g, act, mu, Shat, shat, S, s, K, k);

    /* constrained: du = Theta + Gamma dx + Z v; Theta and Gamma vanish outside the support T */
    const int p = M - ws->proj.rank[i];
    const double *Th = ws->proj.Theta + (size_t)i * M, *Ga = ws->proj.Gamma + (size_t)i * MM;
    const int *T = ws->proj.supp + (size_t)i * M, nt = ws->proj.nsupp[i];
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
    if (!TK_P_ZERO) {  /* shat += P^T Theta, Shat += Gamma^T P + P^T Gamma */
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
    }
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
    if (ws->proj.sel[i]) {
        /* Z = columns F of I: the fixed coordinates become padding */
        for (int a = 0; a < M; ++a) act[a] = 0;
        const int *F = ws->proj.freeidx + (size_t)i * M;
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
    return nullspace_stage(C, G, g, ws->proj.Z + (size_t)i * MM, p, Th, Ga, mu, Shat, shat, S, s, K, k);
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
    const double *Sn = ws->lq.S + (size_t)(i + 1) * XX, *sn = ws->lq.s + (size_t)(i + 1) * NX;
    const double *A = ws->model.A + (size_t)i * XX, *B = ws->model.B + (size_t)i * NX * NU;
    const double *Q = LQ_Q(ws, i), *q = LQ_q(ws, i);
    const double *R = STAGE_R(ws, i), *r = ws->model.r + (size_t)i * NU;
    double *K = ws->lq.K + (size_t)i * UX, *k = ws->lq.k + (size_t)i * NU;
    double *S = ws->lq.S + (size_t)i * XX, *s = ws->lq.s + (size_t)i * NX;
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
            double v = TK_P_ZERO ? 0.0 : STAGE_P(ws, i)[a * NX + b];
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
    if (ws->proj.nrow[i] == 0) {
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
    const int p = NU - ws->proj.rank[i];
    const double *Th = ws->proj.Theta + (size_t)i * NU, *Ga = ws->proj.Gamma + (size_t)i * UX, *Z = ws->proj.Z + (size_t)i * UU;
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
        const double *P = STAGE_P(ws, i);
        for (int c = 0; c < NU && !TK_P_ZERO; ++c) t += P[c * NX + a] * Th[c];
        for (int c = 0; c < NX; ++c) t += At[c * NX + a] * sp[c];
        shat[a] = t;
        for (int b = 0; b < NX; ++b) {
            double v = Q[a * NX + b];
            for (int c = 0; c < NU; ++c) {
                v += Ga[c * NX + a] * RG[c * NX + b];
                if (!TK_P_ZERO) v += Ga[c * NX + a] * P[c * NX + b] + P[c * NX + a] * Ga[c * NX + b];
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
        double *S = ws->lq.S + (size_t)N * XX, *s = ws->lq.s + (size_t)N * NX;
        for (int a = 0; a < NX; ++a) {
            const double *QN = ws->elastic.exN ? ws->elastic.QNl : ws->model.QN, *qN = ws->elastic.exN ? ws->elastic.qNl : ws->model.qN;
            for (int b = 0; b < NX; ++b) S[a * NX + b] = 0.5 * (QN[a * NX + b] + QN[b * NX + a]);
            s[a] = qN[a];
        }
    }
    for (int i = hi; i >= 0; --i) {
        ++ws->stats.n_backward_stages;
#if defined(__GNUC__)
        if (i >= 2) {  /* the sweep runs down in memory, which hardware prefetchers follow poorly */
            const char *pq = (const char *)(ws->model.Q + (size_t)(i - 2) * XX);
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
void row_change(const tk_workspace *ws, const double *dx, const double *du, double *chg_all)
{
    for (int i = 0; i <= ws->N; ++i) {
        double t[NCA];
        double *chg = chg_all + (size_t)i * NR;
        tk_drho_times(ws->model.drho + (size_t)i * NC * NX, dx + (size_t)i * NX, t);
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
                const double *E = ws->model.hE + ((size_t)(i - 1) * NI + k) * NU, *F = ws->model.hF + ((size_t)(i - 1) * NI + k) * NX;
                double e = 0.0, f = 0.0;
                for (int a = 0; a < NU; ++a) e += E[a] * u[a];
                for (int a = 0; a < NX; ++a) f += F[a] * x[a];
                chg[NMIX + k] = e + f;
            }
        }
    }
}



static void forward_and_multipliers(tk_workspace *ws)
{
    const int N = ws->N;
    double *dx = ws->lq.dx, *du = ws->lq.du;
    for (int a = 0; a < NX; ++a) dx[a] = 0.0;
    for (int i = 0; i < N; ++i) {
        const double *Ki = ws->lq.K + (size_t)i * UX, *ki = ws->lq.k + (size_t)i * NU, *x = dx + (size_t)i * NX;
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
    for (size_t ic = 0; ic < n1; ++ic) ws->lq.lam[ic] = 0.0;
    double lam_max = 0.0;
    for (int i = 0; i < N; ++i) {
        const int k = ws->proj.nrow[i];
        if (!k) continue;
        /* the gradient on du_i: r + R du + P dx + B^T (s' + S' dx') (lq.row_multipliers) */
        const double *Sn = ws->lq.S + (size_t)(i + 1) * XX, *sn = ws->lq.s + (size_t)(i + 1) * NX;
        const double *xn = dx + (size_t)(i + 1) * NX, *u = du + (size_t)i * NU;
        const double *r = ws->model.r + (size_t)i * NU, *R = STAGE_R(ws, i);
        double grad[NU], cs[NX];
        for (int a = 0; a < NX; ++a) {
            double t = sn[a];
            for (int b = 0; b < NX; ++b) t += Sn[a * NX + b] * xn[b];
            cs[a] = t;
        }
        for (int a = 0; a < NU; ++a) {
            double t;
            if (TK_R_DIAG) {
                t = r[a] + R[a * NU + a] * u[a];
            } else {
                t = r[a];
                for (int b = 0; b < NU; ++b) t += R[a * NU + b] * u[b];
            }
            const double *P = STAGE_P(ws, i), *x = dx + (size_t)i * NX;
            for (int b = 0; b < NX && !TK_P_ZERO; ++b) t += P[a * NX + b] * x[b];
            if (TK_KINEMATIC) {  /* B^T c = dt c */
                grad[a] = t + DT * cs[a];
            } else {
                const double *B = ws->model.B + (size_t)i * NX * NU;
                double bc = 0.0;
                for (int b = 0; b < NX; ++b) bc += B[b * NU + a] * cs[b];
                grad[a] = t + bc;
            }
        }
        const double *pinv = ws->proj.pinv + (size_t)i * NU * NR;
        const double *scale = ws->proj.scale + (size_t)i * NR;
        const int *idx = ws->proj.rowidx + (size_t)i * NR;
        for (int j = 0; j < k; ++j) {
            double t = 0.0;
            for (int a = 0; a < NU; ++a) t += pinv[j * NU + a] * grad[a];
            const double nu = -t / scale[j];  /* state row: nu_state[i + 1]; input row: nu_input[i] */
            const double lam = -nu;
            ws->lq.lam[(size_t)(i + 1) * NR + idx[j]] = lam;
            lam_max = (lam > lam_max || isnan(lam)) ? lam : lam_max;
        }
    }
    ws->lq.lam_max = lam_max;
    row_change(ws, dx, du, ws->lq.chg);
}


/* ProjectedILQR._solve_lq: project, backward with the mu schedule, linear forward + multipliers.
 * Returns 1 on success; *mu is updated. */
int solve_lq(tk_workspace *ws, double *mu)
{
    const tk_options *o = ws->opt;
    double t0 = now();
    project(ws);
    double t1 = now();
    ws->stats.t_proj += t1 - t0;
    int ok;
    for (;;) {
        ++ws->stats.n_backward;
        /* stages above the highest re-projected one are unchanged if mu is */
        const int hi = ws->lq.bw_valid && ws->lq.bw_mu == *mu ? ws->proj.hi : ws->N - 1;
        ok = !backward(ws, *mu, hi);
        ws->lq.bw_valid = ok;
        ws->lq.bw_mu = *mu;
        if (ok || *mu >= o->mu_max) break;
        double m2 = 10 * *mu;
        m2 = m2 > o->mu_min ? m2 : o->mu_min;
        *mu = m2 < o->mu_max ? m2 : o->mu_max;
    }
    double t2 = now();
    ws->stats.t_bw += t2 - t1;
    if (ok) forward_and_multipliers(ws);
    ws->stats.t_fw += now() - t2;
    return ok;
}
