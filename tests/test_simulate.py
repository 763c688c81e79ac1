"""Simulated execution (toolkit.simulate): the plant against hand computations with pin.aba, energy
conservation of the free motion, holding still under gravity compensation, tracking of a smooth plan on
Fetch and Panda with the default friction, effort saturation, the metrics, and bad input."""

import sys

import numpy as np
import pinocchio as pin
import pytest

from toolkit import Robot
from toolkit.planner.adapt import AdaptGains, AdaptiveLaw
from toolkit.simulate import Execution, Friction, TrackingController, drive_acceleration, drive_velocity_limit, execute
from toolkit.simulate.execute import _PinMap


@pytest.fixture(scope="module")
def fetch():
    return Robot.load("fetch")


@pytest.fixture(scope="module")
def panda():
    return Robot.load("panda")


def min_jerk(q0, q1, T, dt):
    """Minimum-jerk joint path q0 -> q1 over T, sampled at dt; us = finite differences, so that
    xs[i+1] = xs[i] + dt us[i]."""
    s = np.arange(int(round(T / dt)) + 1) * dt / T
    b = 10 * s**3 - 15 * s**4 + 6 * s**5
    xs = q0 + b[:, None] * (q1 - q0)
    return xs, np.diff(xs, axis=0) / dt


def hold(q, n=101):
    return np.tile(q, (n, 1))


def zero_gains(nq, gravity=True):
    z = np.zeros(nq)
    return TrackingController(z, z, z, gravity=gravity)


def energy(robot, q, v, potential=True):
    model, data = robot.model, robot.model.createData()
    qp = robot.to_pinocchio(q)
    e = pin.computeKineticEnergy(model, data, qp, v)
    return e + pin.computePotentialEnergy(model, data, qp) if potential else e


# -- plant --------------------------------------------------------------------------------------------------

def test_pin_map_matches_to_pinocchio(fetch, panda):
    rng = np.random.default_rng(0)
    for robot in (fetch, panda):
        m = _PinMap(robot)
        Q = rng.uniform(-3, 3, size=(5, robot.nq))
        rows = m.rows(Q)
        for k in range(5):
            np.testing.assert_allclose(m(Q[k]), robot.to_pinocchio(Q[k]), rtol=0, atol=1e-15)
            np.testing.assert_allclose(rows[k], robot.to_pinocchio(Q[k]), rtol=0, atol=1e-15)


def _command(robot, ctrl, ex):
    """tau_cmd of every step, recomputed from the recorded history (method.md, 'The initial paths': Lambda,
    the gains after the caps at each step's q)."""
    model, data = robot.model, robot.model.createData()
    e = ex.q_plan[:-1] - ex.q[:-1]
    e_dot = np.vstack([np.zeros((1, robot.nq)), np.diff(e, axis=0)]) / ex.dt
    I = np.cumsum(e, axis=0) * ex.dt
    g = np.array([pin.computeGeneralizedGravity(model, data, robot.to_pinocchio(q)) for q in ex.q[:-1]])
    kp, kd = np.array([ctrl.gains_at(robot, q, ex.dt) for q in ex.q[:-1]]).transpose(1, 0, 2)
    return kp * e + kd * (ex.v_plan[:-1] - ex.v[:-1]) + ctrl.gamma * (e**3 + e * e_dot**2 + e * I**2) + g


