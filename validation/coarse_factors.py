"""The coarse start against its grid factor (docs/method.md, "The coarse start").

    OMP_NUM_THREADS=1 python validation/coarse_factors.py [--dt 0.001] [--repeats 3]

For each problem at dt (default 1 ms, N = 5000), plan() with the C backend without the coarse start
and with coarse grids of f = 5, 10, 20, 50 stages: iterations, LQ solves, the coarse and fine solve
times (medians), the cost against the solve without the coarse start. Prints a table and writes
validation/results/coarse_factors_<dt>.json.
"""

import argparse
import json
import statistics
from pathlib import Path

from toolkit.methods import plan
from toolkit.problem.registry import load_problem

CASES = [("fetch_joint_limited", {}), ("fetch_joint_limited", {"constraint_mode": "field"}),
         ("fetch_reach", {}), ("panda_obstacle", {})]
FACTORS = (5, 10, 20, 50)


def _runs(problem, repeats, **options):
    plan(problem, **options)  # build / load both grids' libraries outside the timing
    return [plan(problem, **options) for _ in range(repeats)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dt", type=float, default=0.001)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    rows = []
    print(f"{'problem':<34}{'f':>4}{'coarse it':>10}{'fine it':>8}{'fine LQ':>8}{'coarse ms':>10}{'fine ms':>9}"
          f"{'rel. cost':>11}  status")
    for name, options in CASES:
        problem = load_problem(name, dt=args.dt)
        label = name + (f" ({options['constraint_mode']})" if options else "")
        direct = _runs(problem, args.repeats, coarse_dt=None, **options)
        reference = direct[0].cost
        for f in (1,) + FACTORS:
            runs = direct if f == 1 else _runs(problem, args.repeats, coarse_dt=f * problem.dt, **options)
            r = runs[0]
            row = {"problem": name, "options": options, "factor": f, "status": r.status,
                   "iterations": r.iterations, "lq_solves": sum(h["inner_solves"] for h in r.history),
                   "coarse_iterations": r.info.get("coarse_iterations", 0),
                   "coarse_time_s": statistics.median(x.info.get("coarse_time_s", 0.0) for x in runs),
                   "fine_time_s": statistics.median(x.info["time_c_total_s"] for x in runs),
                   "cost_vs_direct": (r.cost - reference) / abs(reference)}
            rows.append(row)
            print(f"{label:<34}{f:>4}{row['coarse_iterations']:>10}{row['iterations']:>8}{row['lq_solves']:>8}"
                  f"{1e3 * row['coarse_time_s']:>10.1f}{1e3 * row['fine_time_s']:>9.1f}{row['cost_vs_direct']:>11.1e}"
                  f"  {r.status}", flush=True)
    out = Path(__file__).parent / "results" / f"coarse_factors_{args.dt:g}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"dt": args.dt, "repeats": args.repeats, "rows": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
