"""The composable statement: every built-in cost term and every obstacle shape, where it is active,
solved by the planner (C, and NumPy for C = NumPy) and by Ipopt on the very same statement.

Tolerances: cost within 1e-6 relative of Ipopt's from the same start (the planner at tol = 1e-9);
rows within the solver's tolerances; C = NumPy: same status and iterations, cost to 1e-9.
"""


import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

import toolkit
from toolkit import Box, Capsule, Plane, Problem, Robot, Sphere, terms
from toolkit.problem.terms import log3

TOL = dict(tol=1e-9)


@pytest.fixture(scope="module")
def panda():
    return Robot.load("panda")


def ee(robot, q):
    p, R = robot.fk()(q)
    return np.array(p).ravel(), np.array(R)


def base(robot, T=0.6, dt=0.02, **kw):
    pb = Problem(robot, T=T, dt=dt, **kw)
    pb.add_cost(terms.control(), weight=1e-1)
    return pb


def check(pb, gap=1e-6, numpy=True, **options):
    options = {**TOL, **options}
    r = toolkit.solve(pb, **options)
    assert r.status == "converged", (r.status, r.iterations)
    ref = toolkit.solve(r.problem, method="ipopt", warm_start=r.reference)
    assert ref.status == "converged"
    assert (r.cost - ref.cost) / abs(ref.cost) <= gap, (r.cost, ref.cost)
    assert r.max_violation <= 1e-4
    if numpy:
        n = toolkit.solve(pb, backend="python", **options)
        assert n.status == r.status and n.iterations == r.iterations
        assert abs(n.cost - r.cost) <= 1e-9 * abs(r.cost)
        for a, b in zip(n.history, r.history):  # iteration by iteration: the same steps and rows, the
            # iterates' costs to 1e-7 (measured: the sphere case's differ by 1.8e-8 at iteration 3,
            # its solutions by less than 1e-9), the solutions to 1e-9
            assert a["step"] == b["step"] and a["active_rows"] == b["active_rows"], (a, b)
            assert abs(a["cost"] - b["cost"]) <= 1e-7 * max(1.0, abs(b["cost"])), (a, b)
    return r


def test_log3_is_pinocchios_and_smooth_at_the_goal():
    R = ca.SX.sym("R", 3, 3)
    f = ca.Function("log3", [R], [log3(R)])
    rng = np.random.default_rng(3)
    for angle in (1e-9, 1e-4, 0.3, 2.0, 3.1):
        w = rng.normal(size=3)
        M = pin.exp3(angle * w / np.linalg.norm(w))
        np.testing.assert_allclose(np.array(f(M)).ravel(), pin.log3(M), atol=1e-13)
    # the residual's Jacobian at the goal: finite, and the rotation vector's (identity in w)
    w = ca.SX.sym("w", 3)
    Rw = ca.SX.eye(3) + ca.skew(w)  # first order in w: log3 = w + O(|w|^2)
    J = np.array(ca.Function("J", [w], [ca.jacobian(log3(Rw), w)])(np.zeros(3)))
    np.testing.assert_allclose(J, np.eye(3), atol=1e-12)


def test_the_papers_problem_is_made_of_terms(panda):
    pb = Problem(panda, goal=[0.45, -0.35, 0.35], T=0.5, dt=0.05)
    assert [c.name for c in pb.costs] == ["reference", "goal_pull", "control_tracking", "control", "goal",
                                          "joint_goal"]
    assert list(pb.params) == ["goal"] and pb.n_profiled == 2


def test_pose_goal(panda):
    q_target = panda.home + np.array([0.3, -0.2, 0.1, 0.2, 0.1, 0.3, -0.4])
    p_goal, R_goal = ee(panda, q_target)
    pb = base(panda)
    pb.add_cost(terms.ee_pose(p_goal, R_goal), weight=1e4, stage="terminal")
    pb.add_cost(terms.posture(), weight=1e-2, stage="terminal")
    r = check(pb)
    p, R = ee(panda, r.xs[-1])
    assert np.linalg.norm(p - p_goal) < 2e-3 and np.linalg.norm(pin.log3(R_goal.T @ R)) < 5e-3
    assert pb.joint_goal_info["reached"]


