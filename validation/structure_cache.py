"""No wait for numbers (issue 28, item 2): the first solve of a problem against its second, as a user
times them (wall time of ``toolkit.solve()``), each scenario in a process of its own.

    OMP_NUM_THREADS=1 python validation/structure_cache.py [--cache DIR] [--repeats 3]

Scenarios, in order, on one cache (a fresh temporary one unless ``--cache``):

1. ``base``: the torque-level Panda reach (panda_torque's terms, a window on joint 1, the model's
   velocity rows and efforts), structurally new on an empty cache: everything is compiled.
2. ``numbers``: the same statement with other weights, goal, window bounds, velocity limits and
   horizon: found in the cache by its structure key (0 builds, no code generation).
3. ``custom``: a new torque-level statement on the same robot (a custom term of its own): its
   kernels and the core are compiled, the dynamics' object is reused.
4. ``kinematic_numbers``: Fetch with an obstacle, a constraint with its own parameter, a profiled
   term, built, then a variant in all its numbers in a new process (obstacle, parameter, bound,
   weights, profile, window, goal, horizon).

Each process counts the code generations and compiled units (toolkit.codegen.generate.generate,
objects.compile_units) and the compilers' CPU time (a build's wall time depends on the load of the
shared cores; with two idle ones it is about the largest unit's CPU time). Prints a table and writes validation/results/structure_cache.json.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

OUT = Path(__file__).parent / "results" / "structure_cache.json"


def torque_problem(T=1.0, goal=None, window=(-1.0, 1.0), w=(1.0, 0.1, 0.1, 1e3), vmax_scale=1.0, custom=False):
    import casadi as ca
    import numpy as np

    from toolkit import Problem, Robot, terms

    robot = Robot.load("panda")
    goal = np.array(robot.fk()(robot.home)[0]).ravel() + [0.1, 0.1, -0.1] if goal is None else goal
    pb = Problem(robot, T=T, dt=0.01, dynamics="torque", joint_limits={"panda_joint1": window},
                 velocity_limits=robot.velocity_limit * vmax_scale)
    pb.add_cost(terms.ee_position(goal), weight=w[0])
    pb.add_cost(terms.state(pb.x0), weight=w[1])
    pb.add_cost(terms.control(), weight=w[2])
    pb.add_cost(terms.ee_position(goal), weight=w[3], stage="terminal")
    if custom:  # the gripper's approach axis kept down (panda_custom's own term)
        fk = robot.fk()
        pb.add_cost(lambda x: fk(x[:robot.nq])[1][:, 2] - ca.DM([0, 0, -1]), weight=0.1, name="gripper_down")
    return pb


def kinematic_problem(T=2.0, goal=(0.7, 0.1, 0.9), obstacle=((0.75, 0.05, 0.55), 0.1), height=0.3, w=(1e4, 1e-1),
                      ramp=2.0, window=(-0.1, 0.1)):
    from toolkit import Problem, Robot, terms
    from toolkit.problem.shapes import Sphere

    robot = Robot.load("fetch")
    elbow = robot.fk("elbow_flex_link")
    pb = Problem(robot, T=T, dt=0.01, joint_limits={"shoulder_pan_joint": window})
    pb.add_cost(terms.ee_position(goal), weight=w[0], stage="terminal")
    pb.add_cost(terms.control(), weight=w[1])
    pb.add_cost(terms.posture(), weight=1e-2, stage="terminal")
    pb.add_cost(terms.reference(), weight=1.0, profile=lambda s: ramp * (1 - s))
    pb.add_obstacle(Sphere(*obstacle))
    pb.add_constraint(lambda x, height: elbow(x)[0][2] - height, lower=0.0, name="elbow", params={"height": height})
    return pb


SCENARIOS = {
    "base": lambda: torque_problem(),
    "numbers": lambda: torque_problem(T=0.8, goal=[0.42, 0.08, 0.42], window=(-0.8, 0.9), w=(1.5, 0.08, 0.12, 8e2),
                                      vmax_scale=0.9),
    "custom": lambda: torque_problem(custom=True),
    "kinematic_base": lambda: kinematic_problem(),
    "kinematic_numbers": lambda: kinematic_problem(T=2.5, goal=(0.72, 0.12, 0.88), obstacle=((0.7, 0.0, 0.5), 0.12),
                                                   height=0.25, w=(3e3, 0.2), ramp=0.5, window=(-0.2, 0.05)),
}


def child(name: str) -> dict:
    """One scenario in this process: the problem stated, solved twice, timed and counted."""
    import toolkit
    from toolkit.codegen import generate, objects

    counts = {"generations": 0, "compiled_units": []}
    real_generate, real_compile = generate.generate, objects.compile_units

    def counting_generate(*args, **kwargs):
        counts["generations"] += 1
        return real_generate(*args, **kwargs)

    def counting_compile(*args, **kwargs):
        compiled = real_compile(*args, **kwargs)
        counts["compiled_units"] += compiled.compiled
        return compiled

    generate.generate, objects.compile_units = counting_generate, counting_compile
    problem = SCENARIOS[name]()
    walls, results = [], []
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    for _ in range(2):
        t0 = time.perf_counter()
        results.append(toolkit.solve(problem))
        walls.append(time.perf_counter() - t0)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # the compilers' CPU time: what the build costs whatever the load (its wall time is shared)
    compile_cpu = after.ru_utime + after.ru_stime - children.ru_utime - children.ru_stime
    first, second = results
    return {"scenario": name, "first_s": walls[0], "second_s": walls[1], "first_minus_second_s": walls[0] - walls[1],
            "generations": counts["generations"], "compiled_units": counts["compiled_units"],
            "builds": int(not first.info["cached"]) + int(not second.info["cached"]),
            "compile_time_s": first.info["compile_time_s"], "compile_cpu_s": compile_cpu,
            "generate_time_s_first": first.info["generate_time_s"],
            "generate_time_s_second": second.info["generate_time_s"],
            "workspace_reused_second": second.info["workspace_reused"], "status": first.status,
            "cost": first.cost, "same_result": bool(first.cost == second.cost), "N": problem.N}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cache", help="the cache folder (default: a fresh temporary one)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.child)))
        return
    cache = Path(args.cache) if args.cache else Path(tempfile.mkdtemp(prefix="tk_structure_cache_"))
    env = dict(os.environ, TOOLKIT_CACHE=str(cache), OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
    rows = []
    for name in ("base", "numbers", "custom", "kinematic_base", "kinematic_numbers"):
        proc = subprocess.run([sys.executable, __file__, "--child", name], env=env, capture_output=True, text=True)
        if proc.returncode != 0:
            raise SystemExit(f"scenario {name} failed:\n{proc.stderr}")
        sys.stderr.write(proc.stderr)
        rows.append(json.loads(proc.stdout.splitlines()[-1]))
    print(f"cache {cache}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    header = f"{'scenario':<18} {'N':>5} {'builds':>6} {'gen':>4} {'compiled units':<40} {'compile s':>9} " \
             f"{'cpu s':>6} {'1st s':>7} {'2nd s':>7} {'1st-2nd s':>9}"
    print(header)
    for r in rows:
        print(f"{r['scenario']:<18} {r['N']:>5} {r['builds']:>6} {r['generations']:>4} "
              f"{', '.join(r['compiled_units']) or '-':<40} {r['compile_time_s']:>9.2f} {r['compile_cpu_s']:>6.2f} "
              f"{r['first_s']:>7.3f} "
              f"{r['second_s']:>7.3f} {r['first_minus_second_s']:>9.3f}")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"cores": os.cpu_count(), "load": os.getloadavg(), "scenarios": rows}, indent=1) + "\n")
    print(f"written {OUT}")


if __name__ == "__main__":
    main()
