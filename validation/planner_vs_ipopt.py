"""The planner against Ipopt on the three bundled problems (``toolkit validate`` on each).

    OMP_NUM_THREADS=1 python validation/planner_vs_ipopt.py [--dt 0.01] [--backend python] [--mode pin]

Prints one table row per problem and writes validation/results/planner_vs_ipopt_<dt>_<backend>.json.
"""

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from toolkit.problem.registry import load_problem  # noqa: E402
from toolkit.validate import validate  # noqa: E402

PROBLEMS = ("fetch_reach", "fetch_joint_limited", "panda_obstacle")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--backend", default=None)
    parser.add_argument("--mode", default="pin", choices=("pin", "field"))
    parser.add_argument("--problems", nargs="*", default=PROBLEMS)
    args = parser.parse_args()
    rows = []
    print(f"{'problem':<22}{'status':<11}{'it':>4}{'J planner':>12}{'J ipopt':>12}{'gap':>10}{'max dx':>9}"
          f"{'viol':>9}{'ee (m)':>9}{'t plan':>8}{'t ipopt':>8}{'it ip':>6}")
    for name in args.problems:
        problem = load_problem(name, dt=args.dt)
        options = {"constraint_mode": args.mode}
        compared = validate(problem, method="optimal-adapt", backend=args.backend, **options)
        report = {"problem": name, **compared.to_json()}
        rows.append(report)
        p, i = report["planner"], report["ipopt"]
        print(f"{name:<22}{p['status']:<11}{p['iterations']:>4}{p['cost']:>12.6g}{i['cost']:>12.6g}"
              f"{report['cost_gap']:>10.1e}{report['max_state_diff']:>9.1e}{p['max_violation']:>9.1e}"
              f"{p['ee_error']:>9.1e}{p['solve_time_s']:>8.2f}{i['solve_time_s']:>8.2f}{i['iterations']:>6}", flush=True)
    backend = args.backend or "default"
    out = Path(__file__).parent / "results" / f"planner_vs_ipopt_{args.dt:g}_{backend}_{args.mode}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"dt": args.dt, "backend": backend, "mode": args.mode, "rows": rows}, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
