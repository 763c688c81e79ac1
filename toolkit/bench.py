"""``toolkit bench``: the paper's headline problem by the C backend, the NumPy backend and Ipopt.

Fetch, T = 5 s, dt = 1 ms, N = 5000, unconstrained (fetch_reach) and with the shoulder pan held to
+-0.1 rad (fetch_joint_limited). Reported: the median solve time of repeated solves (the solver's own
timer: the initial path, the coarse start, the iLQR) and the median wall time of the same
``toolkit.solve`` calls (with the code generation and the compiled library's lookup; the first
call, which builds or loads it, reported apart), iterations, cost, and the ratios against the C
backend measured in the same run; Ipopt's NLP construction and solve apart, its speedup both on the
solve alone and on the wall time with set-up on both sides; the C backend also without the
coarse start (the solver alone on the fine grid); the scaling of the C backend in N (500 to 20000
for the same 5 s motion, dt = T / N; fitted exponent of t ~ N^p), with and without the coarse
start; the per-iteration time breakdown. With the `bench` extra (crocoddyl): Crocoddyl's FDDP on the
unconstrained problem's LQ subproblem, and at the torque level Crocoddyl's FDDP / BoxFDDP against the
C backend on panda_torque (T = 1 s, N = 100, 200, 500, 1000: dt = 10 ms ... 1 ms; ``--torque`` runs only
this). Run single-threaded: OMP_NUM_THREADS=1.
"""

from __future__ import annotations

import os
import platform
import statistics
import time

import numpy as np

from .problem.registry import load_problem
from .solve import solve


def _timed_solve(problem, **kw):
    """(result, wall time of the ``toolkit.solve`` call in s)."""
    t0 = time.perf_counter()
    result = solve(problem, **kw)
    return result, time.perf_counter() - t0


def _median_solve(problem, repeats: int, **kw):
    """(first result, median solve_time, all results, median wall time) of ``repeats`` solves."""
    runs, walls = zip(*(_timed_solve(problem, **kw) for _ in range(repeats)))
    return runs[0], statistics.median(r.solve_time for r in runs), runs, statistics.median(walls)


def _c_entry(res, t, runs, wall) -> dict:
    entry = _entry(res, t, len(runs))
    entry["wall_time_s"] = wall
    entry["lq_solves"] = int(sum(h["inner_solves"] for h in res.history))
    entry["breakdown_per_iteration_s"] = {k[5:-2]: v / max(1, res.iterations)
                                          for k, v in res.info.items() if k.startswith("time_")}
    if "coarse_factor" in res.info:
        entry["coarse"] = {"factor": res.info["coarse_factor"], "dt": res.info["coarse_dt"], "N": res.info["coarse_N"],
                           "status": res.info["coarse_status"], "iterations": res.info["coarse_iterations"],
                           "lq_solves": int(sum(h["inner_solves"] for h in res.info["coarse_history"])),
                           "time_s": statistics.median(r.info["coarse_time_s"] for r in runs)}
    return entry


def headline(repeats: int = 5, python: bool = True, ipopt: bool = True, dt: float = 0.001, log=print) -> list[dict]:
    """Per problem: the C backend as plan() runs it (with the coarse start) and without the coarse
    start (``c_direct``: the paper's pipeline, Adapt path then the iLQR on the fine grid), the NumPy
    backend (with the coarse start) and Ipopt on the same problem (``ipopt_over_c``: the solves alone;
    ``ipopt_wall_over_c``: the wall times of the calls, Ipopt's NLP construction and the C backend's
    code generation and library lookup included)."""
    rows = []
    for name in ("fetch_reach", "fetch_joint_limited"):
        problem = load_problem(name, dt=dt)
        # the first call builds (or loads from the cache) both grids' libraries: timed, outside the medians
        _, first_wall = _timed_solve(problem, backend="c")
        res_c, t_c, runs_c, wall_c = _median_solve(problem, repeats, backend="c")
        res_d, t_d, runs_d, wall_d = _median_solve(problem, repeats, backend="c", coarse_dt=None)
        row = {"problem": name, "N": problem.N, "dt": dt, "c": _c_entry(res_c, t_c, runs_c, wall_c),
               "c_direct": _c_entry(res_d, t_d, runs_d, wall_d), "direct_over_c": t_d / t_c}
        row["c"]["first_wall_time_s"] = first_wall
        if python:
            res_p, t_p, _, _ = _median_solve(problem, 1, backend="python")
            row["python"] = _entry(res_p, t_p, 1)
            row["python_over_c"] = t_p / t_c
        if ipopt:
            ip, ip_wall = _timed_solve(res_c.problem, method="ipopt", warm_start=res_c.reference)
            row["ipopt"] = _entry(ip, ip.solve_time, 1)
            row["ipopt"]["build_time_s"] = ip.info["build_time_s"]  # the NLP's construction
            row["ipopt"]["wall_time_s"] = ip_wall
            row["ipopt_over_c"] = ip.solve_time / t_c
            row["ipopt_wall_over_c"] = ip_wall / wall_c
            row["cost_gap_c_vs_ipopt"] = (res_c.cost - ip.cost) / abs(ip.cost)
            row["cost_gap_c_direct_vs_ipopt"] = (res_d.cost - ip.cost) / abs(ip.cost)
        rows.append(row)
        log(_row_text(row))
    return rows


