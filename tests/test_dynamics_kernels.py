"""The torque-level dynamics kernels against numeric Pinocchio and Crocoddyl, at seeded random states.

- ``Robot.aba()`` equals ``pin.aba``, and its CasADi Jacobians w.r.t. q, v, tau equal
  ``pin.computeABADerivatives`` (ddq_dq, ddq_dv, Minv), on panda, fetch and kinova (three
  continuous joints, whose angle is Pinocchio's tangent coordinate).
- Armature and damping: the transcription uses ``model.armature`` as Pinocchio does
  (a = (M + diag(armature))^-1 (tau - h)); every catalogue URDF gives armature 0. The URDF's
  joint damping (``model.damping``, ``Robot.damping``) is in neither ``pin.aba`` nor ours, nor in
  Crocoddyl's free forward dynamics: damping is the caller's to put into tau.
- The semi-implicit Euler step v+ = v + dt ABA(q, v, tau), q+ = q + dt v+ built from our kernel
  equals the next state of Crocoddyl's ``IntegratedActionModelEuler`` to 1e-12. Crocoddyl is in the
  ``bench`` extra only (``pip install -e '.[test,bench]'``, which pins pin 4.0.0: crocoddyl 3.2.1
  crashes with pin 4.1.0); the default CI installs the ``test`` extra, so that test is skipped there.

Tolerance 1e-9 relative to max(1, |reference|) entrywise: the derivatives reach 1e3-1e4 (light
wrist links at the velocity limits).
"""

import importlib.metadata

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from toolkit import Robot

N_STATES = 20
ROBOTS = ["panda", "fetch", "kinova"]
TOL = 1e-9


def _random_states(robot: Robot, seed: int, n: int = N_STATES):
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    up = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    q = rng.uniform(lo, up, size=(n, robot.nq))
    v = rng.normal(scale=robot.velocity_limit, size=(n, robot.nq))
    tau = rng.normal(scale=0.3 * robot.effort_limit, size=(n, robot.nq))
    return q, v, tau


def _rel_err(x, ref):
    return float(np.max(np.abs(np.asarray(x) - ref) / np.maximum(1.0, np.abs(ref))))


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request):
    return Robot.load(request.param)


@pytest.fixture(scope="module")
def aba_jacobians(robot):
    """(q, v, tau) -> (a, da/dq, da/dv, da/dtau) by CasADi AD of the transcribed ABA."""
    q, v, tau = ca.SX.sym("q", robot.nq), ca.SX.sym("v", robot.nq), ca.SX.sym("tau", robot.nq)
    a = robot.aba()(q, v, tau)
    return ca.Function("aba_jac", [q, v, tau], [a, ca.jacobian(a, q), ca.jacobian(a, v), ca.jacobian(a, tau)])


def test_aba_and_its_jacobians_equal_pinocchio(robot, aba_jacobians):
    model, data = robot.model, robot.model.createData()
    for q, v, tau in zip(*_random_states(robot, ROBOTS.index(robot.name))):
        a, da_dq, da_dv, da_dtau = (np.array(o) for o in aba_jacobians(q, v, tau))
        q_pin = robot.to_pinocchio(q)
        assert _rel_err(a.ravel(), pin.aba(model, data, q_pin, v, tau)) < TOL
        pin.computeABADerivatives(model, data, q_pin, v, tau)
        Minv = np.triu(data.Minv) + np.triu(data.Minv, 1).T  # Pinocchio fills the upper triangle only
        assert _rel_err(da_dq, data.ddq_dq) < TOL
        assert _rel_err(da_dv, data.ddq_dv) < TOL
        assert _rel_err(da_dtau, Minv) < TOL


def test_armature_enters_as_in_pinocchio_and_damping_nowhere():
    panda = Robot.load("panda")
    assert np.all(np.array(panda.model.armature) == 0.0)  # URDFs have no rotor inertia
    # A model with rotor inertias: the transcription reads model.armature when it is built.
    full = pin.Model(panda.full_model)
    armature = np.linspace(0.05, 0.5, full.nv)
    full.armature = armature
    geared = Robot("panda", panda.urdf, full, panda.joint_names, panda.ee_frame, panda.locked, panda.home)
    model, data = geared.model, geared.model.createData()
    assert np.any(np.array(model.armature) != 0.0)
    q, v, tau = _random_states(geared, 7, n=5)
    for qk, vk, tk in zip(q, v, tau):
        a_pin = pin.aba(model, data, qk, vk, tk)
        assert _rel_err(np.array(geared.aba()(qk, vk, tk)).ravel(), a_pin) < TOL
        assert _rel_err(np.array(geared.rnea()(qk, vk, a_pin)).ravel(), tk) < TOL
        M_pin = pin.crba(model, data, qk)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        assert _rel_err(np.array(geared.mass_matrix()(qk)), M_pin) < TOL
        # and it is the armature that makes the difference
        assert _rel_err(np.array(panda.aba()(qk, vk, tk)).ravel(), a_pin) > 1e-3

    # Damping: the URDF's (Fetch: 1-5 N m s/rad) is read into Robot.damping, but pin.aba ignores it,
    # and so does our ABA: a = M^-1 (tau - h), no -D v.
    fetch = Robot.load("fetch")
    assert np.all(fetch.damping > 0)
    model, data = fetch.model, fetch.model.createData()
    undamped = pin.Model(model)
    undamped.damping = np.zeros(model.nv)
    q, v, tau = _random_states(fetch, 8, n=5)
    for qk, vk, tk in zip(q, v, tau):
        q_pin = fetch.to_pinocchio(qk)
        a_pin = pin.aba(model, data, q_pin, vk, tk)
        np.testing.assert_array_equal(a_pin, pin.aba(undamped, undamped.createData(), q_pin, vk, tk))
        assert _rel_err(np.array(fetch.aba()(qk, vk, tk)).ravel(), a_pin) < TOL


