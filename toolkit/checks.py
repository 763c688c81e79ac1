"""Input checks shared by the modules: each error names the offending field and value."""

from __future__ import annotations

import math

import numpy as np


def array(value, shape, name: str) -> np.ndarray:
    """A finite float array of ``shape`` (a copy)."""
    shape = tuple(shape)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of numbers of shape {shape}, got {value!r}") from None
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got shape {arr.shape}")
    bad = np.argwhere(~np.isfinite(arr))
    if len(bad):
        where = tuple(int(k) for k in bad[0])
        raise ValueError(f"{name} has non-finite entries ({len(bad)}), the first at index "
                         f"{where[0] if len(where) == 1 else where}: {arr[where]}")
    return arr.copy()


def vector(value, size: int, name: str, broadcast: bool = False) -> np.ndarray:
    """A finite float vector of ``size`` entries (a copy); a scalar is broadcast if ``broadcast``;
    (size, 1) and (1, size) arrays are flattened."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of {size} numbers, got {value!r}") from None
    if broadcast and arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape in ((size, 1), (1, size)):
        arr = arr.reshape(size)
    return array(arr, (size,), name)


def positive(value, name: str, allow_zero: bool = False) -> float:
    """A finite number > 0 (>= 0 with ``allow_zero``)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'non-negative' if allow_zero else 'positive'} and finite, got {value!r}")
    return x


def is_integer(value) -> bool:
    """An int (Python or NumPy), not a bool: options and counts, where 2.0 or True is a mistake."""
    return not isinstance(value, bool) and isinstance(value, (int, np.integer))


def is_number(value) -> bool:
    """A finite real number (int, float or NumPy), not a bool and not a string."""
    return not isinstance(value, bool) and isinstance(value, (int, float, np.number)) and math.isfinite(value)


def joint_windows(robot, joint_limits: dict) -> tuple[np.ndarray, np.ndarray]:
    """The model's limits tightened by ``joint_limits`` ({joint name: (lower, upper)}): each window a
    pair of numbers, lower < upper, of a planned joint, intersecting the model's limits."""
    lower, upper = robot.lower.copy(), robot.upper.copy()
    for name, window in joint_limits.items():
        if name not in robot.joint_names:
            raise ValueError(f"unknown joint {name!r} in joint_limits; planned joints are: "
                             f"{', '.join(robot.joint_names)}")
        try:
            lo, hi = (float(w) for w in window)
        except (TypeError, ValueError):
            raise ValueError(f"joint_limits[{name!r}] must be a pair (lower, upper), got {window!r}") from None
        if math.isnan(lo) or math.isnan(hi):
            raise ValueError(f"joint_limits[{name!r}] = ({lo}, {hi}) contains NaN")
        if lo >= hi:
            raise ValueError(f"joint_limits[{name!r}] = ({lo}, {hi}) is inverted or empty: lower must be < upper")
        k = robot.joint_names.index(name)
        new_lo, new_hi = max(lo, lower[k]), min(hi, upper[k])
        if new_lo >= new_hi:
            raise ValueError(f"joint_limits[{name!r}] = ({lo}, {hi}) does not intersect the model's limits "
                             f"[{lower[k]:g}, {upper[k]:g}]: the window is empty")
        lower[k], upper[k] = new_lo, new_hi
    return lower, upper


def horizon(T, dt) -> tuple[float, float, int]:
    """(T, dt, N = T / dt): both positive seconds, T a whole multiple of dt."""
    T, dt = float(T), float(dt)
    if not math.isfinite(dt) or dt <= 0:
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    if not math.isfinite(T) or T <= 0:
        raise ValueError(f"T must be a positive number of seconds, got {T}")
    N = round(T / dt)
    if N < 1 or abs(N * dt - T) > 1e-9 * max(1.0, T):
        raise ValueError(f"T = {T} s is not a multiple of dt = {dt} s (T/dt = {T / dt:.6g})")
    return T, dt, N


ROTATION_TOL = 1e-9
"""R^T R = I to this (numpy.allclose's atol) for a rotation matrix; the exported package checks the same."""


def rotation(value, name: str) -> np.ndarray:
    """A 3x3 rotation matrix (R^T R = I to ROTATION_TOL, det R = +1), a copy."""
    R = array(value, (3, 3), name)
    if not (np.allclose(R.T @ R, np.eye(3), atol=ROTATION_TOL) and np.linalg.det(R) > 0):
        raise ValueError(f"{name} must be a rotation matrix (R^T R = I to {ROTATION_TOL:g}, det R = +1), "
                         f"got {np.round(R, 6).tolist()}")
    return R


def param_defaults(params: dict | None) -> dict:
    """Named runtime parameters' defaults as flat float vectors (a number is a vector of one)."""
    out = {}
    for k, v in (params or {}).items():
        try:
            out[str(k)] = np.atleast_1d(np.asarray(v, float)).ravel().copy()
        except (TypeError, ValueError):
            raise ValueError(f"parameter {k!r} must be a number or an array of numbers, got {v!r}") from None
    return out
