"""Ipopt on the paper's headline size: Fetch, T = 5 s, dt = 1 ms, N = 5000.

Solves fetch_reach and fetch_joint_limited by direct transcription (problem as stated: reference
path constant at q0), single-threaded, and prints build time, solve time, iterations, cost, violation
and end-effector error. Writes validation/results/ipopt_headline.json.

    OMP_NUM_THREADS=1 python validation/ipopt_headline.py [--dt 0.001] [--repeat 1]
"""

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from toolkit.problem.registry import load_problem  # noqa: E402
from toolkit.reference import solve_ipopt  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dt", type=float, default=0.001)
    parser.add_argument("--repeat", type=int, default=1, help="solves per problem (median reported)")
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "ipopt_headline.json"))
    args = parser.parse_args()
    rows = []
    for name in ("fetch_reach", "fetch_joint_limited"):
        problem = load_problem(name, dt=args.dt)
        runs = [solve_ipopt(problem) for _ in range(args.repeat)]
        res = runs[0]
        rows.append({"problem": name, "N": problem.N, "dt": problem.dt, "status": res.status,
                     "iterations": res.iterations, "build_time_s": res.info["build_time_s"],
                     "solve_time_s": statistics.median(r.solve_time for r in runs), "cost": res.cost,
                     "max_violation": res.max_violation, "ee_error_m": res.ee_error,
                     "n_variables": res.info["n_variables"], "n_constraints": res.info["n_constraints"]})
        r = rows[-1]
        print(f"{name:<22} N={r['N']:<6} {r['status']:<10} it={r['iterations']:<4} build {r['build_time_s']:6.1f} s  "
              f"solve {r['solve_time_s']:6.2f} s  cost {r['cost']:.6g}  viol {r['max_violation']:.1e}  "
              f"ee {r['ee_error_m']:.1e} m", flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"machine": platform.processor() or platform.machine(), "date": time.strftime("%Y-%m-%d"),
                               "omp_num_threads": os.environ.get("OMP_NUM_THREADS"), "rows": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
