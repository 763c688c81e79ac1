"""The problem definition: its functions, its numeric helpers, and clear errors on bad input."""

import math

import numpy as np
import pytest

from toolkit import Problem, Robot, Sphere
from toolkit.problem.registry import load_problem, parse_overrides

GOAL = [0.81, -0.05, 0.80]


@pytest.fixture(scope="module")
def fetch():
    return Robot.load("fetch")


def make(fetch, **kw):
    options = dict(goal=GOAL, T=1.0, dt=0.01)
    options.update(kw)
    return Problem(fetch, **options)


def test_cost_is_the_design_cost_written_out(fetch):
    pb = make(fetch, joint_limits={"shoulder_pan_joint": (-0.1, 0.1)})
    rng = np.random.default_rng(3)
    xs = pb.q0 + 0.05 * rng.standard_normal((pb.N + 1, pb.nq))
    us = 0.1 * rng.standard_normal((pb.N, pb.nq))
    w, dt, T = pb.weights, pb.dt, pb.T
    fk = fetch.fk()
    expected = 0.0
    for i in range(pb.N):
        t = i * dt
        w_x = w.w_x0 * (1 - t / T) + w.w_xmin
        w_p = w.w_p0 * (t / T) ** 4
        e_p = np.array(fk(xs[i])[0]).ravel() - pb.goal
        expected += dt * 0.5 * (w_x * np.sum((xs[i] - pb.x_ref[i]) ** 2) + w_p * e_p @ e_p
                                + w.w_du * np.sum((us[i] - pb.u_ref[i]) ** 2) + w.w_u * us[i] @ us[i])
    e_N = np.array(fk(xs[-1])[0]).ravel() - pb.goal
    expected += 0.5 * (w.w_T * e_N @ e_N + w.w_q * np.sum((xs[-1] - pb.q_goal) ** 2))
    assert pb.cost(xs, us) == pytest.approx(expected, rel=1e-12)


def test_residual_form_matches_cost(fetch):
    pb = make(fetch)
    x, u = pb.q0 + 0.1, np.full(pb.nq, 0.2)
    sw = pb.stage_weights()[10]
    r = np.array(pb.stage_residual(x, u, pb.x_ref[10], pb.u_ref[10], sw, pb.param_data)).ravel()
    assert float(pb.stage_cost(x, u, pb.x_ref[10], pb.u_ref[10], sw, pb.param_data)) == pytest.approx(0.5 * r @ r, rel=1e-14)
    rN = np.array(pb.terminal_residual(x, pb.param_data, pb.q_goal)).ravel()
    assert float(pb.terminal_cost(x, pb.param_data, pb.q_goal)) == pytest.approx(0.5 * rN @ rN, rel=1e-14)
    np.testing.assert_allclose(np.array(pb.dynamics(x, u)).ravel(), x + pb.dt * u, atol=1e-15)


def test_clearance_rows_and_jacobian(fetch):
    obstacle = Sphere(center=[0.7, -0.3, 0.3], radius=0.1)
    pb = make(fetch, joint_limits={"shoulder_pan_joint": (-0.1, 0.1)}, obstacles=[obstacle])
    n_joint_rows = 2 * 4  # pan, lift, elbow, wrist flex have finite limits; the three rolls none
    assert pb.constraint_kinds.count("joint") == n_joint_rows
    assert pb.constraint_kinds.count("obstacle") == len(pb.link_spheres) > 10
    assert pb.nc == len(pb.constraint_names)
    rng = np.random.default_rng(4)
    q = pb.q0 + 0.1 * rng.standard_normal(pb.nq)
    rho = pb.clearances(q)
    k = pb.constraint_names.index("shoulder_pan_joint<=upper")
    assert rho[k] == pytest.approx(0.1 - q[0], abs=1e-15)
    a = pb.constraint_kinds.index("obstacle")
    s = pb.link_spheres[0]
    pf, R = fetch.fk(s.frame)(q)
    centre = np.array(pf).ravel() + np.array(R) @ s.offset
    assert rho[a] == pytest.approx(np.linalg.norm(centre - obstacle.center) - s.radius - obstacle.radius, abs=1e-14)
    D = np.array(pb.clearance_jacobian(q, pb.lower, pb.upper, pb.obstacle_data, pb.param_data))
    h = 1e-6
    fd = np.column_stack([(pb.clearances(q + h * e) - pb.clearances(q - h * e)) / (2 * h) for e in np.eye(pb.nq)])
    assert np.max(np.abs(D - fd)) < 1e-7


