"""Frame-to-command latency: which command first carried each frame's prediction.

The model thread posts a prediction for the frame captured at ``t`` (CAN clock); the commander,
on its own 50 Hz grid, reads the latest prediction at each tick. :class:`CommandMatcher` is
told the frame's row *before* the prediction is posted (so no tick can carry it unseen), and
when a tick's frame goes out it is told which prediction that tick read; it completes the row with
the command and the send time: ``lat_total_ms`` = send time - capture time,
``lat_tick_ms`` = send time - prediction time (the wait for the commander's tick: 0-20 ms on
a grid of fixed phase, a few ms with early ticks), and ``lat_share_ms`` = send time - the
camera thread's receipt of the frame (the runtime's own share of the latency).

A prediction replaced by a newer one before any tick read it (the commander stalled, or two
predictions came within one period) is written with the flag ``superseded`` and no command.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Iterable

import numpy as np

from ..control.commander import SentCommand

__all__ = ["CommandMatcher", "percentiles", "LatencyStats"]


def percentiles(values: Iterable[float], qs: tuple[float, ...] = (50, 95, 99)) -> dict:
    """``{"n", "p50", "p95", "p99", "max", "mean"}`` of ``values`` (ms); empty: n only."""
    a = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if a.size == 0:
        return {"n": 0}
    out = {"n": int(a.size), **{f"p{q:g}": float(np.percentile(a, q)) for q in qs}}
    out.update(max=float(a.max()), mean=float(a.mean()))
    return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in out.items()}


class LatencyStats:
    """The last ``keep`` values of each latency stage (ms), for the summary's percentiles."""

    STAGES = ("receive", "align", "queue", "model", "tick", "total", "to_prediction", "share")

    def __init__(self, keep: int = 20_000) -> None:
        self._lock = threading.Lock()
        self._values = {stage: deque(maxlen=keep) for stage in self.STAGES}

    def add(self, row: dict) -> None:
        with self._lock:
            for stage in self.STAGES:
                value = row.get(f"lat_{stage}_ms")
                if value is not None:
                    self._values[stage].append(value)

    def summary(self) -> dict:
        with self._lock:
            copies = {stage: list(values) for stage, values in self._values.items()}
        return {stage: percentiles(values) for stage, values in copies.items()}


class CommandMatcher:
    """Pairs predictions with the first command that carried them; see the module docstring.

    ``emit(row)`` receives each completed frame row (the run folder's writer, the stats).
    """

    def __init__(self, emit: Callable[[dict], None], clock: Callable[[], float] = time.time,
                 keep: int = 64) -> None:
        self.emit, self.clock, self.keep = emit, clock, keep
        self._lock = threading.Lock()
        self._pending: OrderedDict[float, dict] = OrderedDict()
        self.counts = {"commanded": 0, "superseded": 0}

    def expect(self, t: float, row: dict) -> None:
        """The row of the frame at ``t`` whose prediction is about to be posted."""
        with self._lock:
            self._pending[t] = row
            while len(self._pending) > self.keep:  # the commander is gone: do not grow
                self._finish(self._pending.popitem(last=False)[1], "superseded")

    def sent(self, record: SentCommand, t_sent: float, t: float | None) -> None:
        """The tick that read the prediction of frame ``t`` sent (or failed to send) its
        command at ``t_sent``."""
        if t is None or not record.sent:
            return
        with self._lock:
            if t not in self._pending:
                return
            older = [k for k in self._pending if k < t]
            rows = [(self._pending.pop(k), "superseded") for k in older]
            rows.append((self._pending.pop(t), None))
        for row, flag in rows:
            if flag is None:
                self._fill(row, record, t_sent)
            self._finish(row, flag)

    def flush(self) -> None:
        """At exit: rows still waiting for a command are written without one."""
        with self._lock:
            rows, self._pending = list(self._pending.values()), OrderedDict()
        for row in rows:
            self._finish(row, "not_commanded")

    def _fill(self, row: dict, record: SentCommand, t_sent: float) -> None:
        cmd = record.command
        row.update(cmd_t=t_sent, cmd_enable=cmd.enable, cmd_angle_deg=cmd.angle_deg,
                   cmd_target_deg=cmd.target_deg, engage_state=cmd.state.value,
                   lat_tick_ms=(t_sent - row["t_predicted"]) * 1e3,
                   lat_total_ms=(t_sent - row["t_frame"]) * 1e3,
                   lat_share_ms=(t_sent - row["t_received"]) * 1e3)
        self.counts["commanded"] += 1

    def _finish(self, row: dict, flag: str | None) -> None:
        if flag is not None:
            row["flags"] = "|".join(f for f in (row.get("flags"), flag) if f)
            self.counts[flag] = self.counts.get(flag, 0) + 1
        self.emit(row)
