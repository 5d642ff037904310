"""What a dataset may hold before it is refused: plausible labels, few unreadable parts.

A training set with a few broken frames is normal (a dropped USB packet, a cut recording); one
where many are broken is a broken copy, and a model trained or scored on it would say so only
through a worse number. So unreadable frames and unusable label rows are counted, logged, and
the whole dataset is refused once they pass :data:`MAX_BAD_SHARE`.

Labels must be physically possible, not only finite: one angle of 1e308 makes every squared
error overflow, and an RMSE over overflowed terms reads as a tidy number.
"""

from __future__ import annotations

import math

from ..errors import DataError

__all__ = ["MAX_BAD_SHARE", "LABEL_RANGES", "label_problem", "check_share"]

MAX_BAD_SHARE = 0.01  # more than 1% of a dataset's frames (or label rows) broken: refused

# (low, high) per label field, in SI: wider than any car, narrower than any corrupt number.
LABEL_RANGES = {
    "speed": (-20.0, 120.0),  # m/s: reversing to 430 km/h
    "torque": (-1e5, 1e5),  # the profile's unit: Nm, or raw 16-bit sensor counts (Toyota)
    "angle": (-20.0, 20.0),  # rad at the steering wheel: 1,146 deg, past every car's lock
}


def label_problem(field: str, value: float) -> str | None:
    """Why ``value`` cannot be a ``field`` label (None if it can); NaN means unlabelled."""
    if math.isnan(value):
        return None
    low, high = LABEL_RANGES[field]
    if not low <= value <= high:
        return f"{field} {value!r} outside [{low:g}, {high:g}]"
    return None


def check_share(where: str, what: str, bad: int, total: int) -> None:
    """Raise DataError if ``bad`` of ``total`` is more than :data:`MAX_BAD_SHARE`."""
    if total and bad / total > MAX_BAD_SHARE:
        raise DataError(f"{where}: {bad} of {total} {what} ({bad / total:.1%}; at most "
                        f"{MAX_BAD_SHARE:.0%} may be); the data set looks damaged")
