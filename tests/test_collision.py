"""coal as the judge (toolkit.collision): against hand computations, Pinocchio's own distances on the
URDF's meshes, brute force over every stage, the pair filtering, and the check-collisions command."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import coal
import numpy as np
import pinocchio as pin
import pytest

from toolkit import Box, Robot, Sphere
from toolkit.cli import main
from toolkit.collision import CollisionJudge, judge
from toolkit.robot.catalog import CATALOG, example_robot_data_dir


@pytest.fixture(scope="module")
def panda():
    return Robot.load("panda")


def _random_q(robot, rng):
    return robot.home + 0.4 * rng.standard_normal(robot.nq)


def _pair(report, a, b):
    return next(p for p in report.pairs if (p.a, p.b) == (a, b))


def test_a_finger_box_and_a_sphere_match_the_hand_computation(panda):
    """The Panda's left finger is a box in its URDF: its distance to a sphere 2 cm off its +x face is 2 cm,
    and 5 mm inside it -5 mm, with the box placed by the toolkit's own kinematics (not Pinocchio's)."""
    rng = np.random.default_rng(3)
    q = _random_q(panda, rng)
    p, R = (np.array(v) for v in panda.fk("panda_leftfinger")(q))
    half, offset = np.array([0.011, 0.0075, 0.01]), np.array([0.0, 0.0185, 0.011])  # panda.urdf, leftfinger box 0
    centre = p.ravel() + R @ offset
    for gap in (0.02, -0.005):
        ball = Sphere(centre + R @ np.array([half[0] + gap + 0.01, 0.0, 0.0]), 0.01)
        report = judge(panda, [ball], q[None])
        assert report.geometry == "urdf"
        assert _pair(report, "panda_leftfinger_0", "obstacle 0 (sphere)").distance == pytest.approx(gap, abs=1e-9)


def test_distances_equal_pinocchio_on_the_urdf_meshes(panda):
    """Every (part, sphere) distance of parts apart equals pin.computeDistances on the full model's
    collision geometry as the URDF reads (meshes as BVHs), at seeded configurations, the obstacle placed
    near the hand; where pin's says the surfaces meet, the judge's is as deep or deeper (the hulls')."""
    rng = np.random.default_rng(0)
    share = example_robot_data_dir().parent.parent
    full, met = panda.full_model, 0
    for _ in range(5):
        q = _random_q(panda, rng)
        ee = np.array(panda.fk()(q)[0]).ravel()
        ball = Sphere(ee + rng.uniform(-0.08, 0.08, 3), 0.05)
        geometry = pin.buildGeomFromUrdf(full, str(panda.urdf), pin.COLLISION, package_dirs=[str(share)])
        k = geometry.addGeometryObject(pin.GeometryObject("ball", 0, 0, pin.SE3(np.eye(3), ball.center),
                                                          coal.Sphere(ball.radius)))
        for i in range(k):
            geometry.addCollisionPair(pin.CollisionPair(i, k))
        data, geometry_data = full.createData(), pin.GeometryData(geometry)
        q_full = pin.neutral(full)
        q_full[:7] = q
        pin.computeDistances(full, data, geometry, geometry_data, q_full)
        expected = {geometry.geometryObjects[cp.first].name: r.min_distance
                    for cp, r in zip(geometry.collisionPairs, geometry_data.distanceResults)}
        report = judge(panda, [ball], q[None])
        got = {p.a: p.distance for p in report.pairs if p.kind == "obstacle"}
        assert got.keys() == expected.keys()
        for name, d in expected.items():
            if d > 0:
                assert got[name] == pytest.approx(d, abs=1e-9), name
            else:
                assert got[name] <= d + 1e-12, name
                met += 1
        assert report.min_distance < 0.05  # the ball is near the hand: some pair is close
    assert met  # the seeds put the ball into some part


def test_the_trajectory_minimum_is_that_of_every_stage_judged(panda):
    """The meshes are measured only where their hulls come close: the minimum per pair equals the minimum
    of every stage's distances measured in full, and so do the stages."""
    rng = np.random.default_rng(1)
    q1 = _random_q(panda, rng)
    qs = panda.home + np.linspace(0.0, 1.0, 41)[:, None] * (q1 - panda.home)
    ee = np.array(panda.fk()(qs[20])[0]).ravel()
    judge_ = CollisionJudge(panda, [Box(center=ee, size=[0.1, 0.1, 0.1]), Sphere([0.5, 0.3, 0.3], 0.05)])
    report = judge_.judge(qs)
    table = np.array([judge_.distances(q) for q in qs])
    for p, (a, b, kind) in enumerate(judge_.pair_names):
        found = _pair(report, a, b)
        assert found.distance == pytest.approx(table[:, p].min(), abs=1e-6), (a, b)
        assert table[found.stage, p] == pytest.approx(found.distance, abs=1e-6)


def test_a_trajectory_through_a_box_collides_and_one_beside_it_does_not(panda):
    rng = np.random.default_rng(2)
    q1 = _random_q(panda, rng)
    qs = panda.home + np.linspace(0.0, 1.0, 51)[:, None] * (q1 - panda.home)
    ee = np.array(panda.fk()(qs[25])[0]).ravel()
    through = judge(panda, [Box(center=ee, size=[0.08, 0.08, 0.08])], qs)
    assert through.collided and through.closest.kind == "obstacle" and through.min_distance < -0.03
    assert abs(through.closest.stage - 25) <= 10
    beside = judge(panda, [Box(center=[-0.8, 0.8, 0.4], size=[0.1, 0.1, 0.1])], qs)
    assert not beside.collided and beside.min_of("obstacle") > 0.5
    assert beside.to_json()["pairs_in_collision"] == []


def _srdf_disabled(robot) -> set[frozenset]:
    root = ET.parse(example_robot_data_dir() / CATALOG[robot.name].srdf).getroot()
    return {frozenset((d.get("link1"), d.get("link2"))) for d in root.iter("disable_collisions")}


def test_self_pairs_leave_out_adjacent_links_srdf_pairs_and_rigid_parts(panda):
    """The Panda's self pairs, counted independently: parts on different links, minus the links a joint
    joins, minus panda.srdf's disabled pairs, minus the parts on link 7's rigid group (link 7, the hand
    fixed to it, the locked fingers)."""
    j = CollisionJudge(panda)
    links = [f"panda_link{k}" for k in range(8)]
    adjacent = {frozenset(p) for p in zip(links, links[1:])} | {frozenset(("panda_hand", f)) for f in
                                                                ("panda_leftfinger", "panda_rightfinger")}
    rigid = {"panda_link7", "panda_hand", "panda_leftfinger", "panda_rightfinger"}
    disabled = _srdf_disabled(panda)
    assert frozenset(("panda_link0", "panda_link2")) in disabled  # the SRDF does disable pairs here
    expected = set()
    for a in range(len(j.parts)):
        for b in range(a + 1, len(j.parts)):
            la, lb = j.links[a], j.links[b]
            link_pair = frozenset((la, lb))
            if la != lb and link_pair not in adjacent | disabled and not {la, lb} <= rigid:
                expected.add((a, b))
    assert set(j.self_pairs) == expected and expected
    assert ("panda_link3_0", "panda_link5_0", "self") not in j.pair_names  # "Never" in the SRDF
    assert ("panda_link1_0", "panda_link5_0", "self") in j.pair_names      # not adjacent, not disabled
    assert ("panda_link4_0", "panda_link5_0", "self") not in j.pair_names  # adjacent


def test_without_an_srdf_the_pairs_in_contact_at_home_are_left_out():
    """TIAGo has no SRDF in example-robot-data: its pairs that meet at home (the arm's first link seated
    in the torso column) are left out, named in the note, and no other pair touches at home."""
    tiago = Robot.load("tiago")
    j = CollisionJudge(tiago)
    assert j.srdf is None and ("torso_fixed_column_link_0", "arm_1_link_0") in j.home_contacts
    assert "torso_fixed_column_link_0 / arm_1_link_0" in j.note
    assert j.judge(tiago.home[None]).min_of("self") > 0
    assert CollisionJudge(Robot.load("panda")).home_contacts == []  # an SRDF says which pairs are disabled


def test_a_folded_arm_is_a_self_collision():
    """UR5 with its elbow folded shut (3.14 rad) drives the forearm into the shoulder: two meshes, whose
    coal distance is 0 once they meet, so the depth is their hulls' (negative), and the pair collides;
    at home no self pair does."""
    ur5 = Robot.load("ur5")
    home = judge(ur5, [], ur5.home[None])
    assert home.geometry == "urdf" and not home.collided and home.min_of("self") > 0
    folded = ur5.home.copy()
    folded[2] = 3.14
    report = judge(ur5, [], folded[None])
    assert report.collided and all(p.kind == "self" for p in report.in_collision)
    pair = _pair(report, "shoulder_link_0", "forearm_link_0")
    assert pair.distance < -0.01


def test_fetch_without_collision_geometry_is_judged_on_its_link_spheres():
    from toolkit.problem.geometry import default_link_spheres

    fetch = Robot.load("fetch")
    spheres = default_link_spheres(fetch)
    s = spheres[-1]
    p, R = (np.array(v) for v in fetch.fk(s.frame)(fetch.home))
    centre = p.ravel() + R @ s.offset
    ball = Sphere(centre + np.array([0.0, 0.0, 0.15]), 0.03)
    report = judge(fetch, [ball], fetch.home[None])
    assert report.geometry == "spheres" and "no collision geometry" in report.note
    assert report.min_of("self") is None
    last = next(p for p in report.pairs if p.a == f"link sphere {len(spheres) - 1} on {s.frame}")
    assert last.distance == pytest.approx(0.15 - s.radius - 0.03, abs=1e-12)
    free = judge(fetch, [], np.repeat(fetch.home[None], 4, axis=0))  # the free scene: nothing to judge
    assert free.pairs == [] and free.min_distance is None and not free.collided
    assert free.to_json()["closest"] is None


def test_bad_input_names_the_field(panda):
    with pytest.raises(ValueError, match="qs must be a"):
        judge(panda, [], np.zeros((3, 6)))
    with pytest.raises(ValueError, match="stride"):
        judge(panda, [], panda.home[None], stride=0)
    with pytest.raises(ValueError, match="NaN"):
        judge(panda, [], np.full((2, 7), np.nan))
    with pytest.raises(ValueError, match="srdf: no such file"):
        CollisionJudge(panda, srdf="missing.srdf")
    with pytest.raises(ValueError, match="unknown obstacle kind"):
        judge(panda, [{"kind": "cone"}], panda.home[None])


def _solve_folder(folder, problem_file, xs):
    folder.mkdir()
    t = 0.1 * np.arange(len(xs))
    np.savez(folder / "trajectory.npz", t=t, xs=xs, us=np.zeros((len(xs) - 1, xs.shape[1])), ee=np.zeros((len(xs), 3)),
             goal=np.full(3, np.nan), joint_names=np.array(Robot.load("panda").joint_names))
    (folder / "result.json").write_text(json.dumps({"problem": str(problem_file), "method": "optimal-adapt"}))


def test_check_collisions_on_a_solve_folder(tmp_path, panda, capsys):
    """A solve folder (written by hand: the plan at home, 3 stages) in a problem file with a box around the
    hand: exit 1, the closest pair printed, the JSON written; the box moved away: exit 0."""
    ee = np.array(panda.fk()(panda.home)[0]).ravel()
    xs = np.repeat(panda.home[None], 3, axis=0)
    for name, centre, code in (("inside", ee, 1), ("away", ee + [0.0, 0.0, 0.6], 0)):
        problem_file = tmp_path / f"{name}.py"
        problem_file.write_text("from toolkit import Box, Problem, Robot\n\n"
                                "def make_problem(**overrides):\n"
                                f"    return Problem(Robot.load('panda'), T=0.2, dt=0.1, allow_infeasible_start=True,"
                                f" obstacles=[Box(center={list(map(float, centre))}, size=[0.05, 0.05, 0.05])])\n")
        folder = tmp_path / name
        _solve_folder(folder, problem_file, xs)
        assert main(["check-collisions", str(folder)]) == code
        printed = capsys.readouterr().out
        verdict = json.loads((folder / "collisions.json").read_text())
        expected = judge(panda, [Box(center=centre, size=[0.05, 0.05, 0.05])], xs)
        assert verdict["min_distance_m"] == pytest.approx(expected.min_distance, abs=1e-12)
        assert verdict["closest"]["a"] == expected.closest.a and verdict["closest"]["motion"] == "plan"
        assert expected.closest.a in printed and ("collision in" in printed) == (code == 1)
    assert main(["check-collisions", str(tmp_path / "away"), "--stride", "0"]) == 2
    assert "--stride" in capsys.readouterr().err
    assert main(["check-collisions", str(tmp_path)]) == 2
    assert "holds neither" in capsys.readouterr().err


def test_check_collisions_on_a_reproduce_folder_agrees_with_the_sphere_count(tmp_path, capsys):
    """A reproduce folder's kept trajectory (written by hand: the Fetch moving from home, in the shelf
    scene): the executed motion and its plan are judged on the link spheres (the bundled Fetch has no
    collision geometry), and coal's minimum equals the experiments' own count (obstacle_clearance)."""
    from toolkit import scene as scenes
    from toolkit.reproduce.experiments import obstacle_clearance
    from toolkit.reproduce.run import _save_trajectory, trajectory_path

    fetch = Robot.load("fetch")
    q = fetch.home + np.linspace(0.0, 1.0, 30)[:, None] * np.array([0.6, 0.4, 0.0, -0.8, 0.0, 0.3, 0.0])
    goal = np.array(scenes.EXAMPLE_GOAL)
    _save_trajectory(trajectory_path(tmp_path, "unconstrained", "adapt", 0), {
        "t": 0.01 * np.arange(len(q)), "q": q, "ee": np.zeros((len(q), 3)), "q_plan": q[::2], "q_goal": q[-1],
        "planning_time": 0.1, "window": None, "joint_names": fetch.joint_names, "goal": goal, "dt": 0.02,
        "scene": "shelf", "restricted_joint": None})
    assert main(["check-collisions", str(tmp_path), "--json"]) in (0, 1)
    verdict = json.loads(capsys.readouterr().out)
    assert [(e["trajectory"], e["motion"], e["geometry"]) for e in verdict["trajectories"]] == [
        ("unconstrained_adapt_goal0", "executed", "spheres"), ("unconstrained_adapt_goal0", "plan", "spheres")]
    problem = scenes.make_problem(goal, 0.02, "shelf")
    assert verdict["trajectories"][0]["min_distance_m"] == pytest.approx(obstacle_clearance(problem, q), abs=1e-8)
    assert verdict["trajectories"][0]["closest_time_s"] == pytest.approx(0.01 * verdict["trajectories"][0]["closest"]["stage"])
    assert json.loads((tmp_path / "collisions.json").read_text()) == verdict
