"""The Adapt path (docs/method.md, 'The initial paths'): the law's structure, the exact kinematic consistency of the
path, a hand-computed start, and convergence toward the IK joint goal within T = 5 s."""

import numpy as np
import pytest

from toolkit import Robot
from toolkit.planner.adapt import AdaptGains, AdaptiveLaw, adapt_path, lam, law
from toolkit.planner.ik import solve_ik

FETCH_GOAL = np.array([0.81, -0.05, 0.80])
PANDA_GOAL = np.array([0.45, -0.35, 0.35])


@pytest.fixture(scope="module")
def fetch():
    return Robot.load("fetch")


@pytest.fixture(scope="module")
def fetch_goal(fetch):
    return solve_ik(fetch, FETCH_GOAL, fetch.home).q


def _ee(robot, q):
    return np.array(robot.fk()(q)[0]).ravel()


# -- the law -------------------------------------------------------------------------------------------

def test_lambda_structure():
    rng = np.random.default_rng(0)
    e, ed, I = rng.normal(size=(3, 50))
    np.testing.assert_allclose(lam(e, ed, I), e**3 + e * ed**2 + e * I**2, rtol=1e-14)
    np.testing.assert_allclose(lam(e, 0.0, 0.0), e**3, rtol=1e-15, atol=0)  # edot = I = 0
    np.testing.assert_array_equal(lam(-e, ed, I), -lam(e, ed, I))          # odd in e
    np.testing.assert_array_equal(lam(-e, -ed, -I), -lam(e, ed, I))
    assert np.all(np.sign(lam(e, ed, I)) == np.sign(e))                    # every term has the sign of e
    assert lam(np.array([0.0]), 3.0, 4.0)[0] == 0.0


def test_law_difference_integral_and_saturation():
    e, e_prev, I, dt = np.array([0.5, -0.2]), np.array([0.6, -0.1]), np.array([0.3, 0.1]), 0.01
    gamma = np.array([2.0, 3.0])
    ed = (e - e_prev) / dt
    np.testing.assert_allclose(law(e, e_prev, I, dt, gamma), gamma * (e**3 + e * ed**2 + e * I**2), rtol=1e-14)
    sat = law(e, e_prev, I, dt, gamma, tau_max=np.array([1.0, 1e9]))
    assert sat[0] == 1.0 and sat[1] == pytest.approx(gamma[1] * lam(e, ed, I)[1])
    # stateful form: edot_0 = 0, and the integral includes the current step
    ctrl = AdaptiveLaw(gamma, dt)
    np.testing.assert_allclose(ctrl(e), gamma * (e**3 + e * (e * dt) ** 2), rtol=1e-14)
    e1 = np.array([0.4, -0.25])
    np.testing.assert_allclose(ctrl(e1), law(e1, e, (e + e1) * dt, dt, gamma), rtol=1e-14)
    ctrl.reset()
    np.testing.assert_allclose(ctrl(e1), gamma * (e1**3 + e1 * (e1 * dt) ** 2), rtol=1e-14)


# -- the path ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("dt", [1e-2, 1e-3])
@pytest.mark.parametrize("velocity_limit", [None, True])
def test_kinematic_consistency(fetch, fetch_goal, dt, velocity_limit):
    path = adapt_path(fetch, fetch.home, fetch_goal, T=5.0, dt=dt, velocity_limit=velocity_limit)
    N = int(round(5.0 / dt))
    assert path.xs.shape == (N + 1, fetch.nq) and path.us.shape == (N, fetch.nq) and path.tau.shape == (N, fetch.nq)
    np.testing.assert_array_equal(path.xs[0], fetch.home)
    assert np.max(np.abs(path.xs[1:] - (path.xs[:-1] + dt * path.us))) <= 1e-12
    assert np.max(np.abs(np.diff(path.xs, axis=0) / dt - path.us)) <= 1e-9
    assert np.all(np.abs(path.tau) <= fetch.effort_limit)
    if velocity_limit:
        assert np.all(np.abs(path.us) <= fetch.velocity_limit)


