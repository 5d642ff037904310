"""numpy's ``linspace`` and ``geomspace`` for the renderer's per-frame use, without their
argument handling.

A frame samples a few short ranges (guard-rail stations, tunnel shadows); on arrays of 8-40
elements ``np.linspace``'s conversions cost several times its arithmetic. These functions do
that arithmetic, in the order ``np.linspace`` does it for two float scalars (``arange(num)``
times ``(stop - start) / (num - 1)``, plus ``start``, the last element set to ``stop``), so
they return the same numbers (tests/sim/test_render_helpers.py compares them on random intervals).
"""

from __future__ import annotations

import numpy as np

__all__ = ["linspace", "geomspace", "scalar"]


def linspace(start: float, stop: float, num: int) -> np.ndarray:
    """``np.linspace(start, stop, num)`` for float scalars and ``num >= 2``."""
    div = num - 1
    delta = stop - start
    step = delta / div
    y = np.arange(num, dtype=np.float64)
    if step == 0:  # np.linspace's path for steps that underflow (denormal deltas)
        y /= div
        y *= delta
    else:
        y *= step
    y += start
    y[-1] = stop
    return y


def geomspace(start: float, stop: float, num: int) -> np.ndarray:
    """``np.geomspace(start, stop, num)`` for positive floats and ``num >= 2``: the powers of
    ten of the evenly spaced logarithms, the ends set to ``start`` and ``stop`` exactly, as
    np.geomspace does."""
    out = np.power(10.0, linspace(np.log10(start), np.log10(stop), num))
    out[0], out[-1] = start, stop
    return out


def scalar(value: float) -> np.ndarray:
    """``value`` as a 0-d float64 array, for arithmetic with float64 arrays.

    numpy handles a Python float in an array operation as a "weak" scalar, and the
    conversion costs about 0.2 us per operation (here, a third of an operation on a few
    dozen numbers); a 0-d float64 array gives the same float64 result with the same IEEE
    arithmetic, without it. Only for float64 arrays: with a float32 array a 0-d float64
    would promote the result to float64.
    """
    return np.array(value, dtype=np.float64)
