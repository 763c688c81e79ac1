/* The projection of a stage's active rows (lq.stack_stage_constraints + projection.project_constraints):
 * the rows' relative-degree test, the SVD, pseudo-inverse, nullspace Z and the substitution Theta, Gamma. */
#include "core.h"

/* ------------------------------------------------------------------------------------------ */
/* projection (lq.stack_stage_constraints + projection.project_constraints)                  */

/* support of Gamma and Theta at stage i: the indices whose row or column is not zero (the
 * kinematic backward stage works on it; there NX = NU = M) */
static void support(tk_workspace *ws, int i)
{
    const double *Theta = ws->proj.Theta + (size_t)i * M, *Gamma = ws->proj.Gamma + (size_t)i * MM;
    int *T = ws->proj.supp + (size_t)i * M, nt = 0;
    for (int a = 0; a < M; ++a) {
        int nz = Theta[a] != 0.0;
        for (int b = 0; b < M; ++b) nz |= Gamma[a * M + b] != 0.0 || Gamma[b * M + a] != 0.0;
        if (nz) T[nt++] = a;
    }
    ws->proj.nsupp[i] = nt;
}

/* Theta = pinv es, es = e / scale, from the stored pinv and row scales and the current targets
 * (e = delta for both kinds of rows: b = 0); then the support. The end of a projection, and all of
 * it on a new model whose active rows at stage i have constant Jacobians (the SVD, pinv, Z and Gamma
 * stored are still theirs). */