def test_orientation_alone_and_another_frame(panda):
    q_target = panda.home + np.array([0.2, 0.1, -0.2, 0.3, 0.0, -0.2, 0.5])
    _, R_goal = ee(panda, q_target)
    p4 = np.array(panda.fk("panda_link4")(q_target)[0]).ravel()
    pb = base(panda)
    pb.add_cost(terms.ee_orientation(R_goal), weight=1e3, stage="terminal")
    pb.add_cost(terms.frame_position("panda_link4", p4), weight=1e3, stage="terminal")
    pb.add_cost(terms.posture(), weight=1e-2, stage="terminal")
    check(pb)


def test_posture_reference_and_control_tracking(panda):
    N, dt = 30, 0.02
    q_goal = panda.home + 0.3
    x_ref = np.linspace(panda.home, q_goal, N + 1)
    u_ref = np.diff(x_ref, axis=0) / dt
    pb = Problem(panda, T=N * dt, dt=dt, x_ref=x_ref, u_ref=u_ref + 0.1, q_goal=q_goal)
    pb.add_cost(terms.reference(), weight=1.0, profile=lambda s: 1 - s)
    pb.add_cost(terms.control_tracking(), weight=1e-2)
    pb.add_cost(terms.posture(q_goal - 0.05), weight=1e-1)  # running, toward a named parameter
    pb.add_cost(terms.posture(), weight=10.0, stage="terminal")
    check(pb)


def test_via_point(panda):
    p_via = ee(panda, panda.home + np.array([0.3, 0.2, 0.0, 0.2, 0.0, 0.1, 0.0]))[0]
    p_goal = ee(panda, panda.home + np.array([0.5, 0.0, 0.1, 0.3, 0.0, 0.0, 0.0]))[0]
    pb = base(panda)
    pb.add_cost(terms.via_point(p_via, t=0.3), weight=1e3)
    pb.add_cost(terms.ee_position(p_goal), weight=1e3, stage="terminal")
    r = check(pb)
    assert np.linalg.norm(ee(panda, r.xs[15])[0] - p_via) < 0.02  # pulled through the via-point


def test_custom_cost_and_constraint_with_parameters(panda):
    start = ee(panda, panda.home)[0]
    p_goal = start + np.array([0.15, 0.3, 0.0])  # a sideways reach: free, it dips 1.8 cm below the start
    z_min = float(start[2]) - 0.005
    pb = base(panda)
    pb.add_cost(terms.ee_position(p_goal), weight=1e3, stage="terminal")
    fk = panda.fk()
    # keep the gripper's approach axis pointing down, and the end effector above a height (a parameter)
    pb.add_cost(lambda x, u: fk(x)[1][:, 2] - ca.DM([0, 0, -1]), weight=1.0, name="down")
    pb.add_constraint(lambda x, height: fk(x)[0][2] - height, lower=0.0, name="above", params={"height": z_min})
    r = check(pb)
    z = np.array([ee(panda, x)[0][2] for x in r.xs])
    assert z.min() >= z_min - 1e-4 and z[1:-1].min() <= z_min + 1e-6  # held, and active on the way
    moved = r.problem.with_params(height=z_min - 0.1)
    assert moved.n_params == pb.n_params and moved.params["height"][0] == pytest.approx(z_min - 0.1)


@pytest.mark.parametrize("kind", ["sphere", "box", "plane", "capsule"])
def test_each_obstacle_shape_where_it_is_active(panda, kind):
    start, goal = ee(panda, panda.home)[0], np.array([0.45, -0.35, 0.35])
    mid = 0.5 * (start + goal)
    obstacle = {"sphere": Sphere(mid, 0.06),
                "box": Box(mid, [0.08, 0.08, 0.08], rotation=pin.exp3(np.array([0.3, 0.2, 0.5]))),
                "plane": Plane([0, 0, 1], 0.285),  # a table top 6 mm above the free path's lowest link sphere
                "capsule": Capsule(mid - [0.0, 0.1, 0.0], mid + [0.0, 0.1, 0.0], 0.04)}[kind]
    pb = Problem(panda, goal=goal, T=2.0, dt=0.02, obstacles=[obstacle])
    r = check(pb)
    rows = r.problem.clearances(r.xs[1:])
    obstacle_rows = np.array(pb.constraint_kinds) == "obstacle"
    assert rows[:, obstacle_rows].min() >= -1e-4
    assert rows[:, obstacle_rows].min() <= 1e-3  # active


