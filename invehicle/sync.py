"""Frame <-> vehicle-state alignment by timestamp: the state at each frame's capture time.

A frame's capture time is on the camera clock; ``calib/camera.toml``'s
``clock.camera_to_can_offset_s`` puts it on the CAN clock (``t = capture + offset``), where the
state is asked for. Two explicit modes:

- ``live``: causal. The state at ``t`` comes from CAN samples at or before ``t`` only (the
  estimator's :meth:`~invehicle.vehicle.state.StateEstimator.state_at`); when the newest sample
  is older than the frame the filter predicts forward. Nothing ever waits for later data.
- ``offline``: a whole recording is known in advance, so the state may use samples after the
  frame: :class:`OfflineTrack` runs the same filter over every sample and smooths it backwards
  (Rauch-Tung-Striebel, filterpy), which removes the filter's lag for dataset labels.

Frames that cannot be used are dropped and counted in :attr:`FrameStateAligner.counts`, never
passed on silently: ``duplicate`` (same capture_ns as the previous frame), ``out_of_order``
(older than the previous frame: a recurrent model must see time move forward) and, live only,
``late`` (captured more than ``max_late_s`` before now: steering on it would be steering on the
past) and, live only, ``future`` (captured more than :data:`~invehicle.timecheck.MAX_FUTURE_S`
after now: a clock fault; it is dropped *without* becoming "the previous frame", so one frame
stamped an hour ahead cannot make every later frame out of order). A frame with no state yet (no CAN sample so far, or older than the kept history) is
passed on with ``state=None`` and counted as ``no_state``; the safety layer will not engage on
it because the vehicle state is not fresh.
"""

from __future__ import annotations

import bisect
import logging
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Protocol

import numpy as np

from .camera.calib import load_camera_calib
from .camera.frame import Frame
from .errors import ConfigError
from .timecheck import check_clock_offset, is_future
from .vehicle.fields import FieldUpdate
from .vehicle.kalman import kf_predict
from .vehicle.state import EstimatorParams, StateEstimator, VehicleState, state_from

__all__ = ["SyncMode", "AlignedFrame", "StateSource", "OfflineTrack", "FrameStateAligner"]

log = logging.getLogger(__name__)


class SyncMode(StrEnum):
    LIVE = "live"
    OFFLINE = "offline"


class StateSource(Protocol):
    def state_at(self, t: float) -> VehicleState | None: ...


@dataclass(frozen=True, slots=True)
class AlignedFrame:
    """A frame with the vehicle state at its capture time.

    ``t``: capture time on the CAN clock (s). ``latency_s``: how old the frame was when aligned
    (live mode; None offline). ``state`` is None when no state exists for ``t`` yet.
    """

    frame: Frame
    t: float
    state: VehicleState | None
    latency_s: float | None


class OfflineTrack:
    """States of a whole recording, smoothed with both past and future samples (RTS)."""

    def __init__(self, estimator: StateEstimator) -> None:
        post = estimator.posteriors()
        self.times, self._seen = post.times, post.seen
        self._transition = estimator.transition
        self.xs, self.ps = post.xs, post.ps
        if len(self.times) < 2:
            return
        steps = [estimator.transition(t1 - t0)
                 for t0, t1 in zip(self.times, self.times[1:], strict=False)]
        # filterpy indexes the step into k+1 as Fs[k+1]; entry 0 is never used.
        fs = [np.eye(self.xs.shape[1])] + [f for f, _ in steps]
        qs = [np.zeros_like(self.ps[0])] + [q for _, q in steps]
        self.xs, self.ps, _, _ = estimator.kf.rts_smoother(self.xs, self.ps, fs, qs)

    @classmethod
    def from_updates(cls, updates: Iterable[FieldUpdate],
                     params: EstimatorParams | None = None) -> OfflineTrack:
        """Filter every update (kept in full, however long the recording) and smooth."""
        params = replace(params or EstimatorParams(), history_s=float("inf"))
        estimator = StateEstimator(params)
        for update in updates:
            estimator.update(update)
        return cls(estimator)

    def state_at(self, t: float) -> VehicleState | None:
        """Smoothed state at ``t``: the nearest smoothed point at or before ``t``, predicted
        the few milliseconds to ``t``. None before the first sample."""
        i = bisect.bisect_right(self.times, t) - 1
        if i < 0:
            return None
        x, p = self.xs[i], self.ps[i]
        if t > self.times[i]:
            x, p = kf_predict(x, p, *self._transition(t - self.times[i]))
        return state_from(t, x, p, self._seen[i])


class FrameStateAligner:
    """Pairs each frame with the state at its capture time; see the module docstring.

    ``offset_s`` defaults to calib/camera.toml's camera-to-CAN offset. ``clock`` gives "now" on
    the CAN clock (Unix-epoch s) for the lateness check in live mode.
    """

    def __init__(self, states: StateSource, *, mode: SyncMode | str = SyncMode.LIVE,
                 offset_s: float | None = None, max_late_s: float = 0.2,
                 clock: Callable[[], float] = time.time) -> None:
        try:
            self.mode = SyncMode(mode)
        except ValueError:
            raise ConfigError(f"sync mode {mode!r}: expected live or offline") from None
        if not 0 < max_late_s <= 10.0:
            raise ConfigError(f"sync: max_late_s must be in (0, 10] s, got {max_late_s!r}")
        self.states = states
        self.offset_s = check_clock_offset(
            load_camera_calib().camera_to_can_offset_s if offset_s is None else offset_s,
            "sync: camera-to-CAN offset")
        self.max_late_s = max_late_s
        self.clock = clock
        self.counts: Counter = Counter()
        self._last_ns: int | None = None

    def align(self, frame: Frame, now: float | None = None) -> AlignedFrame | None:
        """The frame with its state, or None if it is dropped (the reason is counted)."""
        t = frame.capture_ns / 1e9 + self.offset_s
        latency = None
        if self.mode is SyncMode.LIVE:
            now = self.clock() if now is None else now
            latency = now - t
            if is_future(now, t):
                return self._drop("future", frame, f"{-latency:.3f} s ahead of now")
            if not latency <= self.max_late_s:  # NaN (a broken clock) is late, never fresh
                return self._drop("late", frame, f"{latency * 1e3:.0f} ms old")
            latency = max(latency, 0.0)
        if self._last_ns is not None:
            if frame.capture_ns == self._last_ns:
                return self._drop("duplicate", frame, "same capture time as the previous")
            if frame.capture_ns < self._last_ns:
                ms = (self._last_ns - frame.capture_ns) / 1e6
                return self._drop("out_of_order", frame, f"{ms:.1f} ms before the previous")
        self._last_ns = frame.capture_ns
        state = self.states.state_at(t)
        self.counts["aligned"] += 1
        if state is None:
            self.counts["no_state"] += 1
        return AlignedFrame(frame, t, state, latency)

    def _drop(self, reason: str, frame: Frame, detail: str) -> None:
        self.counts[reason] += 1
        if self.counts[reason] <= 10 or self.counts[reason] % 1000 == 0:
            log.warning("sync: dropped %s frame %d (%s; %d so far)", reason.replace("_", "-"),
                        frame.capture_ns, detail, self.counts[reason])
        return None

    def stats(self) -> dict[str, int]:
        return dict(sorted(self.counts.items()))
