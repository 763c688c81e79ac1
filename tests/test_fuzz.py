"""A fixed subset of the fuzz harness (validation/fuzz.py): seeded random problems nobody tuned.

Each case is solved by the planner (C backend) and by Ipopt on the very problem the planner solved,
from the same initial path. The planner must converge to Ipopt's cost (1e-4 relative, the harness's
GAP_TOL) or to a point Ipopt cannot improve (a local minimum, POLISH_TOL), without NaN, with no
violated row; on one case the NumPy reference must agree with C (1e-9 relative cost). The
"dynamics" family's cases take DYNAMICS_GAP_TOL (1 + |J|) instead of GAP_TOL.
"""

import json
import operator

import numpy as np
import pytest

from toolkit.result import STATIONARY  # converged, goal reached or not (toolkit.outcome): what these cases measure
from validation import fuzz

SEED = 0
CASES = (1, 7, 9, 11, 15)  # panda (2 spheres), fetch (2 windows), xarm7 (free), tiago (3 windows), panda (3 + 2)


@pytest.mark.parametrize("index", CASES)
def test_fuzz_case_matches_ipopt(index):
    r = fuzz.run_case(SEED, index, numpy_every=0)
    assert "planner" in r, r.get("planner_error") or r.get("refused")
    p, i = r["planner"], r["ipopt"]
    assert not p["nan"]
    assert i["status"] in STATIONARY
    assert p["status"] in STATIONARY, (p, r["case"])
    assert p["max_violation"] <= 1e-4
    assert r["cost_gap"] <= fuzz.GAP_TOL or r["stationary"], r["cost_gap"]
    assert r["stationary"], r["polish_drop"]  # Ipopt from the planner's solution does not improve it


# cases the previous release did not converge, each mended by one mechanism (docs/method.md,
# "Globalisation"): 5, a row 7e-6 m inside a sphere that the elastic QP paid to restore (rows inside
# their tolerance enter at their boundary); 155, a duality bound of 1e-5 over 5000 rows (nu = w -
# lambda held exactly, the interior point to a mean gap of 1e-11); 3, an elastic step no descent
# direction at mu = 0.04 (solved again at mu0); 156, full steps realising 3 % of the model's
# decrease to max_iterations (such a step raises mu)
MENDED = (5, 155, 3, 156)
MENDED_C_VS_NUMPY = (5, 155)  # ... and on these the NumPy reference repeats the C run


@pytest.mark.parametrize("index", MENDED)
def test_fuzz_case_mended(index):
    r = fuzz.run_case(SEED, index, numpy_every=1 if index in MENDED_C_VS_NUMPY else 0)
    p = r["planner"]
    assert r["ipopt"]["status"] in STATIONARY
    assert p["status"] in STATIONARY and not p["restarted"], p
    assert p["max_violation"] <= fuzz.FEASIBLE_TOL
    assert r["stationary"], r["polish_drop"]
    assert r["cost_gap"] <= fuzz.GAP_TOL or index == 156  # 156: another local minimum, 2.2x Ipopt's cost
    if index in MENDED_C_VS_NUMPY:
        assert r["planner"]["status"] == r["numpy"]["status"] in STATIONARY
        assert r["c_vs_numpy"]["cost_rel"] <= fuzz.AGREE_TOL and r["c_vs_numpy"]["same_iterations"]


def test_fuzz_tail_counted_by_the_stop_test():
    """Seed 1, case 80 (talos, one sphere): steps sliding along the sphere's arc, their merit changes
    contracting at r ~ 0.75, had stopped the planner 1.9e-5 above Ipopt's cost (a step's change at tol
    with ten times tol left). The stop tests now count the tail, change / (1 - r); C = NumPy on it."""
    r = fuzz.run_case(1, 80, numpy_every=1)
    p = r["planner"]
    assert p["status"] == r["numpy"]["status"] in STATIONARY and not p["restarted"], p
    assert r["cost_gap"] <= fuzz.POLISH_TOL, r["cost_gap"]
    assert r["stationary"], r["polish_drop"]
    assert r["c_vs_numpy"]["cost_rel"] <= fuzz.AGREE_TOL and r["c_vs_numpy"]["same_iterations"]


def test_tail_rate():
    from toolkit.planner.ilqr import TAIL_RATE, tail_rate

    assert tail_rate((None, None)) == tail_rate((None, 1.0)) == tail_rate((0.0, 1.0)) == 0.0
    assert tail_rate((4.0, 1.0)) == 0.25
    assert tail_rate((1.0, 3.0)) == TAIL_RATE  # a growing change: the largest rate the tests allow


