"""Time as it enters the runtime: finite, on one clock, never from the future.

Every watchdog in the safety layer is an age, ``now - t``. A NaN ``t`` makes every comparison
false, and a ``t`` from the future makes the age negative; a check written as
``age > timeout`` then passes for ever, and a frame stamped an hour ahead makes every later
frame look out of order. So each timestamp is checked where it enters (camera frames in the
aligner, CAN frames in the validator, offsets in the loaders), and ages are computed here, so
that anything non-finite or ahead of the clock reads as "too old", never as "fresh".
"""

from __future__ import annotations

import math

from .errors import ConfigError

__all__ = ["MAX_FUTURE_S", "MAX_CLOCK_OFFSET_S", "age_s", "is_future", "check_clock_offset"]

# Capture and receive times on one host share one clock to microseconds; a calibrated camera
# offset is good to a few milliseconds. 50 ms ahead of now is the most a sound input can be.
MAX_FUTURE_S = 0.050
# A camera-to-CAN offset beyond this is a unit mistake (ms for s) or a clock that was never
# synchronised; either way the frames cannot be aligned with the vehicle state.
MAX_CLOCK_OFFSET_S = 10.0


def age_s(now: float, t: float | None) -> float:
    """``now - t`` in seconds, clamped at 0 for the small skew allowed; ``inf`` when ``t`` is
    missing, non-finite, or more than :data:`MAX_FUTURE_S` ahead of ``now``, or when ``now``
    itself is not finite. ``inf`` is older than every timeout: the watchdogs fail closed."""
    if t is None:
        return math.inf
    age = now - t
    if not math.isfinite(age) or age < -MAX_FUTURE_S:
        return math.inf
    return max(age, 0.0)


def is_future(now: float, t: float) -> bool:
    """True when ``t`` is further ahead of ``now`` than clock skew explains."""
    return t - now > MAX_FUTURE_S


def check_clock_offset(value: object, where: str) -> float:
    """A camera-to-CAN offset (s) that is a finite number within :data:`MAX_CLOCK_OFFSET_S`."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise ConfigError(f"{where}: expected a number of seconds, got {value!r}")
    if not math.isfinite(value) or abs(value) > MAX_CLOCK_OFFSET_S:
        raise ConfigError(f"{where}: {value!r} s is not a plausible camera-to-CAN offset "
                          f"(finite, within +-{MAX_CLOCK_OFFSET_S:g} s)")
    return float(value)
