#include "adapt.h"

void tk_adapt_path(int N, int nq, double dt, const double *x0, const double *x_goal, const double *gamma,
                   const double *decay, const double *gain_in, const double *tau_max, const double *v_max,
                   double *xs, double *us, double *taus, double *scratch)
{
    double *v = scratch, *integral = scratch + nq, *e_prev = scratch + 2 * nq;
    for (int j = 0; j < nq; ++j) {
        xs[j] = x0[j];
        v[j] = 0.0;
        integral[j] = 0.0;
        e_prev[j] = x_goal[j] - x0[j]; /* e_{-1} := e_0, so edot_0 = 0 */
    }
    for (int i = 0; i < N; ++i) {
        const double *x = xs + (long)i * nq;
        double *x_next = xs + (long)(i + 1) * nq;
        for (int j = 0; j < nq; ++j) {
            const double e = x_goal[j] - x[j];
            integral[j] = integral[j] + e * dt; /* I_i includes the current step */
            const double e_dot = (e - e_prev[j]) / dt;
            double tau = gamma[j] * (e * (e * e + e_dot * e_dot + integral[j] * integral[j]));
            if (tau > tau_max[j]) tau = tau_max[j];
            if (tau < -tau_max[j]) tau = -tau_max[j];
            v[j] = decay[j] * v[j] + gain_in[j] * tau;
            if (v_max) {
                if (v[j] > v_max[j]) v[j] = v_max[j];
                if (v[j] < -v_max[j]) v[j] = -v_max[j];
            }
            taus[(long)i * nq + j] = tau;
            us[(long)i * nq + j] = v[j];
            x_next[j] = x[j] + dt * v[j];
            e_prev[j] = e;
        }
    }
}