def test_fuzz_c_matches_numpy():
    r = fuzz.run_case(SEED, 7, numpy_every=1, polish=False)
    assert r["planner"]["status"] == r["numpy"]["status"] in STATIONARY
    assert r["c_vs_numpy"]["cost_rel"] <= fuzz.AGREE_TOL
    assert r["c_vs_numpy"]["same_iterations"]


def test_cases_replay_alone():
    a, b = fuzz.make_case(SEED, 5), fuzz.make_case(SEED, 5)
    assert a.describe() == b.describe()
    assert fuzz.make_case(SEED, 5).describe() != fuzz.make_case(SEED + 1, 5).describe()
    c = fuzz.make_case(SEED, 5)
    robot = fuzz._robot(c.robot)
    for name, (lo, hi) in c.windows.items():  # windows contain the start
        j = robot.joint_names.index(name)
        assert lo <= c.q0[j] <= hi
    assert np.all(np.isfinite(c.goal))


def test_penalty_steering_raises_w_where_the_cost_pulls_rows_in():
    """ur5, three windows: at w = 1e3 the steps went deeper into a window (1.5e-2 -> 6.1e-2 rad) while
    the merit fell; the steering rule raises w until the step restores the elastic rows."""
    import toolkit

    problem = fuzz.make_case(SEED, 48).problem()
    c = toolkit.solve(problem)
    assert c.stationary and c.max_violation <= 1e-6
    assert max(h["penalty"] for h in c.history) >= 1e4
    r = fuzz.run_case(SEED, 48, numpy_every=1, polish=False)
    assert r["ipopt"]["status"] in STATIONARY and r["cost_gap"] <= fuzz.GAP_TOL
    assert r["c_vs_numpy"]["cost_rel"] <= fuzz.AGREE_TOL and r["c_vs_numpy"]["same_iterations"]
    # from w_h = 0 (allowed: [0, inf)) the rule starts at W_STEER_MIN: tenfold alone stayed at 0, forever
    c0, p0 = (toolkit.solve(problem, backend=b, w_h=0.0) for b in ("c", "python"))
    assert max(h["penalty"] for h in c0.history) >= 1.0
    assert (c0.status, c0.iterations) == (p0.status, p0.iterations)
    assert abs(c0.cost - p0.cost) <= fuzz.AGREE_TOL * abs(p0.cost)


def test_penalty_steering_stops_where_the_held_rows_fix_the_step():
    """ur5, a capsule, a sphere and an end-effector speed limit that the Adapt path breaks by 3.1
    (m^2/s^2): the held speed rows fix the step, and raising w changed only the merit's scale (246 LQ
    solves took w to 1.7e8 with the same step, the solve failed after 2 iterations and the restart
    from the LQR path ended 4.4x above Ipopt). A tenfold w is kept only where it makes the elastic
    rows less deep (STEER_GAIN): from the Adapt path it converges at Ipopt's cost, C = NumPy."""
    import toolkit

    problem = fuzz.make_statement_case(SEED, 62).problem()
    c = toolkit.solve(problem)
    assert c.stationary and "restart" not in c.info
    assert max(h["penalty"] for h in c.history) < 1e5
    r = fuzz.run_case(SEED, 62, numpy_every=1, polish=False, family="statement")
    assert r["ipopt"]["status"] in STATIONARY and r["cost_gap"] <= fuzz.GAP_TOL
    assert r["c_vs_numpy"]["cost_rel"] <= fuzz.AGREE_TOL and r["c_vs_numpy"]["same_iterations"]


def test_restart_from_the_other_initial_path_after_a_local_infeasibility():
    """panda, two spheres, three windows: from the Adapt path the iteration ends with the elbow 9.5 cm
    inside a sphere, a stationary point of the violation; restarted from the LQR path, on the same
    problem (the Adapt path stays the reference), it converges at Ipopt's cost, C = NumPy."""
    import toolkit

    problem = fuzz.make_case(SEED, 134).problem()
    c = toolkit.solve(problem)
    first = c.info["restart"]
    assert first["first_status"] == "line_search_failed" and first["first_max_violation"] > 1e-2
    assert c.stationary and c.max_violation <= 1e-4
    assert np.allclose(c.problem.x_ref, c.reference[0])  # the problem solved is the Adapt path's
    r = fuzz.run_case(SEED, 134, numpy_every=1, polish=False)
    assert r["planner"]["restarted"] and r["numpy"]["restarted"]
    assert r["ipopt"]["status"] in STATIONARY and r["cost_gap"] <= fuzz.GAP_TOL
    assert r["c_vs_numpy"]["same_status"] and r["c_vs_numpy"]["cost_rel"] <= fuzz.AGREE_TOL