def test_bad_statements_get_clear_errors(panda):
    pb = Problem(panda, T=0.5, dt=0.05)
    with pytest.raises(ValueError, match="no joint goal"):
        pb.q_goal
    with pytest.raises(ValueError, match="reads the control"):
        pb.add_cost(terms.control(), stage="terminal")
    with pytest.raises(ValueError, match="stage must be one of"):
        pb.add_cost(terms.control(), stage="middle")
    pb.add_cost(terms.ee_position([0.4, 0, 0.5]), stage="terminal", weight=1.0, name="reach")
    with pytest.raises(ValueError, match="parameter 'goal' .* differs"):
        pb.add_cost(terms.ee_position([0.5, 0, 0.5]), stage="terminal", name="other")
    with pytest.raises(ValueError, match="a cost term named 'reach' exists"):
        pb.add_cost(terms.ee_position([0.4, 0, 0.5]), stage="terminal", name="reach")
    with pytest.raises(ValueError, match="profile factors must be finite and >= 0"):
        pb.add_cost(terms.control(), profile=lambda s: s - 0.5, name="bad")
    with pytest.raises(ValueError, match="lower .* exceeds upper"):
        pb.add_constraint(lambda x: x[0], lower=1.0, upper=0.0)
    with pytest.raises(ValueError, match="no finite bound"):
        pb.add_constraint(lambda x: x[0])
    with pytest.raises(ValueError, match="failed on CasADi symbols"):
        pb.add_constraint(lambda x: x[99], upper=1.0)
    with pytest.raises(ValueError, match="at or past the horizon"):
        pb.add_cost(terms.via_point([0.4, 0, 0.5], t=0.5))
    with pytest.raises(ValueError, match="parameter 'h' must be a number or an array of numbers, got 'abc'"):
        pb.add_constraint(lambda x, h: x[0] - h, lower=0.0, params={"h": "abc"})
    with pytest.raises(ValueError, match="unknown parameter 'gaol'"):
        pb.with_params(gaol=[0, 0, 0])
    with pytest.raises(ValueError, match="the paper's reaching problem"):
        Problem(panda, T=0.5, dt=0.05, w_T=1.0)
    with pytest.raises(ValueError, match="rotation matrix"):
        terms.ee_orientation(np.diag([1.0, 1.0, -1.0]))


def reaching(panda, T=1.0):
    """The paper's problem on the panda: the end effector fastest early (0.66 m/s at 0.14 s, 0.06 m/s at
    the end), u_0 + 0.5 x_1 largest (0.032) half-way."""
    goal = ee(panda, panda.home + np.array([0.6, 0.3, 0.2, -0.3, 0.2, 0.3, 0.1]))[0]
    return Problem(panda, goal=goal, T=T, dt=0.02)


def ee_speed(panda, xs, us):
    J = panda.jacobian()
    return np.array([np.linalg.norm(np.array(J(x)) @ u) for x, u in zip(xs[:-1], us)])


def test_mixed_end_effector_speed_limit(panda):
    pb = reaching(panda)
    J = panda.jacobian()
    pb.add_constraint(lambda x, u, v_max: ca.sumsqr(J(x) @ u) - v_max ** 2, upper=0.0, name="ee_speed",
                      params={"v_max": 0.5})
    assert pb.ni == 1 and pb.input_row_names == ["ee_speed<=0"]
    # the model takes the held rows' curvature (2 lambda J^T J in R, and the q-dependence of J) from
    # the multipliers of the step before: Newton's convergence, 6 iterations to 1.1e-7 below Ipopt's
    # cost. The Gauss-Newton model alone converged linearly (rate 0.7): 14 iterations, ending at the
    # edge of the default tolerance (1e-4 m^2/s^2) 1.1e-5 below Ipopt's cost, 22 at 1e-6
    r = check(pb)
    assert r.iterations <= 8, r.iterations
    rows = r.problem.input_row_values(r.xs, r.us)  # stages 0..N-1
    assert rows.shape == (pb.N, 1) and rows.min() >= -1e-6  # inside 1e-4: converged quadratically
    speed = ee_speed(panda, r.xs, r.us)
    assert speed.max() <= 0.5 + 1e-5
    held = speed > 0.5 - 1e-4
    assert 10 < held.sum() < pb.N - 10 and held[0] and not held[-1]  # active early, free later
    faster = r.problem.with_params(v_max=0.8)  # a runtime parameter: the same compiled solver
    assert ee_speed(panda, *(lambda s: (s.xs, s.us))(toolkit.solve(faster))).max() > 0.6