def _crocoddyl():
    """Import crocoddyl, or skip: it is in the bench extra only, and crashes the process with pin 4.1."""
    try:
        croc_version = importlib.metadata.version("crocoddyl")
    except importlib.metadata.PackageNotFoundError:
        croc_version = None
    if croc_version and pin.__version__.startswith("4.1"):
        pytest.skip(f"crocoddyl {croc_version} crashes with pin {pin.__version__}; "
                    "use a venv with the bench extra (pin 4.0.0)")
    return pytest.importorskip(
        "crocoddyl", reason="crocoddyl is not installed (bench extra only: pip install -e '.[test,bench]'; "
                            "the default CI installs the test extra, so this comparison is skipped there)")


@pytest.mark.parametrize("name", ["panda", "fetch"])
@pytest.mark.parametrize("dt", [1e-2, 1e-3])
def test_semi_implicit_euler_step_equals_crocoddyl(name, dt):
    crocoddyl = _crocoddyl()
    robot = Robot.load(name)
    state = crocoddyl.StateMultibody(robot.model)
    actuation = crocoddyl.ActuationModelFull(state)
    costs = crocoddyl.CostModelSum(state)  # costs do not enter the next state; one so the model is complete
    costs.addCost("u", crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelControl(state)), 1.0)
    dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)
    iam = crocoddyl.IntegratedActionModelEuler(dam, dt)
    iam_data = iam.createData()

    # our step, from the CasADi kernel
    q, v, tau = ca.SX.sym("q", robot.nq), ca.SX.sym("v", robot.nq), ca.SX.sym("tau", robot.nq)
    v_next = v + dt * robot.aba()(q, v, tau)
    step = ca.Function("step", [q, v, tau], [q + dt * v_next, v_next])

    for qk, vk, tk in zip(*_random_states(robot, 100 + ROBOTS.index(name))):
        iam.calc(iam_data, np.concatenate([robot.to_pinocchio(qk), vk]), tk)
        x_next = np.asarray(iam_data.xnext)
        q_next, v_next_k = (np.array(o).ravel() for o in step(qk, vk, tk))
        assert _rel_err(v_next_k, x_next[robot.model.nq:]) < 1e-12
        # Crocoddyl integrates Pinocchio's configuration (cos/sin of continuous joints): compare angles mod 2 pi
        dq = np.angle(np.exp(1j * (q_next - robot.from_pinocchio(x_next[:robot.model.nq]))))
        assert np.max(np.abs(dq)) < 1e-12


def test_bench_crocoddyl_cost_is_the_documented_formula():
    """toolkit.bench_crocoddyl's cost_of is the cost its docstring states, from our own kernels:
    sum_i dt (0.5 |p_i - p*|^2 + 0.05 |x_i - x0|^2 + 0.05 |u_i|^2) + 0.5e3 |p_N - p*|^2, and its
    rollout is our semi-implicit Euler step; so the lead can evaluate both solvers on one cost."""
    _crocoddyl()
    from toolkit import bench_crocoddyl as bc

    N, dt = 20, 0.01
    p = bc.make_problem(N, dt)
    robot = p.robot
    rng = np.random.default_rng(5)
    us = rng.normal(scale=2.0, size=(N, robot.nq)) + np.array(robot.gravity()(robot.home)).ravel()
    xs = bc.rollout(p, us)
    q, v = xs[0, :robot.nq].copy(), xs[0, robot.nq:].copy()
    for i in range(N):  # our step from x0
        v = v + dt * np.array(robot.aba()(q, v, us[i])).ravel()
        q = q + dt * v
        assert _rel_err(np.concatenate([q, v]), xs[i + 1]) < 1e-12
    fk = robot.fk()
    ee = np.array([np.array(fk(x[:robot.nq])[0]).ravel() for x in xs])
    running = 0.5 * np.sum((ee[:N] - p.p_goal) ** 2, 1) + 0.05 * np.sum((xs[:N] - p.x0) ** 2, 1) \
        + 0.05 * np.sum(us ** 2, 1)
    expected = dt * running.sum() + 0.5e3 * np.sum((ee[N] - p.p_goal) ** 2)
    assert abs(bc.cost_of(p, xs, us) - expected) < 1e-12 * expected
    # a short FDDP solve (from the quasi-static guess: Crocoddyl's default, the zero state, falls
    # into a local optimum 30 times costlier on this 0.2 s horizon): its cost is cost_of of its rollout
    s = bc.solve(p, max_iter=100, repeats=1, init="quasistatic")
    assert s.converged and s.cost < bc.cost_of(p, xs, us)
    assert abs(s.cost - bc.cost_of(p, bc.rollout(p, s.us), s.us)) < 1e-9 * s.cost
