/* The Adapt initial path in C: the loop of adapt.py's adapt_path (docs/method.md, 'The initial paths'). */
#ifndef TK_ADAPT_H
#define TK_ADAPT_H

#ifdef __cplusplus
extern "C" {
#endif

/* Simulate the law tau = sat(gamma Lam(e)) on the estimated model, from x0 at rest, N steps of dt.
 * decay = 1 - dt d/m and gain_in = dt/m per joint; v_max may be NULL (no velocity clipping).
 * Writes xs (N+1 x nq), us (N x nq), taus (N x nq), row-major. Allocates nothing. */
void tk_adapt_path(int N, int nq, double dt, const double *x0, const double *x_goal, const double *gamma,
                   const double *decay, const double *gain_in, const double *tau_max, const double *v_max,
                   double *xs, double *us, double *taus, double *scratch /* 3 nq */);

#ifdef __cplusplus
}
#endif

#endif
