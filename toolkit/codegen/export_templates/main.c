/* main.c -- example: solve the bundled problem "@PROBLEM@" and print the result as one JSON object.
 *
 *     planner_example [REPEATS]
 *
 * REPEATS (default 1) solves the same problem that many times with the same planner (to time it and
 * to check the solves are repeatable). Printed: status, iterations, cost, timings, the per-iteration
 * history, the frame goal at the end ("goal_outcome": reached, distance_m, rotation_error_rad and the
 * blocking rows' names, tk_planner_goal_outcome; status "goal_not_reached" where the solver converged
 * but the goal is missed by more than TK_GOAL_TOLERANCE), the coarse start's solve (or null), and the trajectory xs ((N + 1) x nx) and us (N x nu)
 * with %.17g (round-trip exact); then the plans toward new goals made in C alone ("replans").
 * With TK_COUNT_ALLOCS (CMake option, GNU ld), "heap_allocations_during_solve" counts the calls of
 * malloc / calloc / realloc / free made by the solver code during the solves, and
 * "heap_calls_before_solve" those of the set-up (which shows the counter works); else both are null.
 * Exit status: 0 if the solver ran (whatever its status, goal_not_reached included), 2 on an API error.
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "planner.h"
#include "problem_data.h"

#ifdef TK_COUNT_ALLOCS
long tk_heap_calls(void); /* alloc_count.c */
#define HEAP_CALLS() tk_heap_calls()
#else
#define HEAP_CALLS() 0L
#endif

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* a JSON number (%.17g round-trips doubles); null for NaN and inf, which JSON lacks */
static void num(double v)
{
    if (isfinite(v))
        printf("%.17g", v);
    else
        printf("null");
}

static void matrix(const char *name, const double *a, int rows, int cols)
{
    printf(",\n\"%s\": [", name);
    for (int i = 0; i < rows; ++i) {
        printf(i ? ",\n[" : "\n[");
        for (int j = 0; j < cols; ++j) {
            if (j) printf(", ");
            num(a[(size_t)i * cols + j]);
        }
        printf("]");
    }
    printf("]");
}

/* the per-iteration history of one solve, as a JSON array */
static void history(const tk_output *out)
{
    printf("[");
    for (int it = 0; it < out->iterations; ++it) {
        printf(it ? ",\n{" : "\n{");
        printf("\"iteration\": %d, \"cost\": ", it);
        num(out->h_cost[it]);
        printf(", \"merit\": ");
        num(out->h_merit[it]);
        printf(", \"violation\": ");
        num(out->h_violation[it]);
        printf(", \"step\": ");
        num(out->h_step[it]);
        printf(", \"regularization\": ");
        num(out->h_regularization[it]);
        printf(", \"predicted\": ");
        num(out->h_predicted[it]);
        printf(", \"slope\": ");
        num(out->h_slope[it]);
        printf(", \"penalty\": ");
        num(out->h_penalty[it]);
        printf(", \"active_rows\": %d, \"inner_solves\": %d}", out->h_active_rows[it], out->h_inner_solves[it]);
    }
    printf("]");
}

/* "goal_outcome": the frame goal at the end of the last solve (tk_planner_goal_outcome): reached, the distance
 * (m), the rotation error (rad) and the names of the rows that keep it away; null in a package
 * without a frame goal */
static void goal_outcome(const tk_planner *p)
{
    int reached = 0, rows[TK_NC > 0 ? TK_NC : 1];
    double distance = 0.0, rotation = 0.0;
    const int n = tk_planner_goal_outcome(p, &reached, &distance, &rotation, rows, TK_NC);
    printf(", \"goal_outcome\": ");
    if (n < 0) {
        printf("null");
        return;
    }
    printf("{\"reached\": %s, \"distance_m\": ", reached ? "true" : "false");
    num(distance);
    printf(", \"rotation_error_rad\": ");
    num(rotation);
    printf(", \"blocking_rows\": [");
    for (int k = 0; k < n; ++k) printf(k ? ", \"%s\"" : "\"%s\"", tk_planner_row_name(rows[k]));
    printf("]}");
}

