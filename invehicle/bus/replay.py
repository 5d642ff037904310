"""Play a CAN log onto buses on its original timing, drift-free over any length.

Frame k is sent at the absolute deadline ``t_start + (ts_k - ts_0) / speed`` on a monotonic
clock, never after an accumulated sleep, so scheduling jitter never adds up: a frame that is
late does not delay the next one's deadline. Frames whose deadlines have passed go out at
once, back to back. With ``loop``, each pass starts where the previous one's schedule ended.

Routing follows canplayer's ``BUSCHANNEL=LOGCHANNEL``: with a route map, frames logged on a
mapped channel go to that channel's bus and frames of unmapped channels are not sent (counted
as skipped); without one, every frame goes to the single bus.

Hand-written rather than python-can's MessageSync, which has no speed factor, no loop and
no lateness measurement; the deadlines are computed the same way.

A log may hold steering commands (a run folder's ``bus.log`` does: its SteerCmd frames carry
ENABLE=1 and valid CRCs). ``refuse`` names the frame IDs the player must never transmit
(the vehicle's command message, unless the user asks otherwise): they are counted
(``refused``) and not sent.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import can

from ..errors import ConfigError

__all__ = ["ReplayStats", "LogPlayer", "parse_channel_maps"]

log = logging.getLogger(__name__)

_LATE_S = 0.001  # a frame sent more than this after its deadline counts as late


@dataclass
class ReplayStats:
    """What a replay did; times in seconds on the player's clock."""

    sent: int = 0
    skipped: int = 0  # frames of channels the route map does not name
    refused: int = 0  # frames of refused IDs (the command message) not sent
    send_errors: int = 0  # frames the bus refused (counted, not raised)
    passes: int = 0
    log_span_s: float = 0.0  # ts_last - ts_first, summed over passes (log time)
    wall_s: float = 0.0  # from the first deadline to the last frame sent
    max_late_s: float = 0.0
    total_late_s: float = 0.0
    late_frames: int = 0  # later than 1 ms
    end_error_s: float = 0.0  # last frame's actual send time minus its deadline
    channels: set[str | None] = field(default_factory=set)
    last_error: str | None = None

    @property
    def mean_late_s(self) -> float:
        return self.total_late_s / self.sent if self.sent else 0.0

    def as_dict(self) -> dict:
        return {"sent": self.sent, "skipped": self.skipped, "refused": self.refused,
                "send_errors": self.send_errors,
                "passes": self.passes, "log_span_s": self.log_span_s, "wall_s": self.wall_s,
                "max_late_s": self.max_late_s, "mean_late_s": self.mean_late_s,
                "late_frames": self.late_frames, "end_error_s": self.end_error_s,
                "channels": sorted(str(c) for c in self.channels)}


def parse_channel_maps(maps: Iterable[str]) -> dict[str, str]:
    """``["vcan0=can0", ...]`` -> {log channel: bus channel}; ConfigError for a bad item."""
    out: dict[str, str] = {}
    for item in maps:
        bus_channel, eq, log_channel = item.partition("=")
        bus_channel, log_channel = bus_channel.strip(), log_channel.strip()
        if not eq or not bus_channel or not log_channel:
            raise ConfigError(f"--map {item!r}: expected BUSCHANNEL=LOGCHANNEL, e.g. vcan0=can0")
        if log_channel in out:
            raise ConfigError(f"--map {item!r}: log channel {log_channel!r} is mapped twice")
        out[log_channel] = bus_channel
    return out


