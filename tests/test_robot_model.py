"""Symbolic robot functions against numeric Pinocchio, at seeded random states.

Tolerances: 1e-10 absolute for kinematics; 1e-10 relative (to max(1, |reference|)) for dynamics,
whose magnitudes reach 1e2-1e3. Finite differences of numeric Pinocchio: 1e-6 (central, h = 1e-6).
"""

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from toolkit import Robot

N_STATES = 100
ROBOTS = ["fetch", "panda", "kinova"]  # kinova: three continuous joints


@pytest.fixture(scope="module", params=ROBOTS)
def case(request):
    robot = Robot.load(request.param)
    rng = np.random.default_rng(ROBOTS.index(request.param))
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    up = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    states = {
        "q": rng.uniform(lo, up, size=(N_STATES, robot.nq)),
        "v": rng.normal(scale=robot.velocity_limit, size=(N_STATES, robot.nq)),
        "a": rng.normal(scale=5.0, size=(N_STATES, robot.nq)),
        "tau": rng.normal(scale=0.3 * robot.effort_limit, size=(N_STATES, robot.nq)),
    }
    return robot, states


def _batch(fun, *args):
    """Evaluate a CasADi function on N_STATES columns at once (map)."""
    out = fun.map(N_STATES)(*[a.T for a in args])
    return [np.array(o) for o in out] if isinstance(out, (list, tuple)) else np.array(out)


def _rel_err(x, ref):
    return np.max(np.abs(x - ref) / np.maximum(1.0, np.abs(ref)))


def test_frame_placement_and_jacobian_every_frame_on_the_arm(case):
    robot, s = case
    model, data = robot.model, robot.model.createData()
    frames = [robot.ee_frame] + [robot.model.names[j] for j in range(1, robot.model.njoints)]
    for frame in frames:
        fid = robot.frame_id(frame)
        p, R = _batch(robot.fk(frame), s["q"])
        J = _batch(robot.jacobian(frame), s["q"])
        for k, q in enumerate(s["q"]):
            q_pin = robot.to_pinocchio(q)
            pin.forwardKinematics(model, data, q_pin)
            pin.updateFramePlacements(model, data)
            assert np.max(np.abs(p[:, k] - data.oMf[fid].translation)) < 1e-10
            assert np.max(np.abs(R[:, 3 * k:3 * k + 3] - data.oMf[fid].rotation)) < 1e-10
            J_pin = pin.computeFrameJacobian(model, data, q_pin, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
            assert np.max(np.abs(J[:, robot.nq * k:robot.nq * (k + 1)] - J_pin)) < 1e-10


def test_rnea_gravity_crba_aba(case):
    robot, s = case
    model, data = robot.model, robot.model.createData()
    tau = _batch(robot.rnea(), s["q"], s["v"], s["a"])
    g = _batch(robot.gravity(), s["q"])
    M = _batch(robot.mass_matrix(), s["q"])
    acc = _batch(robot.aba(), s["q"], s["v"], s["tau"])
    n = robot.nq
    for k in range(N_STATES):
        q_pin = robot.to_pinocchio(s["q"][k])
        assert _rel_err(tau[:, k], pin.rnea(model, data, q_pin, s["v"][k], s["a"][k])) < 1e-10
        assert _rel_err(g[:, k], pin.computeGeneralizedGravity(model, data, q_pin)) < 1e-10
        M_pin = pin.crba(model, data, q_pin)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T  # Pinocchio fills the upper triangle only
        assert _rel_err(M[:, n * k:n * (k + 1)], M_pin) < 1e-10
        assert _rel_err(acc[:, k], pin.aba(model, data, q_pin, s["v"][k], s["tau"][k])) < 1e-10


def test_fk_derivative_matches_finite_differences_of_pinocchio(case):
    robot, s = case
    model, data = robot.model, robot.model.createData()
    fid = robot.frame_id(None)
    q_sym = ca.SX.sym("q", robot.nq)
    dp = ca.Function("dp", [q_sym], [ca.jacobian(robot.fk()(q_sym)[0], q_sym)])
    h = 1e-6

    def p_pin(q):
        pin.framesForwardKinematics(model, data, robot.to_pinocchio(q))
        return data.oMf[fid].translation.copy()

    for q in s["q"]:
        fd = np.column_stack([(p_pin(q + h * e) - p_pin(q - h * e)) / (2 * h) for e in np.eye(robot.nq)])
        assert np.max(np.abs(np.array(dp(q)) - fd)) < 1e-6
        # the closed-form Jacobian equals CasADi's AD of the FK
        assert np.max(np.abs(np.array(robot.jacobian()(q)) - np.array(dp(q)))) < 1e-12


def test_to_pinocchio_round_trip(case):
    robot, s = case
    for q in s["q"][:10]:
        q_pin = robot.to_pinocchio(q)
        assert q_pin.shape == (robot.model.nq,)
        assert np.allclose(robot.from_pinocchio(q_pin), q, atol=1e-12)