def test_mixed_rows_curvature_enters_the_model(panda):
    """Linearizer.add_input_curvature adds the positive semidefinite part of -lambda d2rho to the stage
    blocks: for rho = v^2 - ||A u||^2 (no state), exactly 2 lambda A^T A in R, nothing in Q or P, and
    only at the stages with a positive multiplier; the generated C kernel gives the same Hessian."""
    from toolkit.codegen import build_library
    from toolkit.planner.linearize import Linearizer

    pb = reaching(panda, T=0.2)
    A = np.arange(21.0).reshape(3, 7) / 20
    pb.add_constraint(lambda x, u: ca.sumsqr(ca.DM(A) @ u), upper=0.25, name="speed")
    lin = Linearizer(pb)
    rng = np.random.default_rng(3)
    xs, us = rng.normal(size=(pb.N + 1, 7)), rng.normal(size=(pb.N, 7))
    plain, curved = lin(xs, us), lin(xs, us)
    lam = np.zeros((pb.N, 1))
    lam[2], lam[5] = 0.7, 2.0
    lin.add_input_curvature(curved, xs, us, lam)
    for i in range(pb.N):
        assert np.allclose(curved.R[i] - plain.R[i], 2 * lam[i, 0] * A.T @ A, atol=1e-12)
        assert np.allclose(curved.Q[i], plain.Q[i], atol=1e-12) and np.allclose(curved.P[i], plain.P[i], atol=1e-12)
        if lam[i, 0] == 0:
            assert np.array_equal(curved.R[i], plain.R[i])
    # a row on state and control: the curvature's (x, u) block, as the compiled C kernel gives it
    J = panda.jacobian()
    pb2 = reaching(panda, T=0.2)
    pb2.add_constraint(lambda x, u: ca.sumsqr(J(x) @ u), upper=0.25, name="ee_speed")
    lib = build_library(pb2)
    structure = lib.sources.structure  # R and P stored per stage: the curvature enters both
    assert not structure["p_zero"] and not structure["r_const"] and not structure["r_diag"]
    kernel = ca.external("tk_input_rows_curv", str(lib.path))
    lin2 = Linearizer(pb2)
    for i in (0, 3):
        H = np.array(kernel(xs[i], us[i], pb2.param_data, 1.5))
        ref = np.array(lin2.input_curvature(xs[:-1].T, us.T, pb2.param_data, np.full((1, pb2.N), 1.5)))
        assert np.allclose(H, ref[:, 14 * i:14 * (i + 1)], atol=1e-12)  # symmetric: row-major = CasADi's
        assert np.allclose(H[7:, 7:], 3.0 * np.array(J(xs[i])).T @ np.array(J(xs[i])), atol=1e-12)


def test_mixed_linear_row_on_state_and_control(panda):
    pb = reaching(panda)
    pb.add_constraint(lambda x, u: ca.vertcat(u[0] + 0.5 * x[1], u[1]), lower=[-np.inf, -5.0],
                      upper=[0.02, np.inf], name="lin")
    assert pb.input_row_names == ["lin[0]<=0.02", "lin[1]>=-5"]
    r = check(pb)
    rows = r.problem.input_row_values(r.xs, r.us)
    assert rows.min() >= -1e-9
    h = r.us[:, 0] + 0.5 * r.xs[:-1, 1]
    assert np.all(h <= 0.02 + 1e-9) and np.sum(h > 0.02 - 1e-9) >= 5  # active half-way
    free = toolkit.solve(reaching(panda))
    assert np.max(free.us[:, 0] + 0.5 * free.xs[:-1, 1]) > 0.03  # without the row it is exceeded


def test_bad_mixed_constraints_get_clear_errors(panda):
    pb = Problem(panda, T=0.4, dt=0.02)
    for bounds, message in ((dict(upper=np.nan), "constraint 'm': bounds must be numbers"),
                            (dict(lower=1.0, upper=0.0), r"constraint 'm': lower \[1.0\] exceeds upper \[0.0\]"),
                            (dict(), "constraint 'm' has no finite bound")):
        with pytest.raises(ValueError, match=message):
            pb.add_constraint(lambda x, u: u[0] + x[0], name="m", **bounds)
    with pytest.raises(ValueError, match=r"constraint 'm': fn\(x, u\) failed on CasADi symbols: .*"):
        pb.add_constraint(lambda x, u: u[99], upper=1.0, name="m")
    with pytest.raises(ValueError, match="constraint 'm': fn must take the state.* it takes 3 positional"):
        pb.add_constraint(lambda x, u, w: u[0], upper=1.0, name="m")
    with pytest.raises(ValueError, match="constraint 'm': fn takes no argument named c"):
        pb.add_constraint(lambda x, u: u[0], upper=1.0, name="m", params={"c": 1.0})
    assert pb.constraints == [] and pb.ni == 0 and pb.params == {}  # each refusal left the problem as it was
    pb.add_constraint(lambda x, u: u[0], upper=1.0, name="m")
    with pytest.raises(ValueError, match="a constraint named 'm' exists"):
        pb.add_constraint(lambda x, u: u[1], upper=1.0, name="m")
    assert pb.ni == 1 and pb.constraints[0].describe()["on"] == "state and control"