class LogPlayer:
    """Sends the frames of ``source`` to buses on their original timing (see module docstring).

    ``source``: a function returning a fresh iterable of messages (called once per pass, so a
    log file is streamed, not held in memory). ``bus``: where every frame goes without a route
    map. ``routes``: log channel -> bus; when given, unmapped channels are skipped.
    ``speed``: 2.0 plays twice as fast. ``refuse``: (arbitration ID, is_extended) pairs never
    sent. ``clock``/``sleep``: injectable for tests.
    """

    def __init__(self, source: Callable[[], Iterable[can.Message]], *,
                 bus: can.BusABC | None = None, routes: Mapping[str, can.BusABC] | None = None,
                 speed: float = 1.0, loop: bool = False,
                 refuse: Iterable[tuple[int, bool]] = (),
                 clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if not speed > 0:
            raise ConfigError(f"replay speed must be positive, got {speed!r}")
        if (bus is None) == (not routes):
            raise ConfigError("replay needs either one bus or a route map, not both or neither")
        self.source = source
        self.bus = bus
        self.routes = dict(routes or {})
        self.speed = float(speed)
        self.loop = loop
        self.refuse = frozenset(refuse)
        self.clock = clock
        self.sleep = sleep
        self.stats = ReplayStats()
        self._stopped = False
        self._t_first = 0.0

    def stop(self) -> None:
        """Ask :meth:`run` to return after the frame in flight (thread-safe)."""
        self._stopped = True

    def run(self, on_sent: Callable[[ReplayStats], None] | None = None,
            every: int = 500, start: float | None = None) -> ReplayStats:
        """Play until the log ends (or forever with ``loop``, until :meth:`stop`).

        ``start``: the clock time the first frame is due (default: now), so another stream
        (a drive's camera frames) can be scheduled on the same time base.
        """
        t_start = self._t_first = self.clock() if start is None else start
        while not self._stopped:
            t_end = self._pass(t_start, on_sent, every)
            self.stats.passes += 1
            if t_end is None or not self.loop:
                break
            t_start = t_end
        return self.stats

    def _pass(self, t_start: float, on_sent, every: int) -> float | None:
        """One pass over the log; returns the deadline of its last frame (None if empty)."""
        stats, speed = self.stats, self.speed
        ts0 = ts_last = deadline = None
        for msg in self.source():
            if self._stopped:
                break
            if ts0 is None:
                ts0 = msg.timestamp
            ts_last = msg.timestamp
            deadline = t_start + (msg.timestamp - ts0) / speed
            wait = deadline - self.clock()
            if wait > 0:
                self.sleep(wait)
            if self._send(msg, deadline) and on_sent is not None and stats.sent % every == 0:
                on_sent(stats)
        if ts0 is None:
            return None
        stats.log_span_s += ts_last - ts0
        return deadline

    def _send(self, msg: can.Message, deadline: float) -> bool:
        stats = self.stats
        if msg.channel not in stats.channels:
            stats.channels.add(msg.channel)
            if not self.routes and len(stats.channels) == 2:
                log.warning("the log holds several channels (%s) and all go to one bus; "
                            "--map BUSCHANNEL=LOGCHANNEL picks what goes where",
                            ", ".join(sorted(map(str, stats.channels))))
        bus = self.bus if not self.routes else self.routes.get(str(msg.channel))
        if bus is None:
            stats.skipped += 1
            return False
        if (msg.arbitration_id, bool(msg.is_extended_id)) in self.refuse:
            stats.refused += 1
            if stats.refused == 1:
                log.warning("not sending 0x%X: the vehicle's command message (see "
                            "--allow-commands)", msg.arbitration_id)
            return False
        msg.channel = None  # socketcan would otherwise address the logged interface by name
        try:
            bus.send(msg)
        except can.CanError as exc:  # e.g. ENOBUFS on a full socketcan queue: count, go on
            stats.send_errors += 1
            stats.last_error = f"{type(exc).__name__}: {exc}"
            if stats.send_errors == 1:
                log.warning("send failed: %s", stats.last_error)
            return False
        now = self.clock()
        late = now - deadline
        stats.sent += 1
        stats.total_late_s += max(late, 0.0)
        stats.max_late_s = max(stats.max_late_s, late)
        stats.late_frames += late > _LATE_S
        stats.end_error_s = late
        stats.wall_s = now - self._t_first
        return True