# the "statement" family (problems stated with terms and the four shapes): a box, a capsule and a
# pose goal (xarm7), a plane with a reference term (ur5, with a box), capsules with a via-point
# (tiago), a pose goal held above a height (talos), the end effector's speed held by a mixed
# constraint (panda, two obstacles), and case 81 (tiago, a via-point, a height and a speed limit): it
# had "converged" 3.7e-5 above Ipopt where the step's whole first-order decrease was that of moving
# its held rows to their boundary (the flat test now takes such a step); case 40 (kinova, a
# via-point and a floor) 3.3x above Ipopt until the initial path passed its via-point. Case 2 (xarm7,
# a box and a pose goal) was one of them until the speed limits were drawn: its limit of 0.21 m/s, a
# tenth of the initial path's speed, ends it at max_iterations (docs/method.md, "Mixed constraints").
# Three speed-limit cases that did not converge until the model took the rows' curvature and the line
# search their second-order correction: 38 (talos, a sphere and a capsule, line_search_failed), 100
# (xarm7, a via-point and a pose goal, line_search_failed 2e-3 above Ipopt) and 102 (tiago, a sphere,
# a plane, a via-point and a pose goal: max_iterations 4.4x above Ipopt)
STATEMENT = (72, 13, 29, 32, 40, 45, 81, 38, 100, 102)
# ... and on these the NumPy reference repeats the C run: 32, two capsules and a via-point; 100, a
# speed limit whose steps take second-order corrections of the elastic QP's and of the projected
# steps, on a model with the rows' curvature
STATEMENT_C_VS_NUMPY = (32, 100)


@pytest.mark.parametrize("index", STATEMENT)
def test_statement_case_matches_ipopt(index):
    r = fuzz.run_case(SEED, index, numpy_every=1 if index in STATEMENT_C_VS_NUMPY else 0, family="statement")
    assert "planner" in r, r.get("planner_error") or r.get("refused")
    p = r["planner"]
    assert r["ipopt"]["status"] in STATIONARY
    assert p["status"] in STATIONARY and not p["nan"], (p, r["case"])
    assert p["max_violation"] <= fuzz.FEASIBLE_TOL
    assert r["cost_gap"] <= fuzz.GAP_TOL, r["cost_gap"]
    assert r["stationary"], r["polish_drop"]
    if index in STATEMENT_C_VS_NUMPY:
        assert r["planner"]["status"] == r["numpy"]["status"] in STATIONARY
        assert r["c_vs_numpy"]["cost_rel"] <= fuzz.AGREE_TOL and r["c_vs_numpy"]["same_iterations"]


def test_statement_cases_replay_alone():
    a, b = fuzz.make_statement_case(SEED, 13), fuzz.make_statement_case(SEED, 13)
    assert a.describe() == b.describe()
    assert {o["kind"] for o in a.obstacles} == {"box", "plane"}


def test_fuzz_runs_on_the_engine_streams_every_case_and_resumes(tmp_path):
    out = tmp_path / "fuzz.json"
    common = ["--seed", "0", "--numpy-every", "0", "--no-polish", "--workers", "1", "--out", str(out)]
    assert fuzz.main(["--cases", "1", *common]) == 0
    lines = [json.loads(line) for line in out.with_suffix(".jsonl").read_text().splitlines()]
    assert [(line["record"]["case"]["index"], line["invocation"]) for line in lines] == [(0, 0)]
    assert fuzz.main(["--cases", "2", *common]) == 0  # only case 1 runs
    lines = [json.loads(line) for line in out.with_suffix(".jsonl").read_text().splitlines()]
    assert [(line["record"]["case"]["index"], line["invocation"]) for line in lines] == [(0, 0), (1, 1)]
    result = json.loads(out.read_text())
    assert [r["case"]["index"] for r in result["cases"]] == [0, 1]
    assert [r["planner"]["status"] for r in result["cases"]] == ["converged"] * 2
    run = json.loads(out.with_suffix(".run.json").read_text())
    assert [(i["found_on_disk"], i["ran"]) for i in run["invocations"]] == [(0, 1), (1, 1)]
    with pytest.raises(SystemExit):  # another setting (polish) in the same files is refused
        fuzz.main(["--cases", "2", "--numpy-every", "0", "--workers", "1", "--out", str(out)])