def test_steps_match_hand_computation(fetch):
    """Ideal plant: v_{k+1} = v_k + dt aba(q_k, v_k, sat(tau_cmd_k)), q_{k+1} = q_k + dt v_{k+1}. With damping
    and friction: implicit in them (checked with crba / nonLinearEffects), and the first step by an explicit
    linear solve (the simulator uses the armature instead). The command is recomputed from the history."""
    robot, dt = fetch, 1e-3
    model, data = robot.model, robot.model.createData()
    ctrl = TrackingController.for_robot(robot, robot.home, dt=dt)
    xs, us = min_jerk(robot.home, robot.home + 0.3, 0.5, 0.01)
    v0 = np.array([0.3, -0.2, 0.1, 0.05, -0.4, 0.02, 0.005])  # moving start: damping and tanh friction act

    ex = execute(robot, xs, us, 0.01, controller=ctrl, friction=Friction.none(robot), v0=v0)
    lim = robot.effort_limit
    np.testing.assert_allclose(ex.tau_motor, np.clip(_command(robot, ctrl, ex), -lim, lim), rtol=1e-9, atol=1e-9)
    for k in (0, 1, 250):
        q, v = ex.q[k], ex.v[k]
        v1 = v + dt * pin.aba(model, data, robot.to_pinocchio(q), v, ex.tau_motor[k])
        np.testing.assert_allclose(ex.v[k + 1], v1, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(ex.q[k + 1], q + dt * v1, rtol=0, atol=1e-14)

    # damping and friction: the step is implicit Euler in them, M (v_{k+1} - v_k) / dt + h(q_k, v_k) = tau_k
    # with tau_k = sat(tau_cmd) - D v_{k+1} - tau_c tanh(v_{k+1} / v_eps) (up to 1e-3 tau_c for the friction)
    for fr in (Friction(robot.damping, np.zeros(7)), Friction.default(robot)):
        ex = execute(robot, xs, us, 0.01, controller=ctrl, friction=fr, v0=v0)
        np.testing.assert_allclose(ex.tau_motor, np.clip(_command(robot, ctrl, ex), -lim, lim),
                                   rtol=1e-9, atol=1e-9)
        friction = ex.tau_motor - fr.damping * ex.v[1:] - ex.tau
        np.testing.assert_allclose(friction, fr.coulomb * np.tanh(ex.v[1:] / fr.v_eps), rtol=0,
                                   atol=1e-3 * fr.coulomb.max() + 1e-12)
        for k in (0, 1, 2, 250):
            qp, v = robot.to_pinocchio(ex.q[k]), ex.v[k]
            M = pin.crba(model, data, qp)
            M = np.triu(M) + np.triu(M, 1).T
            h = pin.nonLinearEffects(model, data, qp, v)
            np.testing.assert_allclose(M @ (ex.v[k + 1] - v) / dt + h, ex.tau[k], rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(ex.q[k + 1], ex.q[k] + dt * ex.v[k + 1], rtol=0, atol=1e-14)

    # the first step with damping only, by an explicit linear solve (the simulator adds dt D to the armature):
    # (I + dt M^-1 D) dv = dt aba(q0, v0, sat(tau_cmd) - D v0)
    fr = Friction(robot.damping, np.zeros(7))
    ex = execute(robot, xs, us, 0.01, controller=ctrl, friction=fr, v0=v0)
    qp = robot.to_pinocchio(ex.q[0])
    a = pin.aba(model, data, qp, v0, ex.tau_motor[0] - fr.damping * v0)
    Minv = pin.computeMinverse(model, data, qp)
    Minv = np.triu(Minv) + np.triu(Minv, 1).T
    dv = np.linalg.solve(np.eye(7) + dt * Minv * fr.damping, dt * a)
    np.testing.assert_allclose(ex.v[1], v0 + dv, rtol=1e-10, atol=1e-13)


def test_explicit_solve_fallback_matches_armature_trick(fetch, monkeypatch):
    """If pin.aba ignored the armature, the step falls back to (I + dt M^-1 D_k) dv = dt a; same result."""
    xs, us = min_jerk(fetch.home, fetch.home + 0.3, 0.3, 0.01)
    a = execute(fetch, xs, us, 0.01)
    module = sys.modules["toolkit.simulate.execute"]
    monkeypatch.setattr(module, "_aba_uses_armature", lambda *args: False)
    b = execute(fetch, xs, us, 0.01)
    np.testing.assert_allclose(b.q, a.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.tau, a.tau, rtol=0, atol=1e-9)


def test_plant_model_is_not_modified(fetch):
    before = np.array(fetch.model.armature).copy()
    execute(fetch, hold(fetch.home, 11), None, 0.01)
    np.testing.assert_array_equal(np.array(fetch.model.armature), before)


def test_free_fall_conserves_energy(fetch, panda):
    """tau = 0 (no gravity compensation), no damping or friction, released at rest at home: KE + PE is
    conserved up to the O(dt) error of semi-implicit Euler. Measured over 0.2 s (KE reaches 20 J on Fetch,
    14 J on Panda): max |E - E0| / max KE = 3.9e-3 (Fetch) and 3.1e-3 (Panda) at 1 ms, halved at 0.5 ms."""
    for robot in (fetch, panda):
        drift = {}
        for dt in (1e-3, 5e-4):
            ex = execute(robot, hold(robot.home, 21), None, 0.01, dt_sim=dt,
                         controller=zero_gains(robot.nq, gravity=False), friction=Friction.none(robot))
            E = np.array([energy(robot, q, v) for q, v in zip(ex.q, ex.v)])
            KE = np.array([energy(robot, q, v, potential=False) for q, v in zip(ex.q, ex.v)])
            assert KE.max() > 5.0                                  # it really falls
            drift[dt] = np.abs(E - E[0]).max() / KE.max()
        assert drift[1e-3] < 6e-3, (robot.name, drift)
        assert 0.4 < drift[5e-4] / drift[1e-3] < 0.6, (robot.name, drift)   # first order in dt


def test_gravity_compensated_motion_conserves_kinetic_energy(fetch, panda):
    """tau = g(q) exactly cancels gravity, so with v0 = 0.5 rad/s per joint and an ideal plant the kinetic
    energy is conserved; measured relative drift over 1 s at 1 ms: 1.2e-3 (Fetch), 2.5e-3 (Panda)."""
    for robot in (fetch, panda):
        ex = execute(robot, hold(robot.home), None, 0.01, controller=zero_gains(robot.nq),
                     friction=Friction.none(robot), v0=np.full(robot.nq, 0.5))
        KE = np.array([energy(robot, q, v, potential=False) for q, v in zip(ex.q[::10], ex.v[::10])])
        assert np.abs(KE - KE[0]).max() / KE[0] < 4e-3, robot.name


def test_holds_still_under_gravity_compensation(fetch, panda):
    """Constant plan, ideal plant: the arm does not drift (< 1e-6 rad over 1 s), at home and elsewhere;
    the same with the default friction (it vanishes at rest)."""
    rng = np.random.default_rng(1)
    for robot in (fetch, panda):
        lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
        up = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
        for q in (robot.home, rng.uniform(lo, up)):
            for fr in (Friction.none(robot), None):
                ex = execute(robot, hold(q), None, 0.01, friction=fr)
                assert ex.t[-1] == pytest.approx(1.0)
                assert np.abs(ex.q - q).max() < 1e-6, robot.name
                assert not ex.saturated


def _closed_loop_radius(robot, ctrl, q, dt, fr):
    """Spectral radius of the linearised closed loop (plant step + controller) about rest at q."""
    model, data = robot.model, robot.model.createData()
    Minv = pin.computeMinverse(model, data, robot.to_pinocchio(q))
    Minv = np.triu(Minv) + np.triu(Minv, 1).T
    n, I = robot.nq, np.eye(robot.nq)
    Dk = fr.damping + fr.coulomb / fr.v_eps
    S = np.linalg.solve(I + dt * Minv * Dk, dt * Minv)       # dv = S (tau - Dk v)
    Aq = -S * ctrl.kp                                        # dv/dq
    Av = I - S * (ctrl.kd + Dk)                              # v+/dv
    A = np.block([[I + dt * Aq, dt * Av], [Aq, Av]])
    return np.max(np.abs(np.linalg.eigvals(A)))


def test_default_gains_are_stable_with_margin(fetch, panda):
    """At home and 1 ms, the coupled linearised loop (gains after the caps) is stable, with the ideal
    plant and with the default friction, and still is with kp and kd both doubled."""
    for robot in (fetch, panda):
        ctrl = TrackingController.for_robot(robot, dt=1e-3)
        kp, kd = ctrl.gains_at(robot, robot.home, 1e-3)
        assert np.all(kp > 0) and np.all(kd > 0) and np.all(kp <= ctrl.kp) and np.all(kd <= ctrl.kd)
        for fr in (Friction.none(robot), Friction.default(robot)):
            for scale in (1.0, 2.0):
                gains = TrackingController(scale * kp, scale * kd, ctrl.gamma)
                assert _closed_loop_radius(robot, gains, robot.home, 1e-3, fr) < 1.0, (robot.name, scale)
        np.testing.assert_allclose(ctrl.gamma, AdaptGains.for_robot(robot).gamma)


def test_caps_bound_the_explicit_feedback(panda):
    """kd(q), kp(q) after the caps keep dt lambda_max(M^-1 K_d) <= kappa_d * 2 and dt^2 lambda_max(M^-1 K_p)
    <= kappa_p * 2 wherever at most pairs of joints couple strongly; checked on Panda with joints 1 and 3
    coaxial (q2 = 0), where the gains sized at home are unstable."""
    robot, dt = panda, 1e-3
    ctrl = TrackingController.for_robot(robot, dt=dt)
    q = robot.home.copy()
    q[1] = 0.0
    model, data = robot.model, robot.model.createData()
    Minv = pin.computeMinverse(model, data, robot.to_pinocchio(q))
    Minv = np.triu(Minv) + np.triu(Minv, 1).T
    lam = lambda K: np.max(np.abs(np.linalg.eigvals(Minv @ np.diag(K))))
    assert dt * lam(ctrl.kd) > 2.0                               # uncapped: beyond the explicit limit
    kp, kd = ctrl.gains_at(robot, q, dt)
    assert dt * lam(kd) <= 2 * ctrl.kappa_d and dt**2 * lam(kp) <= 2 * ctrl.kappa_p
    assert _closed_loop_radius(robot, TrackingController(kp, kd, ctrl.gamma), q, dt, Friction.none(robot)) < 1.0


def test_lambda_part_is_the_papers_law(fetch):
    """With kp = kd = 0 and no gravity term, the command is exactly AdaptiveLaw(x_plan - q), step by step."""
    robot = fetch
    gamma = AdaptGains.for_robot(robot).gamma
    ctrl = TrackingController(np.zeros(7), np.zeros(7), gamma, gravity=False)
    xs, us = min_jerk(robot.home, robot.home + 0.2, 0.5, 0.01)
    ex = execute(robot, xs, us, 0.01, controller=ctrl, friction=Friction.none(robot))
    law = AdaptiveLaw(gamma, ex.dt)
    ref = np.array([law(ex.q_plan[k] - ex.q[k]) for k in range(ex.tau_motor.shape[0])])
    assert np.abs(ref).max() > 1e-3
    np.testing.assert_allclose(ex.tau_motor, np.clip(ref, -robot.effort_limit, robot.effort_limit),
                               rtol=1e-10, atol=1e-13)


# -- tracking -----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name, bound", [("fetch", 0.01), ("panda", 0.002)])
def test_tracks_min_jerk_plan_with_friction(name, bound, fetch, panda):
    """Min-jerk home -> home + 0.3 rad (every joint) over 3 s, dt_plan = 0.01, default friction and gains.
    Measured: max tracking error 7.4e-3 rad on Fetch (wrist roll, whose URDF damping of 5 N m s/rad is
    unmodelled) and 1.2e-3 rad on Panda; at T: 5e-4 and 4e-4 rad; after 1 s of settling < 1e-6 rad."""
    robot = fetch if name == "fetch" else panda
    xs, us = min_jerk(robot.home, robot.home + 0.3, 3.0, 0.01)
    ex = execute(robot, xs, us, 0.01, extra_time=1.0)
    assert isinstance(ex, Execution)
    K = 4000
    assert ex.q.shape == (K + 1, 7) and ex.v.shape == (K + 1, 7) and ex.ee.shape == (K + 1, 3)
    assert ex.tau.shape == (K, 7) and ex.t.shape == (K + 1,)
    iT = 3000
    assert np.abs(ex.tracking_error[: iT + 1]).max() < bound
    assert np.abs(ex.tracking_error[iT]).max() < 1e-3
    assert ex.final_tracking_error < 1e-6
    assert not ex.saturated
    p_goal = np.array(robot.fk()(xs[-1])[0]).ravel()
    assert ex.ee_error(p_goal) < 1e-6
    # the end effector is the FK of the executed q
    for k in (0, 1234, K):
        np.testing.assert_allclose(ex.ee[k], np.array(robot.fk()(ex.q[k])[0]).ravel(), atol=1e-12)


def test_reference_interpolation_and_hold(fetch):
    xs, us = min_jerk(fetch.home, fetch.home + 0.3, 0.5, 0.05)     # 10 intervals of 50 ms
    ex = execute(fetch, xs, us, 0.05, extra_time=0.2)
    tp = 0.05 * np.arange(xs.shape[0])
    for j in range(7):
        np.testing.assert_allclose(ex.q_plan[:, j], np.interp(ex.t, tp, xs[:, j]), atol=1e-12)
    after = ex.t > 0.5 + 1e-9
    assert after.sum() == 200
    np.testing.assert_allclose(ex.q_plan[after], np.broadcast_to(xs[-1], (200, 7)))
    assert np.all(ex.v_plan[after] == 0.0)
    np.testing.assert_allclose(ex.v_plan[25], us[0])                 # t = 25 ms lies in interval 0
    np.testing.assert_allclose(ex.v_plan[75], us[1])


def test_noise_is_seeded(fetch):
    xs, us = min_jerk(fetch.home, fetch.home + 0.1, 0.3, 0.01)
    a = execute(fetch, xs, us, 0.01, noise=(1e-4, 1e-3), seed=3)
    b = execute(fetch, xs, us, 0.01, noise=(1e-4, 1e-3), seed=3)
    c = execute(fetch, xs, us, 0.01, noise=(1e-4, 1e-3), seed=4)
    np.testing.assert_array_equal(a.q, b.q)
    assert np.abs(a.q - c.q).max() > 0


# -- saturation ----------------------------------------------------------------------------------------------

def test_effort_saturation_is_respected(fetch, panda):
    """A 0.5 rad jump of the plan on every joint within its first 10 ms (kp 0.5 = 10x the effort limit):
    the command saturates, the motor torque never exceeds the limit, and the applied torque differs from
    it only by the damping and friction."""
    for robot in (fetch, panda):
        xs = hold(robot.home + 0.5, 51)
        xs[0] = robot.home
        ex = execute(robot, xs, None, 0.01)
        lim = robot.effort_limit
        assert ex.saturated and ex.saturated_steps[0]
        assert np.all(np.abs(ex.tau_motor) <= lim * (1 + 1e-12))
        assert np.any(np.isclose(np.abs(ex.tau_motor), lim))
        # the friction is implicit (evaluated at v_{k+1}), bounded by its Coulomb level, even in this violent
        # transient (velocity changes across the tanh within one step: the Newton branch is used)
        fr = ex.friction
        friction = ex.tau_motor - fr.damping * ex.v[1:] - ex.tau
        np.testing.assert_allclose(friction, fr.coulomb * np.tanh(ex.v[1:] / fr.v_eps), rtol=0,
                                   atol=1e-3 * fr.coulomb.max() + 1e-9)
        assert np.all(np.abs(friction) <= fr.coulomb * (1 + 1e-3) + 1e-9)
        assert ex.info["newton_steps"] > 0
        ideal = execute(robot, xs, None, 0.01, friction=Friction.none(robot))
        np.testing.assert_array_equal(ideal.tau, ideal.tau_motor)
        assert np.all(np.abs(ideal.tau) <= lim * (1 + 1e-12))


# -- metrics -------------------------------------------------------------------------------------------------

def test_drive_velocity_limit_is_what_the_drive_follows(fetch):
    # Fetch's shoulder pan: 33.8 N m against up to 5.4 kg m^2 about its axis, 6.2 rad/s^2; the
    # shoulder lift holds up to 59 N m of gravity of its 131.8 N m; the upper arm roll and the elbow
    # flex are bounded by what their accelerations ask of the pan (up to 1.62 and 1.97 kg m^2)
    a = drive_acceleration(fetch)
    np.testing.assert_allclose(a[:4], [33.82 / 5.447, (131.76 - 59.2) / 3.846, 33.82 / 1.619, 33.82 / 1.973],
                               rtol=0.01)
    v = drive_velocity_limit(fetch, 0.05)
    np.testing.assert_allclose(v[:4], 0.05 * a[:4])
    np.testing.assert_array_equal(v[4:], fetch.velocity_limit[4:])  # a_j 0.05 s above the URDF limit
    np.testing.assert_array_equal(drive_velocity_limit(fetch, 10.0), fetch.velocity_limit)
    # a kinematic plan that steps the pan to +v and reverses it to -v within a stage, the arm stretched
    # out: at the URDF limit the drive saturates and the executed pan falls 0.5 rad behind; at the
    # drive's limit it stays within 0.03 rad
    lags = []
    for vmax in (fetch.velocity_limit[0], v[0]):
        us = np.zeros((100, 7))
        us[:30, 0], us[30:60, 0] = vmax, -vmax
        xs = np.vstack([np.zeros(7), np.cumsum(0.01 * us, axis=0)])
        lags.append(np.max(np.abs(execute(fetch, xs, us, 0.01).tracking_error[:, 0])))
    assert lags[0] > 0.3 and lags[1] < 0.035, lags
    with pytest.raises(ValueError, match="reach_time must be positive"):
        drive_velocity_limit(fetch, 0.0)
    with pytest.raises(ValueError, match="samples must be a positive integer"):
        drive_acceleration(fetch, samples=0)


def test_metrics(fetch):
    xs, us = min_jerk(fetch.home, fetch.home + 0.3, 1.0, 0.01)
    ex = execute(fetch, xs, us, 0.01, extra_time=0.5)
    goal = np.array(fetch.fk()(xs[-1])[0]).ravel()
    d = np.linalg.norm(ex.ee - goal, axis=1)
    assert ex.ee_error(goal) == pytest.approx(d[-1])
    assert ex.rmse_ee(goal) == pytest.approx(np.sqrt(np.mean(d**2)))
    assert ex.max_tracking_error == pytest.approx(np.abs(ex.q_plan - ex.q).max())
    # windows: the whole motion is inside [home - 1, home + 1]; joint 0 ends at home + 0.3 > home + 0.1
    assert ex.window_violation(fetch.home - 1, fetch.home + 1) == 0.0
    upper = np.full(7, np.inf)
    upper[0] = fetch.home[0] + 0.1
    assert ex.window_violation(-np.inf, upper) == pytest.approx(ex.q[:, 0].max() - upper[0])
    assert ex.window_violation(fetch.lower, fetch.upper) >= 0.0
    with pytest.raises(ValueError, match="goal"):
        ex.ee_error([1.0, 2.0])


# -- bad input ------------------------------------------------------------------------------------------------

def test_bad_input(fetch):
    xs, us = min_jerk(fetch.home, fetch.home + 0.1, 0.1, 0.01)
    nan_xs = xs.copy()
    nan_xs[3, 2] = np.nan
    nan_us = us.copy()
    nan_us[1, 0] = np.nan
    cases = [
        (dict(xs_plan=nan_xs), "xs_plan"),
        (dict(us_plan=nan_us), "us_plan"),
        (dict(xs_plan=xs[:, :6]), "xs_plan"),
        (dict(xs_plan=xs[0]), "xs_plan"),
        (dict(xs_plan=xs[:1]), "xs_plan"),
        (dict(us_plan=us[:-1]), "us_plan"),
        (dict(us_plan=us[:, :5]), "us_plan"),
        (dict(dt_plan=0.0), "dt_plan"),
        (dict(dt_plan=-0.01), "dt_plan"),
        (dict(dt_plan=np.nan), "dt_plan"),
        (dict(dt_sim=0.0), "dt_sim"),
        (dict(dt_sim=-1e-3), "dt_sim"),
        (dict(extra_time=-1.0), "extra_time"),
        (dict(friction=-0.1), "friction"),
        (dict(noise=-1.0), "noise"),
        (dict(v0=np.zeros(3)), "v0"),
        (dict(controller=TrackingController(np.full(7, np.nan), np.zeros(7), np.zeros(7))), "controller.kp"),
        (dict(controller=TrackingController(np.zeros(7), -np.ones(7), np.zeros(7))), "controller.kd"),
        (dict(friction=Friction(np.zeros(7), np.zeros(7), v_eps=0.0)), "friction.v_eps"),
    ]
    base = dict(xs_plan=xs, us_plan=us, dt_plan=0.01)
    for change, field in cases:
        kw = {**base, **change}
        args = (kw.pop("xs_plan"), kw.pop("us_plan"), kw.pop("dt_plan"))
        with pytest.raises(ValueError, match=field.replace(".", r"\.")):
            execute(fetch, *args, **kw)
