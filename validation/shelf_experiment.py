"""The paper's two experiments in the shelf scene (docs/results.md §4b), with their acceptance checks.

    OMP_NUM_THREADS=1 python validation/shelf_experiment.py [--goals 30] [--seed 0] [--workers 2] [--out DIR]

Runs ``toolkit reproduce --scene shelf`` (resumable: the same command goes on from DIR/trials.jsonl),
prints the table and checks, on the executed trajectories:

- Optimal-Adapt, unconstrained: no link sphere enters an obstacle (COLLISION_TOLERANCE, 0.1 mm);
- every Optimal-Adapt plan that reports ``converged``, in both experiments: no collision, every window
  kept (WINDOW_TOLERANCE, 0.01 rad);
- RRT and EST give different rows, or else the script says why from their planning statistics;
- coal's judgement of the same executions (toolkit.collision, every 1 ms sample; the trials' ``judge_*``
  fields) is printed beside the link spheres' count: the bundled Fetch has no collision geometry, so
  coal judges its link spheres (a cross-check of the count, not a check of the real arm), and
  converged Optimal-Adapt plans must be clear by it too.

Writes DIR (default validation/results/shelf_<goals>_<seed>/) and exits 1 if a check fails.
18-33 minutes for 30 goals (1068 s, 1323 s and, with the drive limits of 17d0702, 1369 s measured on 2 workers; 1979 s on one worker beside other jobs, on 6fdb03d).
"""

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from toolkit.reproduce import reproduce  # noqa: E402
from toolkit.reproduce.experiments import COLLISION_TOLERANCE, WINDOW_TOLERANCE  # noqa: E402
from toolkit.result import STATIONARY  # noqa: E402


def checks(result: dict) -> list[tuple[str, bool, str]]:
    trials = result["trials"]
    oa = [t for t in trials if t["method"] == "optimal-adapt"]
    free = [t for t in oa if t["experiment"] == "unconstrained"]
    converged = [t for t in oa if t["status"] in STATIONARY]  # goal_not_reached plans too: stationary, kept clear
    out = [("Optimal-Adapt unconstrained: no executed collision", not any(t["collided"] for t in free),
            f"closest {min(t['min_clearance'] for t in free):.4f} m over {len(free)} trials"),
           ("converged Optimal-Adapt plans: no collision, windows kept",
            all(not t["collided"] and t["window_violation"] <= WINDOW_TOLERANCE for t in converged),
            f"{len(converged)} plans, closest {min(t['min_clearance'] for t in converged):.4f} m, "
            f"largest window violation {max(t['window_violation'] for t in converged):.4f} rad")]
    judged = [t for t in converged if t.get("judge_min_distance") is not None]
    if judged:
        geometry = ", ".join(sorted({t["judge_geometry"] for t in judged}))
        out.append((f"converged Optimal-Adapt plans: no executed collision judged by coal ({geometry})",
                    not any(t["judge_pairs_in_collision"] for t in judged),
                    f"{len(judged)} executions, closest {min(t['judge_min_distance'] for t in judged):.4f} m; "
                    f"all methods: {sum(bool(t.get('judge_pairs_in_collision')) for t in trials)} executions in "
                    f"collision by coal, {sum(t['collided'] for t in trials)} by the link spheres' count"))
    rrt, est = result["summary"]["unconstrained"]["rrt"], result["summary"]["unconstrained"]["est"]
    differ = any(abs(rrt[k] - est[k]) > 1e-9 for k in ("rmse_m", "completion_pct", "mean_total_time_s"))
    out.append(("RRT and EST rows differ", differ,
                f"exact solutions RRT {rrt['sampling_solved_pct']:.0f} %, EST {est['sampling_solved_pct']:.0f} %; "
                f"planning {rrt['min_planning_time_s']:.3f}-{rrt['max_planning_time_s']:.1f} s and "
                f"{est['min_planning_time_s']:.3f}-{est['max_planning_time_s']:.1f} s"))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--goals", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    out = Path(args.out or Path(__file__).parent / "results" / f"shelf_{args.goals}_{args.seed}")
    result = reproduce(goals=args.goals, seed=args.seed, out=out, workers=args.workers, scene="shelf")
    print((out / "results.md").read_text())
    ok = True
    for name, passed, detail in checks(result):
        ok &= passed
        print(f"{'PASS' if passed else 'FAIL'}  {name}: {detail} (collision tolerance {COLLISION_TOLERANCE} m)")
    (out / "checks.json").write_text(json.dumps([{"check": n, "passed": p, "detail": d}
                                                 for n, p, d in checks(result)], indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