static int cmp_double(const void *a, const void *b)
{
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv)
{
    const int repeats = argc > 1 ? atoi(argv[1]) : 1;
    if (repeats < 1) {
        fprintf(stderr, "usage: %s [REPEATS >= 1]\n", argv[0]);
        return 2;
    }
    tk_planner *p = tk_bundled_create(); /* all allocations happen here */
    if (!p) {
        fprintf(stderr, "tk_bundled_create failed\n");
        return 2;
    }
    const int N = tk_planner_horizon(p), nq = tk_planner_nq(), nx = tk_planner_nx(), nu = tk_planner_nu();
    double *times = malloc(sizeof(double) * (size_t)repeats);
    double *xs_first = malloc(sizeof(double) * (size_t)(N + 1) * nx);
    if (!times || !xs_first) {
        fprintf(stderr, "out of memory\n");
        return 2;
    }
    int status = 0, identical = 1;
    const long heap_calls_setup = HEAP_CALLS(); /* tk_bundled_create + the two buffers above: >= 4 */
    long heap_calls = 0;
    for (int r = 0; r < repeats; ++r) {
        const long h0 = HEAP_CALLS();
        const double t0 = now();
        status = tk_planner_solve(p);
        times[r] = now() - t0;
        heap_calls += HEAP_CALLS() - h0;
        if (status < 0) {
            fprintf(stderr, "tk_planner_solve: %s\n", tk_planner_status_name(status));
            return 2;
        }
        if (r == 0)
            memcpy(xs_first, tk_planner_xs(p), sizeof(double) * (size_t)(N + 1) * nx);
        else if (memcmp(xs_first, tk_planner_xs(p), sizeof(double) * (size_t)(N + 1) * nx) != 0)
            identical = 0;
    }
    const double first_time = times[0];
    qsort(times, (size_t)repeats, sizeof(double), cmp_double);
    const tk_output *out = tk_planner_output(p);

    printf("{\"problem\": \"%s\", \"method\": \"%s\", \"dynamics\": \"%s\", \"N\": %d, \"nq\": %d, \"nx\": %d, "
           "\"nx_dynamics\": %d, \"nu\": %d, \"nc\": %d, \"dt\": ", tk_bundled_problem, tk_bundled_method,
           tk_planner_dynamics(), N, nq, nx, tk_planner_nx_dynamics(), nu, tk_planner_nc());
    num(tk_planner_dt());
    printf(",\n\"status\": \"%s\", \"status_code\": %d, \"iterations\": %d, \"cost\": ", tk_planner_status_name(status),
           status, tk_planner_iterations(p));
    num(tk_planner_cost(p));
    goal_outcome(p);
    printf(", \"active_rows\": %d,\n\"solve_time_s\": ", out->active_rows);
    num(first_time);
    printf(", \"solve_time_median_s\": ");
    num(times[repeats / 2]);
    printf(", \"solve_time_min_s\": ");
    num(times[0]);
    printf(", \"repeats\": %d, \"repeat_identical\": %s,\n\"time_c_total_s\": ", repeats, identical ? "true" : "false");
    num(out->time_total);
    printf(", \"time_linearize_s\": ");
    num(out->time_linearize);
    printf(", \"time_project_s\": ");
    num(out->time_project);
    printf(", \"time_backward_s\": ");
    num(out->time_backward);
    printf(", \"time_forward_s\": ");
    num(out->time_forward);
    printf(",\n\"backward_passes\": %d, \"rollouts\": %d, \"workspace_bytes\": %lu,\n", out->n_backward,
           out->n_rollouts, (unsigned long)tk_planner_bytes(N, tk_bundled_options.max_iter));
#ifdef TK_COUNT_ALLOCS
    printf("\"heap_allocations_during_solve\": %ld, \"heap_calls_before_solve\": %ld,\n", heap_calls,
           heap_calls_setup);
#else
    (void)heap_calls;
    (void)heap_calls_setup;
    printf("\"heap_allocations_during_solve\": null, \"heap_calls_before_solve\": null,\n");
#endif
    /* the coarse start (plan()'s): its grid's solve, or null */
    const tk_output *coarse = tk_planner_coarse_output(p);
    printf("\"coarse_factor\": %d, \"coarse\": ", tk_planner_coarse_factor());
    if (coarse) {
        printf("{\"N\": %d, \"dt\": ", N / tk_planner_coarse_factor());
        num(tk_planner_coarse_dt());
        printf(", \"status\": \"%s\", \"iterations\": %d, \"cost\": ", tk_planner_status_name(coarse->status),
               coarse->iterations);
        num(coarse->cost);
        printf(", \"time_c_total_s\": ");
        num(coarse->time_total);
        printf(", \"history\": ");
        history(coarse);
        printf("},\n");
    } else {
        printf("null,\n");
    }
    printf("\"history\": ");
    history(out);
    matrix("xs", tk_planner_xs(p), N + 1, nx);
    matrix("us", tk_planner_us(p), N, nu);

    /* re-plan from the bundled start to three goals with no outside help: the joint goal (IK), the
     * Adapt path and, at the second order, its closed-loop rollout through the dynamics in C
     * (tk_planner_plan_pose). Kinematic packages: three new goals, the bundled one moved by 5 cm (a
     * pose goal's rotation also turned by 0.1 rad about the world z axis at the third); second-order
     * packages: the bundled goal itself (planned from scratch, not from the bundled reference), then
     * two moved by 5 cm. "replans" is null in a package that cannot (TK_PLANNER_ENOTSUP). */
    printf(",\n\"replans\": ");
    long replan_heap_calls = 0;
#if TK_BUNDLED_GOAL_OFFSET < 0
    printf("null");
#else
#if TK_NX_DYNAMICS == TK_NQ
    static const double moves[3][3] = {{0.05, 0.0, 0.0}, {0.0, -0.05, 0.0}, {-0.05, 0.0, 0.05}};
#else
    static const double moves[3][3] = {{0.0, 0.0, 0.0}, {0.05, 0.0, 0.0}, {-0.05, 0.0, 0.05}};
#endif
    for (int k = 0; k < 3; ++k) {
        double goal[3];
        for (int r = 0; r < 3; ++r) goal[r] = tk_bundled_params[TK_BUNDLED_GOAL_OFFSET + r] + moves[k][r];
        const double *R_goal = NULL;
#if TK_BUNDLED_ROTATION_OFFSET >= 0
        double R[9];
        const double *R0 = tk_bundled_params + TK_BUNDLED_ROTATION_OFFSET, turn = k == 2 ? 0.1 : 0.0;
        for (int c = 0; c < 3; ++c) { /* R = Rz(turn) R0, row-major */
            R[c] = cos(turn) * R0[c] - sin(turn) * R0[3 + c];
            R[3 + c] = sin(turn) * R0[c] + cos(turn) * R0[3 + c];
            R[6 + c] = R0[6 + c];
        }
        R_goal = R;
#endif
        const long h0 = HEAP_CALLS();
        const double t0 = now();
        status = tk_planner_plan_pose(p, tk_bundled_x0, goal, R_goal);
        const double t_plan = now() - t0;
        replan_heap_calls += HEAP_CALLS() - h0;
        if (status == TK_PLANNER_ENOTSUP) {
            printf("null");
            break;
        }
        if (status < 0) {
            fprintf(stderr, "tk_planner_plan: %s\n", tk_planner_status_name(status));
            return 2;
        }
        int reached = 0, clear = 0;
        double error_m = 0.0;
        tk_planner_joint_goal_report(p, &reached, &clear, &error_m);
        printf(k ? ",\n{\"goal\": [" : "[\n{\"goal\": [");
        for (int r = 0; r < 3; ++r) {
            if (r) printf(", ");
            num(goal[r]);
        }
        printf("]");
        if (R_goal) {
            printf(", \"R_goal\": [");
            for (int r = 0; r < 9; ++r) {
                if (r) printf(", ");
                num(R_goal[r]);
            }
            printf("]");
        }
        printf(", \"status\": \"%s\", \"iterations\": %d, \"cost\": ", tk_planner_status_name(status),
               tk_planner_iterations(p));
        num(tk_planner_cost(p));
        goal_outcome(p);
        printf(", \"plan_time_s\": ");
        num(t_plan);
        printf(", \"joint_goal_reached\": %s, \"joint_goal_clear\": %s", reached ? "true" : "false",
               clear ? "true" : "false");
        printf(", \"joint_goal\": [");
        for (int j = 0; j < tk_planner_nq(); ++j) {
            if (j) printf(", ");
            num(tk_planner_joint_goal(p)[j]);
        }
        printf("]");
        matrix("xs", tk_planner_xs(p), N + 1, nx);
        matrix("us", tk_planner_us(p), N, nu);
        printf("}");
        if (k == 2) printf("]");
    }
#endif
#ifdef TK_COUNT_ALLOCS
    printf(",\n\"heap_allocations_during_replans\": %ld", replan_heap_calls);
#else
    (void)replan_heap_calls;
    printf(",\n\"heap_allocations_during_replans\": null");
#endif
    printf("}\n");

    free(times);
    free(xs_first);
    tk_planner_destroy(p);
    return 0;
}