def test_joint_goal_and_reference_defaults(fetch):
    pb = make(fetch)
    assert pb.N == 100
    assert np.linalg.norm(np.array(fetch.fk()(pb.q_goal)[0]).ravel() - pb.goal) < 1e-6
    np.testing.assert_array_equal(pb.x_ref, np.tile(pb.q0, (101, 1)))
    np.testing.assert_array_equal(pb.u_ref, np.zeros((100, 7)))
    other = pb.with_reference(pb.x_ref + 0.1, pb.u_ref)
    assert np.all(other.x_ref == pb.x_ref + 0.1) and np.all(pb.x_ref == np.tile(pb.q0, (101, 1)))


@pytest.mark.parametrize("kw, message", [
    (dict(goal=[3.0, 0.0, 1.0]), "out of reach"),
    (dict(goal=[0.8, math.nan, 0.8]), "goal has non-finite entries (1), the first at index 1: nan"),
    (dict(goal=[0.8, 0.0]), "goal must have shape (3,)"),
    (dict(dt=0.0), "dt must be a positive number"),
    (dict(dt=-0.01), "dt must be a positive number"),
    (dict(T=1.0, dt=0.3), "T = 1.0 s is not a multiple of dt = 0.3 s"),
    (dict(T=math.nan), "T must be a positive number"),
    (dict(q0=[0, 0, 0, 3.0, 0, 0, 0]), "q0 is outside the joint limits: elbow_flex_joint = 3"),
    (dict(q0=[0, 0, math.nan, 0, 0, 0, 0]), "q0 has non-finite entries (1), the first at index 2: nan"),
    (dict(joint_limits={"shoulder": (-0.1, 0.1)}), "unknown joint 'shoulder' in joint_limits"),
    (dict(joint_limits={"shoulder_pan_joint": (0.1, -0.1)}), "is inverted or empty"),
    (dict(joint_limits={"shoulder_pan_joint": (0.1, 0.1)}), "is inverted or empty"),
    (dict(joint_limits={"shoulder_pan_joint": (2.0, 3.0)}), "does not intersect the model's limits"),
    (dict(joint_limits={"shoulder_pan_joint": (math.nan, 0.1)}), "contains NaN"),
    (dict(joint_limits={"shoulder_pan_joint": (0.05, 0.1)}), "q0 is outside a joint window: constraint shoulder_pan_joint>=lower is violated by 0.05 rad"),
    (dict(obstacles=[Sphere(center=[0.40, 0.53, 0.71], radius=0.05)]), "q0 is inside an obstacle: constraint sphere"),
    (dict(w_T=-1.0), "weight w_T must be non-negative and finite"),
])
def test_bad_input_names_the_field(fetch, kw, message):
    with pytest.raises(ValueError) as err:
        make(fetch, **kw)
    assert message in str(err.value)


def test_bad_obstacle_and_unknown_keyword(fetch):
    with pytest.raises(ValueError, match="Sphere radius must be positive and finite, got 0"):
        Sphere(center=[0, 0, 0], radius=0)
    with pytest.raises(ValueError, match="Sphere center has non-finite entries"):
        Sphere(center=[0, math.inf, 0], radius=0.1)
    with pytest.raises(TypeError, match="unknown keyword.*w_goal"):
        make(fetch, w_goal=1.0)


def test_bad_reference_path_names_the_entry(fetch):
    pb = make(fetch)
    x_ref = pb.x_ref.copy()
    x_ref[5, 2] = math.nan
    with pytest.raises(ValueError, match=r"x_ref has non-finite entries \(1\), the first at index \(5, 2\): nan"):
        pb.with_reference(x_ref, pb.u_ref)
    with pytest.raises(ValueError, match=r"u_ref must have shape \(100, 7\), got shape \(99, 7\)"):
        pb.with_reference(pb.x_ref, pb.u_ref[1:])