def scaling(Ns=(500, 1000, 2000, 5000, 10000, 20000), repeats: int = 3, T: float = 5.0, log=print) -> dict:
    """C backend time against N for the same motion (T = 5 s, dt = T / N), with the coarse start (as
    plan() runs it; its coarse grid stays at 10 ms, 500 stages) and without it (the solver alone);
    exponent p of t ~ N^p."""
    out = {}
    for name in ("fetch_reach", "fetch_joint_limited"):
        for label, kw in (("", {}), ("_direct", {"coarse_dt": None})):
            pts = []
            for N in Ns:
                problem = load_problem(name, dt=T / N, T=T)
                solve(problem, backend="c", **kw)
                res, t, _, _ = _median_solve(problem, repeats, backend="c", **kw)
                per_iteration = t / max(1, res.iterations)
                pts.append({"N": N, "time_s": t, "iterations": res.iterations, "time_per_iteration_s": per_iteration,
                            "coarse_iterations": res.info.get("coarse_iterations", 0),
                            "lq_solves": int(sum(h["inner_solves"] for h in res.history)), "status": res.status})
                log(f"  {name + label:<27} N={N:<6} {t * 1e3:8.1f} ms  {res.iterations:2d} it "
                    f"(+{pts[-1]['coarse_iterations']:2d} coarse)  {pts[-1]['lq_solves']:3d} LQ solves  {res.status}")
            logN = np.log([p["N"] for p in pts])
            fit = {"points": pts, "exponent_total": float(np.polyfit(logN, np.log([p["time_s"] for p in pts]), 1)[0]),
                   "exponent_per_iteration": float(np.polyfit(logN, np.log([p["time_per_iteration_s"] for p in pts]), 1)[0])}
            out[name + label] = fit
            log(f"  {name + label}: t ~ N^{fit['exponent_total']:.2f} (per iteration N^{fit['exponent_per_iteration']:.2f})")
    return out


def crocoddyl_anchor(repeats: int = 5, dt: float = 0.001, log=print) -> dict | None:
    """Crocoddyl's FDDP (C++ LQR action models) on the unconstrained headline problem's LQ subproblem.

    The stage models are the Gauss-Newton quadratic of fetch_reach about the Adapt path (A = I,
    B = dt I); FDDP solves that LQ problem, which is what one unconstrained iteration of our solver
    solves. Compared with the time of one iteration of the C backend on the same problem.
    """
    try:
        import crocoddyl
    except ImportError:
        log("  crocoddyl not installed (pip install -e '.[bench]'): anchor skipped")
        return None
    from .planner.linearize import Linearizer
    from .planner.methods import initial_path

    problem = load_problem("fetch_reach", dt=dt)
    xs_ref, us_ref = initial_path(problem, "optimal-adapt")
    solved = problem.with_reference(xs_ref, us_ref)
    model = Linearizer(solved)(xs_ref, us_ref)
    nq, N = solved.nq, solved.N
    running = []
    A, B, cross, f = np.eye(nq), dt * np.eye(nq), np.zeros((nq, nq)), np.zeros(nq)
    for i in range(N):
        running.append(crocoddyl.ActionModelLQR(A, B, model.Q[i], model.R[i], cross, f, model.q[i], model.r[i]))
    terminal = crocoddyl.ActionModelLQR(A, B, model.Q_terminal, np.eye(nq), cross, f, model.q_terminal, np.zeros(nq))
    shooting = crocoddyl.ShootingProblem(np.zeros(nq), running, terminal)
    times = []
    for _ in range(repeats):
        fddp = crocoddyl.SolverFDDP(shooting)
        fddp.setCallbacks([])
        t0 = time.perf_counter()
        fddp.solve([np.zeros(nq)] * (N + 1), [np.zeros(nq)] * N, 10)
        times.append(time.perf_counter() - t0)
    t = statistics.median(times)
    log(f"  crocoddyl FDDP on the LQ subproblem (N = {N}): {t * 1e3:.1f} ms, {fddp.iter} iterations, "
        f"cost {fddp.cost:.6g}")
    return {"time_s": t, "iterations": int(fddp.iter), "cost": float(fddp.cost), "version": crocoddyl.__version__
            if hasattr(crocoddyl, "__version__") else "unknown"}


