"""Rolling-counter tracking for one message on one channel.

Two receiver policies exist in the field: the drive-by-wire kit accepts any counter value that
differs from the previous one ("changed"); openpilot's parser expects exactly previous + 1
("increment"). Under "increment" a skipped value is a gap (frames lost, the frame itself is fine
and is applied) and a value behind the last one is a late frame that is not applied; a late
frame that fills the gap just seen is reported as one reordering, which is what a real log with
two frames swapped looks like.
"""

from __future__ import annotations

from enum import Enum

__all__ = ["CounterVerdict", "RollingCounter", "POLICIES"]

POLICIES = ("changed", "increment")


class CounterVerdict(Enum):
    OK = "ok"
    GAP = "gap"  # accepted; values were skipped
    REPEATED = "repeated"  # rejected: same value again (replay or stuck sender)
    LATE = "late"  # rejected: behind the last value
    REORDERED = "reordered"  # rejected: behind, and exactly the value a gap skipped


ACCEPTED = frozenset({CounterVerdict.OK, CounterVerdict.GAP})


class RollingCounter:
    """State of one counter; ``check`` is called once per frame that passed its checksum."""

    __slots__ = ("modulus", "policy", "timeout_s", "last", "last_t", "skipped")

    def __init__(self, bits: int, policy: str, timeout_s: float) -> None:
        if policy not in POLICIES:
            raise ValueError(f"counter policy must be one of {POLICIES}, not {policy!r}")
        self.modulus = 1 << bits
        self.policy = policy
        self.timeout_s = timeout_s
        self.last: int | None = None
        self.last_t = 0.0
        self.skipped: frozenset[int] = frozenset()

    def check(self, value: int, t: float) -> CounterVerdict:
        if self.last is None or t - self.last_t > self.timeout_s:
            return self._accept(value, t, CounterVerdict.OK)
        step = (value - self.last) % self.modulus
        if step == 0:
            return CounterVerdict.REPEATED
        if self.policy == "changed" or step == 1:
            return self._accept(value, t, CounterVerdict.OK)
        if step > self.modulus // 2:
            if value in self.skipped:
                self.skipped = self.skipped - {value}
                return CounterVerdict.REORDERED
            return CounterVerdict.LATE
        skipped = frozenset((self.last + k) % self.modulus for k in range(1, step))
        verdict = self._accept(value, t, CounterVerdict.GAP)
        self.skipped = skipped
        return verdict

    def _accept(self, value: int, t: float, verdict: CounterVerdict) -> CounterVerdict:
        self.last = value
        self.last_t = t
        self.skipped = frozenset()
        return verdict

    def reset(self) -> None:
        self.last = None
        self.skipped = frozenset()