def test_infeasible_start_can_be_allowed(fetch):
    pb = make(fetch, joint_limits={"shoulder_pan_joint": (0.05, 0.1)}, allow_infeasible_start=True)
    assert pb.clearances(pb.q0)[0] == pytest.approx(-0.05)


def test_problem_files_and_overrides():
    pb = load_problem("fetch_joint_limited", dt=0.01)
    assert (pb.N, pb.dt) == (500, 0.01)
    assert (pb.lower[0], pb.upper[0]) == (-0.1, 0.1)
    assert load_problem("panda_obstacle").obstacles
    assert parse_overrides(["dt=0.01", "joint_limits={\"a\": [0, 1]}", "name=x"]) == {
        "dt": 0.01, "joint_limits": {"a": [0, 1]}, "name": "x"}
    with pytest.raises(ValueError, match="unknown problem 'nope'"):
        load_problem("nope")
    with pytest.raises(FileNotFoundError, match="problem file not found"):
        load_problem("/no/such.py")


def test_joint_goal_inside_windows_and_reported():
    import warnings

    from toolkit import Problem, Robot

    fetch = Robot.load("fetch")
    pb = Problem(fetch, goal=[0.81, -0.05, 0.80], T=0.5, dt=0.025, joint_limits={"shoulder_pan_joint": (-0.1, 0.1)})
    assert pb.joint_goal_info["source"] == "ik" and pb.joint_goal_info["reached"]
    assert np.all(pb.q_goal >= pb.lower) and np.all(pb.q_goal <= pb.upper)
    tight = {"shoulder_pan_joint": (-0.01, 0.01), "shoulder_lift_joint": (-0.61, -0.59),
             "elbow_flex_joint": (1.55, 1.65), "upperarm_roll_joint": (1.15, 1.25)}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pb = Problem(fetch, goal=[0.81, -0.05, 0.80], T=2.0, dt=0.025, joint_limits=tight)
    assert any("cannot be reached within the joint windows" in str(w.message) for w in caught)
    info = pb.joint_goal_info
    assert not info["reached"] and 0.1 < info["error_m"] < 0.2
    assert "shoulder_pan_joint>=-0.01 (window)" in info["binding"]
    assert np.all(pb.q_goal >= pb.lower - 1e-12) and np.all(pb.q_goal <= pb.upper + 1e-12)
    with pytest.raises(ValueError, match="out of reach"):
        Problem(fetch, goal=[3.0, 0.0, 1.0], T=0.5, dt=0.025)


def test_joint_goal_within_the_travel_of_the_horizon():
    """No path turns joint j farther than vmax_j T in the horizon: neither does the joint goal."""
    import warnings

    from toolkit import Problem, Robot

    fetch = Robot.load("fetch")
    goal = [0.2, 0.7, 0.8]  # to the robot's left: the shoulder pan turns 0.39 rad
    far = Problem(fetch, goal=goal, T=0.1, dt=0.01, velocity_limits=False)
    assert far.joint_goal_info["reached"]
    travel = fetch.velocity_limit * 0.1
    assert np.any(np.abs(far.q_goal - far.q0) > travel)  # the unlimited goal lies out of travel
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pb = Problem(fetch, goal=goal, T=0.1, dt=0.01)
    assert any("travel of the horizon" in str(w.message) for w in caught)
    info = pb.joint_goal_info
    assert not info["reached"] and info["error_m"] > 0.05
    assert np.all(np.abs(pb.q_goal - pb.q0) <= travel + 1e-12)
    assert any(b.endswith("(travel in the horizon at the velocity limit)") for b in info["binding"])
    assert Problem(fetch, goal=goal, T=3.0, dt=0.01).joint_goal_info["reached"]