void stage_targets(tk_workspace *ws, int i)
{
    const int k = ws->proj.nrow[i];
    if (k == 0) return;
    const double *d = ws->act.delta + (size_t)(i + 1) * NR, *scale = ws->proj.scale + (size_t)i * NR;
    const double *pinv = ws->proj.pinv + (size_t)i * NU * NR;
    const int *idx = ws->proj.rowidx + (size_t)i * NR;
    double es[NR], *Theta = ws->proj.Theta + (size_t)i * NU;
    for (int j = 0; j < k; ++j) es[j] = d[idx[j]] / scale[j];
    for (int a = 0; a < NU; ++a) {
        double t = 0.0;
        for (int j = 0; j < k; ++j) t += pinv[j * NU + a] * es[j];
        Theta[a] = t;
    }
    if (TK_KINEMATIC) support(ws, i);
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
    const unsigned char *act = ws->act.active + (size_t)(i + 1) * NR;
    const double *C = ws->model.drho + (size_t)(i + 1) * NC * NX;
    int *idx = ws->proj.rowidx + (size_t)i * NR;
    double *scale = ws->proj.scale + (size_t)i * NR;
    double *Gamma = ws->proj.Gamma + (size_t)i * UX;
    double *Z = ws->proj.Z + (size_t)i * UU, *pinv = ws->proj.pinv + (size_t)i * NU * NR;  /* k x NU (transposed) */
    const double *B = ws->model.B + (size_t)i * NX * NU;  /* not stored when TK_KINEMATIC: ||B||_2 = |dt| */

    const double *hE = ws->model.hE + (size_t)i * NI * NU, *hF = ws->model.hF + (size_t)i * NI * NX;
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
        double bfro = fabs(DT);  /* ||B||_F >= ||B||_2; ||B||_2 itself only when the shortcut does not decide */
        if (!TK_KINEMATIC) {
            bfro = 0.0;
            for (int a = 0; a < NX * NU; ++a) bfro += B[a] * B[a];
            bfro = sqrt(bfro);
        }
        double ref = o->tau_rd * sqrt(fro2) * bfro;  /* ||C||_F >= ||C||_2: passing this keeps the row */
        int all = 1;
        for (int j = 0; j < kc; ++j) all &= crn[j] > ref;
        if (!all) {
            for (int j = 0; j < kc; ++j)
                for (int a = 0; a < NX; ++a) ws->proj.En[j * NX + a] = C[cidx[j] * NX + a];
            const double cnorm = tk_norm2(kc, NX, ws->proj.En, NX, ws->proj.nrm);
            ref = o->tau_rd * cnorm * (TK_KINEMATIC ? fabs(DT) : tk_norm2(NX, NU, B, NU, ws->proj.nrm));
        }
        for (int j = 0; j < kc; ++j)
            if (all || crn[j] > ref) {
                idx[k] = cidx[j];
                rn[k++] = crn[j];
            }
    }
    ws->proj.nrow[i] = k;
    if (k == 0) {
        ws->proj.rank[i] = 0;
        ws->proj.sel[i] = 1;
        return;  /* unconstrained stage: Z = I, Theta = Gamma = 0 (handled in the backward pass) */
    }
    /* row scaling (docs/method.md, 'Projection'): Es = E / ||E_j|| (es = e / ||E_j|| in stage_targets) */
    for (int j = 0; j < k; ++j) {
        scale[j] = rn[j] > o->sigma_floor ? rn[j] : 1.0;
        const int c = idx[j];
        if (c >= NMIX) {
            for (int a = 0; a < NU; ++a) ws->proj.E[j * NU + a] = hE[(c - NMIX) * NU + a] / scale[j];
        } else if (c >= NC) {
            const int joint = (c - NC) / 2;
            const double sign = (c - NC) % 2 ? 1.0 : -1.0;  /* d(vmax -+ u)/du = -+e_j */
            for (int a = 0; a < NU; ++a) ws->proj.E[j * NU + a] = (a == joint ? sign : 0.0) / scale[j];
        } else {
            row_times_B(ws, i, C + c * NX, cb);
            for (int a = 0; a < NU; ++a) ws->proj.E[j * NU + a] = cb[a] / scale[j];
        }
    }
    /* thin SVD by one-sided Jacobi: E <- Es V (orthogonal columns), V full */
    const int sweeps = tk_jacobi_svd(k, NU, ws->proj.E, NU, ws->proj.V, ws->proj.sv, 60);
    ws->proj.sel[i] = sweeps == 0;  /* no rotation: V = I, Z is a selection of columns of I */
    double smax = 0.0;
    for (int j = 0; j < NU; ++j) smax = ws->proj.sv[j] > smax ? ws->proj.sv[j] : smax;
    const double thr = o->tau_rank * (smax > o->sigma_floor ? smax : o->sigma_floor);
    /* pinv = V_r Sigma_r^-1 U_r^T = sum_{sigma_j > thr} v_j (Es v_j)^T / sigma_j^2; Z = the other v_j */
    int rank = 0, p = 0;
    for (int j = 0; j < k; ++j)
        for (int a = 0; a < NU; ++a) pinv[j * NU + a] = 0.0;
    for (int col = 0; col < NU; ++col) {
        if (ws->proj.sv[col] > thr) {
            const double inv2 = 1.0 / (ws->proj.sv[col] * ws->proj.sv[col]);
            for (int a = 0; a < NU; ++a) {
                const double va = ws->proj.V[a * NU + col] * inv2;
                for (int j = 0; j < k; ++j) pinv[j * NU + a] += va * ws->proj.E[j * NU + col];
            }
            ++rank;
        }
    }
    int *F = ws->proj.freeidx + (size_t)i * NU;
    for (int col = 0; col < NU; ++col)
        if (!(ws->proj.sv[col] > thr)) {
            for (int a = 0; a < NU; ++a) Z[a * NU + p] = ws->proj.V[a * NU + col];
            F[p] = col;
            ++p;
        }
    ws->proj.rank[i] = rank;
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
        if (TK_KINEMATIC) {  /* F = C A = C */
            for (int e = tk_drho_ptr[c]; e < tk_drho_ptr[c + 1]; ++e) {
                const int b = tk_drho_col[e];
                const double f = C[c * NX + b] / scale[j];
                for (int a = 0; a < NU; ++a) PF[a * NX + b] += pinv[j * NU + a] * f;
            }
            continue;
        }
        const double *A = ws->model.A + (size_t)i * XX;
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
    }
    for (int a = 0; a < UX; ++a) Gamma[a] = -PF[a];
    stage_targets(ws, i);
}

/* Re-project the stages whose active rows changed since the last projection of this model; on a
 * new model, a stage with the same active rows, all of constant Jacobian (joint-window rows of a
 * kinematic problem, control-bound rows; not the mixed rows), only gets new targets. */
void project(tk_workspace *ws)
{
    ws->proj.hi = -1;
    for (int i = 0; i < ws->N; ++i) {
        const unsigned char *act = ws->act.active + (size_t)(i + 1) * NR;
        unsigned char *used = ws->proj.used + (size_t)i * NR;
        if (ws->proj.any && memcmp(act, used, NR) == 0) {
            if (ws->proj.valid) continue;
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
        ++ws->stats.n_projected;
        ws->proj.hi = i;
    }
    ws->proj.valid = ws->proj.any = 1;
}
