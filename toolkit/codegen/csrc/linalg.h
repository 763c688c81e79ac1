/* Small dense linear algebra for the projected iLQR core (row-major storage).
 *
 * Only what the solver needs, for matrices of a few rows and columns (n = 7 for the arms):
 *   - tk_chol / tk_chol_solve: Cholesky factorisation A = L L^T and solves, failing like LAPACK
 *     potrf (a pivot <= 0 or NaN) so that the mu schedule (method.md, 'Riccati recursion') decides alike;
 *   - tk_jacobi_svd: one-sided (Hestenes) Jacobi SVD of a k x m matrix, giving the full m x m V,
 *     which the rank-revealing projection of docs/method.md, 'Projection' needs (nullspace basis = columns of V
 *     with small singular values). Accurate to working precision; no allocation.
 * Allocation-free: every routine works in caller memory.
 */
#ifndef TK_LINALG_H
#define TK_LINALG_H

/* In-place Cholesky of the leading n x n block of A (row stride lda): lower triangle <- L.
 * Returns 0 on success, 1 if a pivot is not positive (or NaN). The upper triangle is untouched. */
int tk_chol(int n, double *A, int lda);

/* Solve (L L^T) X = B in place for B (n x nrhs, row stride ldb), L from tk_chol. */
void tk_chol_solve(int n, const double *L, int lda, double *B, int nrhs, int ldb);

/* One-sided Jacobi SVD of A (k x m, row stride lda), overwritten by A V (columns mutually orthogonal,
 * column j has norm sigma_j). V (m x m, row stride m) receives the right singular vectors (column j),
 * sigma (m) the singular values (unsorted). Returns the number of sweeps (max_sweeps if not converged). */
int tk_jacobi_svd(int k, int m, double *A, int lda, double *V, double *sigma, int max_sweeps);

/* Spectral norm of A (k x m, row stride lda); work needs k*m + m*m + m doubles. */
double tk_norm2(int k, int m, const double *A, int lda, double *work);

#endif