def test_velocity_limits_per_joint_are_kept_by_the_initial_paths():
    """Problem(velocity_limits=per-joint values): the plans' limits, and the Adapt path's model
    velocity clipped at them where they are below the model's (with the model's limits the Adapt
    path is the law's own, unclipped)."""
    from toolkit import Problem, Robot
    from toolkit.planner.adapt import adapt_path
    from toolkit.planner.methods import initial_path

    fetch = Robot.load("fetch")
    goal = [0.81, -0.05, 0.80]
    limits = fetch.velocity_limit.copy()
    limits[0] = 0.3
    slow = Problem(fetch, goal=goal, T=2.0, dt=0.01, velocity_limits=limits)
    np.testing.assert_array_equal(slow.velocity_limit, limits)
    xs, us = initial_path(slow, "optimal-adapt")
    assert np.max(np.abs(us[:, 0])) == pytest.approx(0.3)  # the law drives the pan faster: clipped
    np.testing.assert_allclose(xs[1:], xs[:-1] + 0.01 * us, atol=1e-12)
    assert np.all(np.abs(initial_path(slow, "optimal-lqr")[1]) <= limits + 1e-12)
    free = Problem(fetch, goal=goal, T=2.0, dt=0.01)
    path = adapt_path(fetch, free.q0, free.q_goal, T=2.0, dt=0.01)
    assert np.max(np.abs(path.us[:, 0])) > 0.3
    np.testing.assert_array_equal(initial_path(free, "adapt")[1], path.us)
    for bad, match in ((np.zeros(7), "positive.*shoulder_pan_joint"), (np.ones(3), "shape"), ("fast", "True, False")):
        with pytest.raises(ValueError, match=match):
            Problem(fetch, goal=goal, T=2.0, dt=0.01, velocity_limits=bad)


def test_initial_path_passes_the_via_points():
    """A via-point's configuration (IK of its position from the straight joint path at its time,
    inside the windows and the travel) ends the first leg of the initial path; the second leg is the
    method's path from there to the joint goal."""
    from toolkit import Problem, Robot, terms
    from toolkit.planner.adapt import adapt_path
    from toolkit.planner.lqr import lqr_path
    from toolkit.planner.methods import initial_path

    fetch = Robot.load("fetch")
    pb = Problem(fetch, goal=[0.81, -0.05, 0.80], T=1.0, dt=0.02)
    via = [0.6, 0.3, 0.9]
    pb.add_cost(terms.via_point(via, t=0.4), weight=1e2)
    [(k, q_k)] = pb.waypoints()
    assert k == 20
    p_k = np.array(fetch.fk()(q_k)[0]).ravel()
    assert np.linalg.norm(p_k - via) < 1e-6
    assert np.all(np.abs(q_k - pb.q0) <= pb.velocity_limit * k * pb.dt + 1e-12)
    xs, us = initial_path(pb, "optimal-adapt")
    first = adapt_path(fetch, pb.q0, q_k, T=k * pb.dt, dt=pb.dt)
    second = adapt_path(fetch, first.xs[-1], pb.q_goal, T=(pb.N - k) * pb.dt, dt=pb.dt)
    assert np.array_equal(xs, np.vstack([first.xs, second.xs[1:]])) and np.array_equal(us, np.vstack([first.us, second.us]))
    xs, us = initial_path(pb, "optimal-lqr")
    a = lqr_path(pb.q0, q_k, k, pb.dt, u_max=pb.velocity_limit)
    assert np.array_equal(xs[:k + 1], a[0]) and np.array_equal(us[:k], a[1])
    assert np.allclose(xs[1:], xs[:-1] + pb.dt * us, atol=1e-12)  # x+ = x + dt u along both legs
    assert pb.with_params(via=[0.6, 0.2, 0.9]).waypoints()[0][1] is not q_k  # solved again for a new via


def test_a_via_point_out_of_reach_is_refused_and_one_out_of_time_warned():
    import warnings

    from toolkit import Problem, Robot, terms

    panda = Robot.load("panda")
    p = np.array(panda.fk()(panda.home)[0]).ravel()
    far = Problem(panda, goal=p + [0.05, 0, 0], T=1.0, dt=0.02).add_cost(terms.via_point([5.0, 0, 0], t=0.5), weight=1)
    with pytest.raises(ValueError, match=r"via-point 'via_point' at t = 0.5 s: goal \(5, 0, 0\) m is out of reach"):
        far.waypoints()
    soon = Problem(panda, goal=p + [0.05, 0, 0], T=0.2, dt=0.02).add_cost(terms.via_point(p + [0, 0.4, 0], t=0.04),
                                                                          weight=1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        [(k, q_k)] = soon.waypoints()
    assert k == 2 and any("cannot be reached by t = 0.04 s" in str(w.message) for w in caught)
