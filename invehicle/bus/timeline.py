"""The time of a log: one bad timestamp is rejected alone, a clock step is followed.

A log's timestamps come from the logging machine's clock. Two things go wrong in real logs,
and the per-message order check (``stale``) alone turns either into a silent loss:

* **one frame far off** (a bit flip in the seconds, a logger's buffer glitch): a frame an
  hour ahead becomes its message's newest, and every later frame of that message is older;
* **a clock step** (NTP or GPS setting the clock while logging): after a step back of 2 s,
  every message's next 2 s of frames are older than the last ones before the step.

Both are told apart by looking a few frames ahead: a frame whose time jumps by more than the
tolerance is an **outlier** if the frames after it carry on from the frames before it, and
a **step** if they carry on from it. An outlier is rejected (``bad_time``) and nothing else
changes; a step is kept, reported once, and the stream resumes on the new clock (the
validator moves each message's last time by the step, so order and counters still apply).
A forward step cannot be told from a silence on the bus; it needs no correction either, and
is reported as a clock step all the same.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import can

__all__ = ["TimeMark", "mark_times", "AHEAD_S", "BEHIND_S", "LOOKAHEAD"]

AHEAD_S = 1.0  # a frame later than the stream by more than this is checked
BEHIND_S = 0.2  # ... or earlier by more than this (frames of one bus arrive in order)
LOOKAHEAD = 8  # frames looked at to decide


@dataclass(frozen=True, slots=True)
class TimeMark:
    """What the timeline found at one frame: ``outlier`` (reject it) or ``step`` (by offset)."""

    kind: str  # "outlier" or "step"
    offset_s: float  # the frame's time minus the stream's
    detail: str


def _near(t: float, u: float) -> bool:
    """``u`` carries on from ``t``: at most BEHIND_S before it or AHEAD_S after it."""
    return -BEHIND_S <= u - t <= AHEAD_S


def mark_times(frames: Iterable[can.Message]) -> Iterator[tuple[can.Message, TimeMark | None]]:
    """Every frame with ``None`` (its time is fine) or the :class:`TimeMark` it got."""
    source = iter(frames)
    ahead: deque[can.Message] = deque()
    for msg in source:
        ahead.append(msg)
        if len(ahead) > LOOKAHEAD:
            break
    now: float | None = None  # the stream's time: the latest frame accepted
    index = 0
    while ahead:
        msg = ahead.popleft()
        following = next(source, None)
        if following is not None:
            ahead.append(following)
        index += 1
        t = msg.timestamp
        if now is not None and -BEHIND_S <= t - now <= AHEAD_S:  # the common case, inline
            if t > now:
                now = t
            yield msg, None
            continue
        if not math.isfinite(t):  # the validator rejects it; it moves nothing
            yield msg, None
            continue
        if now is None or _near(now, t):
            mark = None if now is not None or _carried_on(t, ahead) else \
                TimeMark("outlier", 0.0, f"frame {index}: its neighbours are far from it")
        else:
            mark = _judge(now, t, ahead, index)
        if mark is None or mark.kind == "step":
            now = t if now is None or mark is not None else max(now, t)
        yield msg, mark


def _carried_on(t: float, ahead: deque[can.Message]) -> bool:
    """Whether the log carries on from ``t``, its first frame: one of the next three frames
    is near it (True with none ahead). The first frame has no past to be judged against."""
    times = [m.timestamp for m in list(ahead)[:3] if math.isfinite(m.timestamp)]
    return not times or any(_near(t, u) for u in times)


def _judge(now: float, t: float, ahead: deque[can.Message], index: int) -> TimeMark:
    times = [m.timestamp for m in ahead if math.isfinite(m.timestamp)]
    new = sum(_near(t, u) for u in times)
    old = sum(_near(now, u) for u in times)
    offset = t - now
    if times and new > old:
        return TimeMark("step", offset, f"the clock stepped {offset:+.6f} s at frame {index}")
    return TimeMark("outlier", offset, f"{offset:+.6f} s from the log's time (frame {index})")