def dense(xs, per_step=10):
    """The joint path between the knots (x moves linearly over a step: u is held), per_step samples each."""
    s = np.linspace(0, 1, per_step, endpoint=False)[:, None, None]
    inner = (xs[:-1][None] * (1 - s) + xs[1:][None] * s).transpose(1, 0, 2).reshape(-1, xs.shape[1])
    return np.vstack([inner, xs[-1:]])


def test_fetch_table_keeps_every_link_sphere_out_between_the_knots():
    from toolkit.problem.registry import load_problem

    pb = load_problem("fetch_table")  # dt = 10 ms: 30 rows active at the knots
    r = check(pb, gap=1e-5, numpy=False)  # (C = NumPy on a box and a plane: above)
    obstacle = np.array(pb.constraint_kinds) == "obstacle"
    rows = r.problem.clearances(dense(r.xs)[1:])[:, obstacle]
    # the table and the box, on the whole trajectory: between the knots a sphere's arc cuts its chord
    # by up to 2e-5 m into the box, inside the obstacle rows' tolerance (1e-4 m; at dt = 20 ms, 1.03e-4)
    assert rows.min() >= -1e-4, rows.min()
    assert r.ee_error < 1e-3


def test_panda_pose_reaches_its_orientation():
    from toolkit.problem.registry import load_problem

    pb = load_problem("panda_pose")
    r = toolkit.solve(pb)
    assert r.status == "converged"
    R = ee(pb.robot, r.xs[-1])[1]
    assert np.linalg.norm(pin.log3(pb.params["R_goal"].reshape(3, 3).T @ R)) < 1e-4
    assert r.ee_error < 1e-3


def test_panda_custom_holds_its_own_constraint():
    from toolkit.problem.registry import load_problem

    pb = load_problem("panda_custom", dt=0.02)
    r = check(pb, gap=1e-5)
    elbow = pb.robot.fk("panda_link4")
    z = np.array([float(elbow(x)[0][2]) for x in r.xs])
    assert z.min() >= 0.58 - 1e-4 and z.min() <= 0.58 + 1e-6  # active: free, it would end at 0.575 m
    assert r.ee_error < 1e-3
    # at 0.6 m no configuration reaches the goal: the joint goal is the closest one that keeps the
    # elbow up (not an IK solution through the constraint), and the planner reaches Ipopt's optimum
    high = load_problem("panda_custom", dt=0.02, elbow_height=0.6)
    r = check(high, gap=1e-5, numpy=False)
    assert high.joint_goal_info["clear"] and not high.joint_goal_info["reached"]
    assert high.clearances(high.q_goal).min() >= -1e-6
    assert 0.01 < r.ee_error < 0.013


def test_a_refused_addition_leaves_the_problem_as_it_was(panda):
    pb = Problem(panda, T=0.4, dt=0.02)
    with pytest.raises(ValueError, match="cost term 'bad': the expression must be a CasADi SX"):
        pb.add_cost(lambda x, u: "abc", name="bad")
    with pytest.raises(ValueError, match="profile must be a callable of t / T or 20 factors"):
        pb.add_cost(terms.control(), profile=[1, 2, 3], name="ramp")
    with pytest.raises(ValueError, match="q0 is inside an obstacle"):
        pb.add_obstacle(Plane([0, 0, 1], 2.0))  # every link below the plane
    with pytest.raises(ValueError, match="custom term 'h': fn takes no argument named height"):
        pb.add_cost(lambda x, u: x, name="h", params={"height": 1.0})
    with pytest.raises(ValueError, match="q0 violates a constraint"):
        pb.add_constraint(lambda x, z: x[0] - z, lower=0.0, name="above", params={"z": 10.0})
    assert pb.costs == [] and pb.obstacles == [] and pb.constraints == [] and pb.params == {}
    nc = pb.nc
    pb.add_cost(terms.control()).add_cost(terms.ee_position([0.4, 0.1, 0.5]), weight=1e3, stage="terminal")
    assert pb.nc == nc and list(pb.params) == ["goal"]
    assert toolkit.solve(pb).status == "converged"
