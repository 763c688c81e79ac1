/* Small dense linear algebra, see linalg.h. */
#include "linalg.h"

#include <math.h>
#include <string.h>

int tk_chol(int n, double *A, int lda)
{
    for (int j = 0; j < n; ++j) {
        double *Aj = A + j * lda;
        double d = Aj[j];
        for (int k = 0; k < j; ++k) d -= Aj[k] * Aj[k];
        if (!(d > 0.0)) return 1;  /* also catches NaN, like LAPACK potrf */
        d = sqrt(d);
        Aj[j] = d;
        const double inv = 1.0 / d;
        for (int i = j + 1; i < n; ++i) {
            double *Ai = A + i * lda;
            double v = Ai[j];
            for (int k = 0; k < j; ++k) v -= Ai[k] * Aj[k];
            Ai[j] = v * inv;
        }
    }
    return 0;
}

void tk_chol_solve(int n, const double *L, int lda, double *B, int nrhs, int ldb)
{
    /* forward: L Y = B */
    for (int i = 0; i < n; ++i) {
        double *Bi = B + i * ldb;
        const double *Li = L + i * lda;
        for (int k = 0; k < i; ++k) {
            const double lik = Li[k];
            const double *Bk = B + k * ldb;
            for (int c = 0; c < nrhs; ++c) Bi[c] -= lik * Bk[c];
        }
        const double inv = 1.0 / Li[i];
        for (int c = 0; c < nrhs; ++c) Bi[c] *= inv;
    }
    /* backward: L^T X = Y */
    for (int i = n - 1; i >= 0; --i) {
        double *Bi = B + i * ldb;
        for (int k = i + 1; k < n; ++k) {
            const double lki = L[k * lda + i];
            const double *Bk = B + k * ldb;
            for (int c = 0; c < nrhs; ++c) Bi[c] -= lki * Bk[c];
        }
        const double inv = 1.0 / L[i * lda + i];
        for (int c = 0; c < nrhs; ++c) Bi[c] *= inv;
    }
}

int tk_jacobi_svd(int k, int m, double *A, int lda, double *V, double *sigma, int max_sweeps)
{
    const double eps = 2.220446049250313e-16;
    memset(V, 0, sizeof(double) * (size_t)m * (size_t)m);
    for (int j = 0; j < m; ++j) V[j * m + j] = 1.0;
    /* columns below 1e-15 ||A||_F are numerically zero: rotating them changes nothing that matters
     * and, when k < m, would go on until they underflow */
    double fro2 = 0.0;
    for (int r = 0; r < k; ++r)
        for (int j = 0; j < m; ++j) fro2 += A[r * lda + j] * A[r * lda + j];
    const double tiny = 1e-30 * fro2;
    int sweep = 0;
    for (; sweep < max_sweeps; ++sweep) {
        int rotated = 0;
        for (int p = 0; p < m - 1; ++p) {
            for (int q = p + 1; q < m; ++q) {
                double alpha = 0.0, beta = 0.0, gamma = 0.0;
                for (int r = 0; r < k; ++r) {
                    const double ap = A[r * lda + p], aq = A[r * lda + q];
                    alpha += ap * ap;
                    beta += aq * aq;
                    gamma += ap * aq;
                }
                if (gamma == 0.0 || alpha <= tiny || beta <= tiny || fabs(gamma) <= eps * sqrt(alpha * beta))
                    continue;
                rotated = 1;
                const double zeta = (beta - alpha) / (2.0 * gamma);
                const double t = (zeta >= 0.0 ? 1.0 : -1.0) / (fabs(zeta) + sqrt(1.0 + zeta * zeta));
                const double c = 1.0 / sqrt(1.0 + t * t), s = c * t;
                for (int r = 0; r < k; ++r) {
                    const double ap = A[r * lda + p], aq = A[r * lda + q];
                    A[r * lda + p] = c * ap - s * aq;
                    A[r * lda + q] = s * ap + c * aq;
                }
                for (int r = 0; r < m; ++r) {
                    const double vp = V[r * m + p], vq = V[r * m + q];
                    V[r * m + p] = c * vp - s * vq;
                    V[r * m + q] = s * vp + c * vq;
                }
            }
        }
        if (!rotated) break;
    }
    for (int j = 0; j < m; ++j) {
        double n2 = 0.0;
        for (int r = 0; r < k; ++r) n2 += A[r * lda + j] * A[r * lda + j];
        sigma[j] = sqrt(n2);
    }
    return sweep;
}

double tk_norm2(int k, int m, const double *A, int lda, double *work)
{
    double *B = work, *V = work + k * m, *sv = V + m * m;
    for (int r = 0; r < k; ++r) memcpy(B + r * m, A + r * lda, sizeof(double) * (size_t)m);
    tk_jacobi_svd(k, m, B, m, V, sv, 60);
    double s = 0.0;
    for (int j = 0; j < m; ++j) s = sv[j] > s ? sv[j] : s;
    return s;
}
