"""Per-frame validation: the streaming half of the codec.

Every received frame gets exactly one verdict: a :class:`DecodedFrame` (applied) or a
:class:`Rejection` (not applied, counted by reason in :attr:`FrameValidator.health`). Nothing
raises mid-stream; that is the contract the fuzz tests hold the validator to.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import can

from ..timecheck import is_future
from .codec import MessageCodec, MessageSpec
from .counter import CounterVerdict, RollingCounter
from .reasons import Anomaly, Health, Reason

__all__ = ["DecodedFrame", "Rejection", "Verdict", "FrameValidator"]

_COUNTER_REJECT = {
    CounterVerdict.REPEATED: "repeated",
    CounterVerdict.LATE: "late",
    CounterVerdict.REORDERED: "reordered",
}


@dataclass(frozen=True, slots=True)
class DecodedFrame:
    """A frame that passed every check; ``signals`` are physical values (DBC scaling)."""

    t: float
    channel: str | None
    frame_id: int
    message: str
    signals: dict[str, float]


@dataclass(frozen=True, slots=True)
class Rejection:
    """A frame that was not applied, and why."""

    t: float
    channel: str | None
    frame_id: int
    message: str | None
    reason: Reason
    detail: str = ""


Verdict = DecodedFrame | Rejection


class FrameValidator:
    """Checks frames against the DBC and their E2E protection; keeps counters and freshness.

    ``channels``: accept only frames whose channel is one of these (for multi-channel logs);
    ``None`` accepts every channel. ``clock``: on a live bus, "now" on the frames' time base;
    a frame stamped further ahead of it than clock skew explains is rejected (``bad_time``)
    before it can become the message's newest, so one frame from the future cannot make
    every later frame ``stale``. A timestamp that is not finite is ``bad_time`` always.
    """

    def __init__(self, codec: MessageCodec, channels: Iterable[str] | None = None,
                 clock: Callable[[], float] | None = None) -> None:
        self.codec = codec
        self.clock = clock
        self.channels = frozenset(channels) if channels is not None else None
        self.health = Health()
        self._counters: dict[tuple[str | None, int], RollingCounter] = {}
        self._last_t: dict[str, float] = {}
        self._e2e_fail_run: dict[str, int] = {}

    def check(self, msg: can.Message) -> Verdict:
        channel = None if msg.channel is None else str(msg.channel)
        t = msg.timestamp
        if not math.isfinite(t) or (self.clock is not None and is_future(self.clock(), t)):
            return self._reject(t, channel, msg.arbitration_id, None, Reason.BAD_TIME,
                                f"timestamp {t!r}")
        if msg.is_error_frame:
            return self._reject(t, channel, msg.arbitration_id, None, Reason.ERROR_FRAME)
        if self.channels is not None and channel not in self.channels:
            return self._reject(t, channel, msg.arbitration_id, None, Reason.OTHER_CHANNEL)
        spec = self.codec.specs.get((msg.arbitration_id, msg.is_extended_id))
        if spec is None:
            return self._reject(t, channel, msg.arbitration_id, None, Reason.UNKNOWN_ID)
        if msg.is_remote_frame:
            return self._reject(t, channel, msg.arbitration_id, spec.name, Reason.REMOTE_FRAME)
        if msg.is_fd and not spec.message.is_fd:
            return self._reject(t, channel, msg.arbitration_id, spec.name, Reason.FD_FRAME)
        data = msg.data
        if data is None or len(data) != spec.length:
            got = 0 if data is None else len(data)
            return self._reject(t, channel, msg.arbitration_id, spec.name, Reason.BAD_DLC,
                                f"{got} bytes, DBC says {spec.length}")
        if spec.checksum_ok is not None and not spec.checksum_ok(data):
            return self._e2e_reject(t, channel, msg.arbitration_id, spec, Reason.BAD_CRC)
        last_t = self._last_t.get(spec.name)
        if last_t is not None and t < last_t:
            return self._reject(t, channel, msg.arbitration_id, spec.name, Reason.STALE,
                                f"{last_t - t:.6f} s older than the last accepted")
        try:
            signals = spec.message.decode(bytes(data), decode_choices=False, scaling=True)
        except Exception as exc:  # cantools raises several types; the contract is: never raise
            return self._reject(t, channel, msg.arbitration_id, spec.name, Reason.DECODE_ERROR,
                                f"{type(exc).__name__}: {exc}")
        if spec.counter_signal is not None:
            rejection = self._check_counter(t, channel, msg.arbitration_id, spec, signals)
            if rejection is not None:
                return rejection
        self._last_t[spec.name] = t
        self._e2e_fail_run[spec.name] = 0
        self.health.accepted += 1
        return DecodedFrame(t, channel, msg.arbitration_id, spec.name, signals)

    def reject_time(self, msg: can.Message, detail: str) -> Rejection:
        """Reject ``msg`` for its timestamp alone (a log's outlier): nothing else changes."""
        channel = None if msg.channel is None else str(msg.channel)
        return self._reject(msg.timestamp, channel, msg.arbitration_id, None, Reason.BAD_TIME,
                            detail)

    def rebase(self, offset_s: float, detail: str, t: float) -> None:
        """The log's clock stepped by ``offset_s``: move every message's last time with it,
        so order and counter checks go on across the step; noted once as ``clock_step``."""
        for name in self._last_t:
            self._last_t[name] += offset_s
        for counter in self._counters.values():
            counter.last_t += offset_s
        self.health.note(Anomaly(t, "*", "clock_step", detail))

    def age(self, message: str, now: float) -> float:
        """Seconds since ``message`` was last accepted (infinite if never)."""
        last = self._last_t.get(message)
        return float("inf") if last is None else now - last

    def is_fresh(self, message: str, now: float) -> bool:
        return self.age(message, now) <= self.codec.spec(message).timeout_s

    def e2e_failure_run(self, message: str) -> int:
        """Consecutive E2E failures (checksum or counter) of ``message`` since its last accept."""
        return self._e2e_fail_run.get(message, 0)

    def e2e_failure_runs(self) -> dict[str, int]:
        """Every message whose current run of consecutive E2E failures is not zero."""
        return {name: run for name, run in self._e2e_fail_run.items() if run}

    def _check_counter(self, t: float, channel: str | None, frame_id: int, spec: MessageSpec,
                       signals: dict) -> Rejection | None:
        key = (channel, frame_id)
        counter = self._counters.get(key)
        if counter is None:
            counter = RollingCounter(spec.counter_bits, spec.counter_policy, spec.timeout_s)
            self._counters[key] = counter
        value = int(signals[spec.counter_signal])
        expected = None if counter.last is None else (counter.last + 1) % counter.modulus
        verdict = counter.check(value, t)
        if verdict is CounterVerdict.OK:
            return None
        if verdict is CounterVerdict.GAP:
            self.health.note(Anomaly(t, spec.name, "gap", f"counter {value}, expected {expected}"))
            return None
        if verdict is CounterVerdict.REORDERED:
            self.health.retract("gap")
            self.health.note(Anomaly(t, spec.name, "reordered",
                                     f"counter {value} arrived after {counter.last}"))
        return self._e2e_reject(t, channel, frame_id, spec, Reason.BAD_COUNTER,
                                f"{_COUNTER_REJECT[verdict]}: counter {value} after {counter.last}")

    def _e2e_reject(self, t: float, channel: str | None, frame_id: int, spec: MessageSpec,
                    reason: Reason, detail: str = "") -> Rejection:
        self._e2e_fail_run[spec.name] = self._e2e_fail_run.get(spec.name, 0) + 1
        return self._reject(t, channel, frame_id, spec.name, reason, detail)

    def _reject(self, t: float, channel: str | None, frame_id: int, message: str | None,
                reason: Reason, detail: str = "") -> Rejection:
        self.health.reject(reason, detail)
        return Rejection(t, channel, frame_id, message, reason, detail)
