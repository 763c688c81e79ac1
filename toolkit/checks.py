"""Input checks shared by the modules: each error names the offending field and value."""

from __future__ import annotations

import math

import numpy as np


def vector(value, size: int, name: str, broadcast: bool = False) -> np.ndarray:
    """A finite float vector of ``size`` entries (a copy); a scalar is broadcast if ``broadcast``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of {size} numbers, got {value!r}") from None
    if broadcast and arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape not in ((size,), (size, 1), (1, size)):
        raise ValueError(f"{name} must have shape ({size},), got shape {arr.shape}")
    arr = arr.reshape(size).copy()
    if not np.all(np.isfinite(arr)):
        bad = [k for k in range(size) if not np.isfinite(arr[k])]
        raise ValueError(f"{name} has non-finite entries at index {bad}: {arr.tolist()}")
    return arr


def positive(value, name: str, allow_zero: bool = False) -> float:
    """A finite number > 0 (>= 0 with ``allow_zero``)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'non-negative' if allow_zero else 'positive'} and finite, got {value!r}")
    return x
