"""The primal-dual active-set step and its secant junction search (toolkit.planner.active_set).

One clearance row over stages 0..30 (stage 0 is x_0, never active), boundary 0, tolerance 1e-6.
Expected moves are worked out by hand from the secant through two samples (position, lam_a).
"""

import numpy as np

from toolkit.planner.active_set import update_active

N1, TOL, TAU = 31, np.array([1e-6]), 1e-9
BOUND = np.zeros(1)


def column(first, last):
    a = np.zeros((N1, 1), dtype=bool)
    a[first:last + 1, 0] = True
    return a


def holding(active, value=1e-3):
    """Multipliers that hold (positive) on the active rows."""
    return np.where(active, value, 0.0)


def clear():
    """Predicted clearances: every row stays clear."""
    return np.full((N1, 1), 1.0)


def step(active, lam, predicted, samples=(), violated=None):
    violated = np.zeros_like(active) if violated is None else violated
    return update_active(active, lam, predicted, BOUND, TOL, TAU, violated, list(samples))


def test_settled_rows_stay():
    active = column(10, 30)
    new, samples = step(active, holding(active), clear())
    assert np.array_equal(new, active) and samples == []


def test_plain_step_without_samples_releases_the_pulling_row_and_adds_crossings():
    active = column(10, 30)
    lam = holding(active)
    lam[10, 0] = -0.02  # the arc is too long at its start
    predicted = clear()
    predicted[3:6, 0] = -0.01  # an unrelated crossing run away from the arc
    new, samples = step(active, lam, predicted)
    expected = column(11, 30)
    expected[3:6, 0] = True
    assert np.array_equal(new, expected)
    assert samples == [(0, 1, 11, 10, -0.02)]  # the junction is now at 11, it was at 10 with lam -0.02


def test_secant_release_lands_on_the_root():
    # samples: the start junction was at 6 with lam -0.02; now at 10 with lam -0.01: the line through
    # them has its root at 14, so rows 10..13 go in one step
    active = column(10, 30)
    lam = holding(active)
    lam[10, 0] = -0.01
    new, samples = step(active, lam, clear(), samples=[(0, 1, 10, 6, -0.02)])
    assert np.array_equal(new, column(14, 30))
    assert samples == [(0, 1, 14, 10, -0.01)]


def test_secant_addition_keeps_only_the_rows_nearest_the_arc():
    # the junction moved from 16 (lam -0.008, too early) to 20, which is too late: rows 12..19 are
    # predicted to cross and lam_20 = +0.004. Root of the line: 20 - 0.004 / 0.003 = 18.67, so only
    # row 19 is added (round(1.33) = 1); plain PDAS would have added all eight
    active = column(20, 30)
    lam = holding(active)
    lam[20, 0] = 0.004
    predicted = clear()
    predicted[12:20, 0] = -0.01
    new, samples = step(active, lam, predicted, samples=[(0, 1, 20, 16, -0.008)])
    assert np.array_equal(new, column(19, 30))
    assert samples == [(0, 1, 19, 20, 0.004)]
    plain, _ = step(active, lam, predicted)
    assert np.array_equal(plain, column(12, 30))


def test_arc_end_junction_moves_inward_from_the_end():
    # an arc 5..20 too long at its end: samples (end junction, inward = -1) from 24 with lam -0.008,
    # now at 20 with lam -0.004: slope = 0.001 per stage toward the end, root at 16, rows 17..20 go
    active = column(5, 20)
    lam = holding(active)
    lam[20, 0] = -0.004
    new, samples = step(active, lam, clear(), samples=[(0, -1, 20, 24, -0.008)])
    assert np.array_equal(new, column(5, 16))
    assert samples == [(0, -1, 16, 20, -0.004)]


def test_samples_of_another_junction_are_not_used():
    active = column(10, 30)
    lam = holding(active)
    lam[10, 0] = -0.01
    for other in [(0, -1, 10, 6, -0.02), (0, 1, 12, 6, -0.02)]:  # other direction; other position
        new, _ = step(active, lam, clear(), samples=[other])
        assert np.array_equal(new, column(11, 30))


def test_violated_rows_are_never_released():
    active = column(10, 30)
    lam = holding(active)
    lam[10:14, 0] = -0.01
    violated = column(10, 12)
    new, _ = step(active, lam, clear(), samples=[(0, 1, 10, 6, -0.03)], violated=violated)
    expected = column(10, 30)
    expected[13, 0] = False  # the pulling row that is not violated goes; the violated ones stay
    assert np.array_equal(new, expected)


def test_a_slope_of_the_wrong_sign_falls_back_to_the_plain_step():
    # lam decreasing along the arc start contradicts the model: no secant move
    active = column(10, 30)
    lam = holding(active)
    lam[10, 0] = -0.02
    new, _ = step(active, lam, clear(), samples=[(0, 1, 10, 6, -0.01)])
    assert np.array_equal(new, column(11, 30))
