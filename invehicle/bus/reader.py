"""The live reader: a python-can Listener that keeps the latest validated frame of every message.

A :class:`BusReader` runs under a :class:`can.Notifier` (its own thread). For every frame it asks
a :class:`FrameValidator` for the verdict, keeps the latest :class:`DecodedFrame` per message
with the reader-clock time it arrived, and tells subscribers. Other threads read it through a
lock-protected snapshot. Streaming trouble is state, never an exception: rejections are counted
by reason, consecutive E2E failures per message are tracked (the safety layer disengages at
:data:`E2E_FAILURE_LIMIT`), and bus errors (python-can raising out of ``recv``) are counted and
flagged through ``on_error`` so the Notifier thread keeps running.

Staleness is measured on the reader's clock (``time.time`` by default) at receipt, not from the
frames' own timestamps: a replayed log carries its original timestamps, and "how long since a
valid frame arrived" is what freshness means for a controller.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import can

from ..errors import ConfigError
from .codec import MessageCodec
from .validate import DecodedFrame, FrameValidator, Verdict

__all__ = ["E2E_FAILURE_LIMIT", "Clock", "ReaderHealth", "ReaderSnapshot", "BusReader",
           "add_subscriber", "message_filters"]

log = logging.getLogger(__name__)

E2E_FAILURE_LIMIT = 5  # consecutive checksum/counter failures that invalidate a message (openpilot)
Clock = Callable[[], float]


@dataclass(frozen=True)
class ReaderHealth:
    """Counters of a reader at one instant (copies, safe to keep)."""

    accepted: int
    rejected: dict[str, int]
    anomalies: dict[str, int]
    e2e_failure_runs: dict[str, int]  # message -> consecutive E2E failures (0 omitted)
    bus_errors: int
    last_bus_error: str | None
    callback_errors: int
    # the reader's clock when it last finished checking a frame or counting a bus error, read
    # together with the counters above: a commander tick that acts on them can say how late
    # the reader thread handed them over (commands.csv ``reader_t``)
    handled_t: float | None = None

    def e2e_faulted(self, limit: int = E2E_FAILURE_LIMIT) -> list[str]:
        """Messages with at least ``limit`` consecutive E2E failures right now."""
        return sorted(m for m, run in self.e2e_failure_runs.items() if run >= limit)

    def as_dict(self) -> dict[str, Any]:
        return {"accepted": self.accepted, "rejected": dict(self.rejected),
                "anomalies": dict(self.anomalies), "e2e_failure_runs": dict(self.e2e_failure_runs),
                "bus_errors": self.bus_errors, "last_bus_error": self.last_bus_error,
                "callback_errors": self.callback_errors}


@dataclass(frozen=True)
class ReaderSnapshot:
    """The latest frame of every message seen, their ages (s) and freshness, at ``now``."""

    now: float
    frames: dict[str, DecodedFrame]
    ages: dict[str, float]
    fresh: dict[str, bool]
    health: ReaderHealth


class BusReader(can.Listener):
    """Validated, timestamped latest value of every DBC message, fed by a Notifier.

    ``channels``: accept only these channels; ``None`` (live buses) treats every frame on the
    opened bus as the vehicle bus. ``clock``: seconds, for ages (``time.time`` by default, the
    time base of socketcan and udp_multicast receive timestamps).
    """

    def __init__(self, codec: MessageCodec, *, channels: Iterable[str] | None = None,
                 clock: Clock = time.time, validator: FrameValidator | None = None) -> None:
        self.codec = codec
        self.clock = clock
        # Live buses stamp frames with the kernel's receive time on the wall clock; only then
        # can a frame's own timestamp bound its age (an injected test clock has another base),
        # and only then is a frame stamped ahead of the clock one from the future.
        self._frame_time_bounds_age = clock is time.time
        self.validator = validator if validator is not None else FrameValidator(
            codec, channels, clock=clock if self._frame_time_bounds_age else None)
        self._lock = threading.RLock()
        self._arrived = threading.Condition(self._lock)
        self._latest: dict[str, tuple[DecodedFrame, float]] = {}
        self._subscribers: list[Callable[[Verdict], None]] = []
        self._bus_errors = 0
        self._error_run = 0
        self._last_bus_error: str | None = None
        self._callback_errors = 0
        self._frames_seen = 0
        self._handled_t: float | None = None
        self._notifier: can.Notifier | None = None
        self._owned_buses: list[can.BusABC] = []

    # -- Notifier side -------------------------------------------------------------------------

    def on_message_received(self, msg: can.Message) -> None:
        # Freshness counts from when the frame reached this machine (the kernel's receive
        # timestamp on socketcan/udp_multicast), not from when this thread got to it: a reader
        # running seconds behind a loaded bus must see those frames as old, not fresh.
        received = self.clock()
        if self._frame_time_bounds_age and msg.timestamp > 0:
            received = min(received, msg.timestamp)
        with self._lock:
            verdict = self.validator.check(msg)
            self._handled_t = self.clock()
            self._frames_seen += 1
            self._error_run = 0
            events: Sequence[Any] = ()
            if isinstance(verdict, DecodedFrame):
                self._latest[verdict.message] = (verdict, received)
                events = self._on_accepted(verdict, received)
            self._arrived.notify_all()
        for callback in list(self._subscribers):
            self._call(callback, verdict)
        if events:
            self._publish(events)

    def on_error(self, exc: Exception) -> None:
        """python-can raised out of ``recv`` (or a listener): count it and keep the thread alive."""
        with self._lock:
            self._bus_errors += 1
            self._handled_t = self.clock()
            self._error_run += 1
            self._last_bus_error = f"{type(exc).__name__}: {exc}"
            run, total = self._error_run, self._bus_errors
        if total == 1 or total % 1000 == 0:
            log.warning("bus error #%d: %s: %s", total, type(exc).__name__, exc)
        # A bus that fails on every recv would spin the Notifier thread at 100% CPU; back off
        # (up to 0.1 s) while errors come in a row. Any frame resets the run.
        time.sleep(min(0.001 * 2 ** min(run, 7), 0.1))

    def stop(self) -> None:
        """Stop the Notifier (if :meth:`start` made one) and shut down buses this reader owns."""
        notifier, self._notifier = self._notifier, None
        if notifier is not None:
            notifier.stop()
        for bus in self._owned_buses:
            bus.shutdown()
        self._owned_buses.clear()

    # -- hooks for subclasses -------------------------------------------------------------------

    def _on_accepted(self, frame: DecodedFrame, received: float) -> Sequence[Any]:
        """Called under the lock for each accepted frame; returns events for :meth:`_publish`."""
        return ()

    def _publish(self, events: Sequence[Any]) -> None:
        """Deliver what :meth:`_on_accepted` returned (outside the lock)."""

    def _call(self, callback: Callable[[Any], None], item: Any) -> None:
        try:
            callback(item)
        except Exception:  # a subscriber's bug must not stop the Notifier thread
            with self._lock:
                self._callback_errors += 1
                count = self._callback_errors
            if count == 1 or count % 1000 == 0:
                log.exception("subscriber %r failed (%d failures so far)", callback, count)

    # -- running --------------------------------------------------------------------------------

    def filter_messages(self) -> frozenset[str]:
        """Messages ``start(kernel_filters=True)`` lets through: every message of the DBC."""
        return frozenset(self.codec.by_name)

    def start(self, bus: can.BusABC | Sequence[can.BusABC], *, own: bool = False,
              timeout: float = 0.1, kernel_filters: bool = False) -> can.Notifier:
        """Read ``bus`` (or several) on a Notifier thread; ``own``: shut them down in stop().

        ``kernel_filters``: receive only the frame IDs of :meth:`filter_messages`. On socketcan
        python-can installs them as ``CAN_RAW_FILTER`` on the socket, so the kernel drops every
        other frame before this process wakes up: on a fully loaded bus the reader then costs
        only what its own messages cost. Other interfaces apply the same filters in python-can
        (the result is the same, the saving smaller). Frames filtered out are never seen, so
        they are not counted as ``unknown_id``. A bus that already has filters is refused
        (replacing them would silently widen or narrow what its owner asked for).
        """
        if self._notifier is not None:
            raise RuntimeError("reader already started")
        buses = list(bus) if isinstance(bus, Sequence) else [bus]
        if kernel_filters:
            filters = message_filters(self.codec, self.filter_messages())
            for one in buses:
                if one.filters:
                    raise ConfigError(f"kernel_filters: {one.channel_info} already has "
                                      f"filters {one.filters}")
                one.set_filters(filters)
        if own:
            self._owned_buses.extend(buses)
        self._notifier = can.Notifier(buses, [self], timeout=timeout)
        return self._notifier

    def __enter__(self) -> BusReader:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop()

    # -- reading (any thread) -------------------------------------------------------------------

    def subscribe(self, callback: Callable[[Verdict], None]) -> Callable[[], None]:
        """Call ``callback(verdict)`` for every frame (on the Notifier thread); returns unsubscribe."""
        return add_subscriber(self._lock, self._subscribers, callback)

    def latest(self, message: str) -> DecodedFrame | None:
        with self._lock:
            item = self._latest.get(message)
        return None if item is None else item[0]

    def age(self, message: str, now: float | None = None) -> float:
        """Seconds since ``message`` was last accepted, on the reader's clock (inf if never)."""
        with self._lock:
            item = self._latest.get(message)
        if item is None:
            return float("inf")
        return (self.clock() if now is None else now) - item[1]

    def is_fresh(self, message: str, now: float | None = None) -> bool:
        """Accepted within its timeout (the profile's, else 10 periods, else 1 s)."""
        return self.age(message, now) <= self.codec.spec(message).timeout_s

    def e2e_failure_run(self, message: str) -> int:
        with self._lock:
            return self.validator.e2e_failure_run(message)

    @property
    def frames_seen(self) -> int:
        with self._lock:
            return self._frames_seen

    def health(self) -> ReaderHealth:
        with self._lock:
            stats = self.validator.health.as_dict()
            runs = self.validator.e2e_failure_runs()
            return ReaderHealth(stats["accepted"], stats["rejected"], stats["anomalies"], runs,
                                self._bus_errors, self._last_bus_error, self._callback_errors,
                                self._handled_t)

    def snapshot(self, now: float | None = None) -> ReaderSnapshot:
        """A consistent copy of everything, with ages at ``now`` (reader clock by default)."""
        with self._lock:
            now = self.clock() if now is None else now
            frames = {name: frame for name, (frame, _) in self._latest.items()}
            ages = {name: now - received for name, (_, received) in self._latest.items()}
            health = self.health()
        fresh = {name: age <= self.codec.spec(name).timeout_s for name, age in ages.items()}
        return ReaderSnapshot(now, frames, ages, fresh, health)

    def wait_for(self, predicate: Callable[[BusReader], bool], timeout: float) -> bool:
        """Block until ``predicate(self)`` holds (checked after every frame) or ``timeout`` s."""
        deadline = time.monotonic() + timeout
        with self._arrived:
            while not predicate(self):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._arrived.wait(min(left, 0.1))
        return True


def message_filters(codec: MessageCodec, names: Iterable[str]) -> list[dict[str, Any]]:
    """python-can filters (``can_id``/``can_mask``/``extended``) matching exactly ``names``."""
    filters = []
    for name in sorted(names):
        message = codec.spec(name).message
        mask = 0x1FFFFFFF if message.is_extended_frame else 0x7FF
        filters.append({"can_id": message.frame_id, "can_mask": mask,
                        "extended": message.is_extended_frame})
    return filters


def add_subscriber(lock: threading.RLock, subscribers: list,
                   callback: Callable) -> Callable[[], None]:
    """Append ``callback`` to ``subscribers`` under ``lock``; returns a function removing it."""
    with lock:
        subscribers.append(callback)

    def unsubscribe() -> None:
        with lock:
            if callback in subscribers:
                subscribers.remove(callback)
    return unsubscribe
