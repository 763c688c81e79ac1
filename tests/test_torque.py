"""Torque-level problems (x = (q, v), u = tau): the NumPy planner against Ipopt on the same statement."""

import numpy as np
import pytest

from toolkit.methods import plan
from toolkit.problem.registry import load_problem
from toolkit.reference import solve_ipopt


@pytest.fixture(scope="module")
def solved():
    pb = load_problem("panda_torque", T=0.5, dt=0.02)
    r = plan(pb, "optimal-adapt", backend="python")
    return pb, r, solve_ipopt(r.problem, warm_start=r.reference)


def test_panda_torque_matches_ipopt(solved):
    pb, r, ip = solved
    assert (pb.nx, pb.nu) == (14, 7)
    assert r.status == "converged" and ip.status == "converged"
    assert abs(r.cost - ip.cost) <= 1e-6 * abs(ip.cost)
    # the semi-implicit step through the toolkit's ABA holds along the plan
    x_next = np.array(pb.dynamics.map(pb.N)(r.xs[:-1].T, r.us.T)).T
    assert np.max(np.abs(x_next - r.xs[1:])) < 1e-12 and np.array_equal(r.xs[0], pb.x0)


def test_same_cost_as_crocoddyl_on_the_plan(solved):
    croc = pytest.importorskip("crocoddyl", reason="crocoddyl is in the bench extra only")
    from toolkit import bench_crocoddyl

    pb, r, _ = solved
    problem = bench_crocoddyl.make_problem(pb.N, pb.dt, pb.q0, pb.params["goal"])
    assert croc is not None
    assert abs(bench_crocoddyl.cost_of(problem, r.xs, r.us) - r.cost) <= 1e-9 * r.cost