def torque(repeats: int = 5, Ns=(100, 200, 500, 1000), log=print) -> list[dict] | None:
    """panda_torque: Crocoddyl's FDDP / BoxFDDP against our C backend on the same problem
    (toolkit.bench_crocoddyl.compare); None where crocoddyl is not installed (the bench extra)."""
    try:
        from . import bench_crocoddyl
    except ImportError:
        log("  crocoddyl not installed (pip install -e '.[bench]' in a separate venv: it pins pin 4.0.0): "
            "torque-level comparison skipped")
        return None
    return bench_crocoddyl.compare(Ns=Ns, repeats=repeats, log=log)


def run(repeats: int = 5, python: bool = True, ipopt: bool = True, scale: bool = True, log=print,
        torque_only: bool = False) -> dict:
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    if torque_only:
        log(f"torque level: panda_torque, Crocoddyl against the C backend, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}")
        return {"machine": platform.processor() or platform.machine(), "date": time.strftime("%Y-%m-%d"),
                "omp_num_threads": os.environ.get("OMP_NUM_THREADS"), "torque": torque(repeats, log=log)}
    log(f"headline problem, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, median of {repeats} C solves")
    out = {"machine": platform.processor() or platform.machine(), "date": time.strftime("%Y-%m-%d"),
           "omp_num_threads": os.environ.get("OMP_NUM_THREADS"), "headline": headline(repeats, python, ipopt, log=log)}
    if scale:
        log("scaling of the C backend in N (T = 5 s, dt = T / N)")
        out["scaling"] = scaling(log=log)
    log("best-in-class DDP anchor")
    out["crocoddyl"] = crocoddyl_anchor(log=log)
    if out["crocoddyl"]:
        reach = out["headline"][0]["c_direct"]
        out["crocoddyl"]["c_time_per_iteration_s"] = reach["time_s"] / max(1, reach["iterations"])
        out["crocoddyl"]["c_time_s"] = out["headline"][0]["c"]["time_s"]
    log("torque level: panda_torque, Crocoddyl against the C backend")
    out["torque"] = torque(repeats, log=log)
    return out


def _entry(res, t, repeats) -> dict:
    return {"time_s": t, "repeats": repeats, "status": res.status, "iterations": res.iterations, "cost": res.cost,
            "max_violation": res.max_violation, "ee_error": res.ee_error}


def _row_text(row) -> str:
    def c_text(label, c):
        text = (f"{label} {c['time_s'] * 1e3:7.1f} ms, wall {c['wall_time_s'] * 1e3:.1f} ms ({c['iterations']} it, "
                f"{c['lq_solves']} LQ solves, cost {c['cost']:.10g})")
        if "coarse" in c:
            k = c["coarse"]
            text += (f" after a coarse solve of {k['time_s'] * 1e3:.1f} ms (dt {k['dt'] * 1e3:g} ms, N {k['N']}, "
                     f"{k['iterations']} it, {k['lq_solves']} LQ solves)")
        if "first_wall_time_s" in c:
            text += f"; first call {c['first_wall_time_s']:.2f} s (the libraries built or loaded)"
        b = c["breakdown_per_iteration_s"]
        return text + "\n      per iteration: " + ", ".join(f"{k} {v * 1e3:.2f} ms" for k, v in b.items())

    parts = [f"{row['problem']:<20} N={row['N']}", c_text("C           ", row["c"]),
             c_text("C, no coarse", row["c_direct"]) + f"  (x{row['direct_over_c']:.2f})"]
    if "python" in row:
        parts.append(f"NumPy {row['python']['time_s']:7.2f} s (x{row['python_over_c']:.0f})")
    if "ipopt" in row:
        ip = row["ipopt"]
        parts.append(f"Ipopt {ip['time_s']:6.2f} s + NLP construction {ip['build_time_s']:.1f} s, wall "
                     f"{ip['wall_time_s']:.1f} s ({ip['iterations']} it; x{row['ipopt_over_c']:.0f} on the solve "
                     f"alone, x{row['ipopt_wall_over_c']:.0f} on the wall time with set-up; gap "
                     f"{row['cost_gap_c_vs_ipopt']:.1e}, no coarse {row['cost_gap_c_direct_vs_ipopt']:.1e})")
    return "\n    ".join(parts)