def test_a_fuzz_case_that_raises_is_a_harness_error_retried_once(tmp_path, monkeypatch):
    out = tmp_path / "fuzz.json"
    # the harness's code goes to the worker by value: a family that raises there (seed / index: 0 / 0)
    monkeypatch.setitem(fuzz.FAMILIES, "reach", operator.truediv)
    for attempts in (1, 2, 2):  # the third run does not retry a case that failed twice
        assert fuzz.main(["--cases", "1", "--workers", "1", "--out", str(out)]) == 0
        [record] = json.loads(out.read_text())["cases"]
        assert record["harness_error"] == "ZeroDivisionError: division by zero"
        assert "in run_case" in record["traceback"] and record["attempts"] == attempts
        assert json.loads(out.read_text())["summary"]["errors"] == [0]


# the "dynamics" family (second-order reaches): 22, panda at the torque level with the model's limits,
# two windows that bind and the end effector held above a height (NumPy backend: no C build of the
# ABA kernels in the test's time); 67, tiago at the acceleration level with the model's limits, two
# windows, from a moving start (C, and C = NumPy). The same optimum is DYNAMICS_GAP_TOL (1 + |J|).
@pytest.mark.parametrize("index, backend", ((22, "python"), (67, "c")))
def test_dynamics_case_matches_ipopt(index, backend):
    r = fuzz.run_case(SEED, index, numpy_every=1, family="dynamics", backend=backend, crocoddyl=False)
    assert "planner" in r, r.get("planner_error") or r.get("refused")
    p, c = r["planner"], r["case"]
    assert (c["level"], c["limits"]) == {22: ("torque", "model"), 67: ("acceleration", "model")}[index]
    assert r["ipopt"]["status"] == "converged"
    assert p["status"] == "converged" and not p["nan"], (p, c)
    assert p["max_violation"] <= fuzz.FEASIBLE_TOL
    assert fuzz.same_optimum(r), fuzz._scaled_gap(p["cost"], r["ipopt"]["cost"])
    assert r["stationary"], r["polish_drop"]
    if backend == "c":
        assert r["numpy"]["status"] == "converged" and r["c_vs_numpy"]["same_iterations"]
        assert r["c_vs_numpy"]["cost_rel"] <= fuzz.AGREE_TOL


def test_dynamics_cases_replay_alone_within_their_ranges():
    seen = set()
    for index in range(40):
        a = fuzz.make_dynamics_case(SEED, index)
        assert a.describe() == fuzz.make_dynamics_case(SEED, index).describe()
        assert 0.3 - 1e-9 <= a.N * a.dt <= 2.0 + 1e-9 and 1e-3 - 1e-12 <= a.dt <= 2e-2 + 1e-12 and a.N <= fuzz.N_MAX
        robot = fuzz._robot(a.robot)
        for name, (lo, hi) in a.windows.items():  # the extra windows contain the start
            assert lo < a.q0[robot.joint_names.index(name)] < hi
        seen.add((a.level, a.limits, bool(np.any(a.v0))))
    assert {("torque", "model", True), ("torque", "none", False), ("acceleration", "model", True)} <= seen


def test_dynamics_case_against_crocoddyl():
    """Where crocoddyl imports (the bench venv): case 44 (xarm7, torque level, no limits) is the same
    problem in FDDP (each cost of the other's trajectory equal to 1e-12) and ends at the same optimum."""
    pytest.importorskip("crocoddyl")
    r = fuzz.run_case(SEED, 44, numpy_every=0, family="dynamics", backend="python")
    f = r["crocoddyl"]
    assert f["solver"] == "FDDP" and f["converged"] and r["csqp"] == {"refused": "no bounds"}
    assert abs(f["its_cost_of_ours"]) <= 1e-12 and abs(f["our_cost_of_its"]) <= 1e-12 and f["rollout_gap"] <= 1e-9
    assert abs(f["gap"]) <= fuzz.DYNAMICS_GAP_TOL or (f["ours_stationary"] and r["planner"]["cost"] <= f["cost"])