def test_first_two_steps_by_hand(fetch):
    """Per joint, with plain floats: e_{-1} = e_0, I includes the current step, semi-implicit Euler from rest."""
    dt = 0.01
    x0 = np.array([0.1, -0.2, 0.3, 0.4, -0.5, 0.6, -0.7])
    goal = x0 + np.array([0.8, -0.6, 0.4, 0.3, -0.2, 0.1, 0.05])
    gains = AdaptGains(gamma=np.array([10.0, 20, 30, 40, 5, 6, 7]), m_hat=np.array([2.0, 1.5, 1, 0.9, 0.4, 0.3, 0.2]),
                       d_hat=np.array([5.0, 4, 3, 2, 1, 1, 1]))
    tau_max = np.array([1.0, 100, 100, 100, 100, 100, 100])               # joint 0 saturates
    path = adapt_path(fetch, x0, goal, T=2 * dt, dt=dt, gains=gains, tau_max=tau_max)
    for j in range(7):
        g, m, d, tm = gains.gamma[j], gains.m_hat[j], gains.d_hat[j], tau_max[j]
        # step 0: edot = 0, I = e0 dt
        e0 = goal[j] - x0[j]
        tau0 = max(-tm, min(tm, g * (e0**3 + e0 * (e0 * dt) ** 2)))
        v1 = (dt / m) * tau0
        x1 = x0[j] + dt * v1
        # step 1: edot = (e1 - e0)/dt = -v1, I = (e0 + e1) dt
        e1 = goal[j] - x1
        ed1 = (e1 - e0) / dt
        I1 = (e0 + e1) * dt
        tau1 = max(-tm, min(tm, g * (e1**3 + e1 * ed1**2 + e1 * I1**2)))
        v2 = (1 - dt * d / m) * v1 + (dt / m) * tau1
        x2 = x1 + dt * v2
        assert path.tau[0, j] == pytest.approx(tau0, rel=1e-13)
        assert path.tau[1, j] == pytest.approx(tau1, rel=1e-13)
        np.testing.assert_allclose(path.us[:, j], [v1, v2], rtol=1e-13)
        np.testing.assert_allclose(path.xs[:, j], [x0[j], x1, x2], rtol=1e-13)
    assert path.tau[0, 0] == 1.0


def test_path_equals_the_law_class_on_the_model(fetch, fetch_goal):
    dt, N = 1e-2, 200
    path = adapt_path(fetch, fetch.home, fetch_goal, T=N * dt, dt=dt)
    g = path.gains
    ctrl = AdaptiveLaw(g.gamma, dt, fetch.effort_limit)
    x, v = fetch.home.copy(), np.zeros(fetch.nq)
    for i in range(N):
        v = (1 - dt * g.d_hat / g.m_hat) * v + dt / g.m_hat * ctrl(fetch_goal - x)
        x = x + dt * v
        np.testing.assert_allclose(path.xs[i + 1], x, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("dt", [1e-2, 1e-3])
def test_fetch_path_reaches_the_joint_goal(fetch, fetch_goal, dt):
    path = adapt_path(fetch, fetch.home, fetch_goal, T=5.0, dt=dt)
    # measured 0.030 rad (forearm roll: it starts 0.066 rad from its goal, the slow cubic regime) and 0.010 m
    assert np.max(np.abs(path.final_error)) < 0.05
    assert np.linalg.norm(_ee(fetch, path.xs[-1]) - FETCH_GOAL) < 0.03
    # it really moved: the largest initial joint error was reduced at least tenfold
    e0 = fetch_goal - fetch.home
    k = np.argmax(np.abs(e0))
    assert abs(path.final_error[k]) < 0.1 * abs(e0[k])


def test_panda_path_reaches_the_joint_goal():
    panda = Robot.load("panda")
    goal = solve_ik(panda, PANDA_GOAL, panda.home).q
    path = adapt_path(panda, panda.home, goal, T=5.0, dt=1e-2)
    assert np.max(np.abs(path.final_error)) < 0.05                        # measured 0.020 rad
    assert np.linalg.norm(_ee(panda, path.xs[-1]) - PANDA_GOAL) < 0.03    # measured 0.016 m


def test_default_gains_are_stable_and_positive(fetch):
    g = AdaptGains.for_robot(fetch)
    assert np.all(g.gamma > 0) and np.all(g.m_hat > 0) and np.all(g.d_hat >= fetch.damping)
    assert np.all(g.d_hat / g.m_hat * 1e-2 <= 0.5 + 1e-12)               # 1 - dt d/m in [0.5, 1) at dt = 10 ms
    M = np.diag(np.array(fetch.mass_matrix()(fetch.home)))
    assert np.all(g.m_hat >= M)


def test_bad_inputs(fetch, fetch_goal):
    with pytest.raises(ValueError, match="x_goal"):
        adapt_path(fetch, fetch.home, np.full(7, np.nan))
    with pytest.raises(ValueError, match="x0"):
        adapt_path(fetch, np.zeros(6), fetch_goal)
    with pytest.raises(ValueError, match="multiple of dt"):
        adapt_path(fetch, fetch.home, fetch_goal, T=1.0005, dt=1e-3)
    stiff = AdaptGains(gamma=np.ones(7), m_hat=np.full(7, 1e-3), d_hat=np.ones(7))
    with pytest.raises(ValueError, match="unstable"):
        adapt_path(fetch, fetch.home, fetch_goal, T=1.0, dt=1e-2, gains=stiff)
    with pytest.raises(ValueError, match="gains.m_hat"):
        adapt_path(fetch, fetch.home, fetch_goal, gains=AdaptGains(np.ones(7), np.zeros(7), np.ones(7)))
