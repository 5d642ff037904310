"""The commander's own thread code on a simulated monotonic clock: exact instants at any load.

:func:`on_sim_clock` swaps the commander module's ``time`` for one whose ``monotonic()`` reads
a :class:`SimClock`, and the commander's two Events for :class:`SimEvent`: waiting on one
advances the clock to the timeout, or to the first scheduled event that sets it (a prediction
noted by the model thread, the stop). So ``Commander._loop`` and ``_wait_until_due`` run as
written, tick for tick, while the test decides when each prediction is ready; nothing sleeps.
The CAN clock (``Commander.clock``) stays the real one: it only stamps records and feeds the
safety layer, which these tests do not time.
"""

from __future__ import annotations

import heapq
import itertools
import time as real_time
import types
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from invehicle.control import commander as commander_module
from invehicle.control.commander import Commander, TickTiming


class SimClock:
    """Simulated seconds, and the events scheduled on them (run in time order)."""

    def __init__(self, start: float = 1000.0) -> None:
        self.now = start
        self._queue: list[tuple[float, int, Callable[[], None]]] = []
        self._order = itertools.count()

    def monotonic(self) -> float:
        return self.now

    def at(self, t: float, action: Callable[[], None]) -> None:
        heapq.heappush(self._queue, (t, next(self._order), action))

    def run_until(self, end: float, stop_when: Callable[[], bool]) -> bool:
        """Advance to ``end``, running each event due by then, until ``stop_when()``."""
        while self._queue and self._queue[0][0] <= end:
            t, _, action = heapq.heappop(self._queue)
            self.now = max(self.now, t)
            action()
            if stop_when():
                return True
        self.now = max(self.now, end)
        return stop_when()


class SimEvent:
    """threading.Event on a :class:`SimClock`: ``wait`` advances the clock instead of sleeping."""

    def __init__(self, clock: SimClock) -> None:
        self.clock, self.flag = clock, False

    def set(self) -> None:
        self.flag = True

    def clear(self) -> None:
        self.flag = False

    def is_set(self) -> bool:
        return self.flag

    def wait(self, timeout: float | None = None) -> bool:
        if self.flag:
            return True
        assert timeout is not None and timeout >= 0, "the commander never waits for ever"
        return self.clock.run_until(self.clock.now + timeout, self.is_set)


@contextmanager
def on_sim_clock(cmd: Commander, clock: SimClock) -> Iterator[list[tuple[float, TickTiming]]]:
    """Run ``cmd``'s waits on ``clock``; yields the list that each tick's (simulated start,
    timing) is appended to."""
    saved = commander_module.time
    commander_module.time = types.SimpleNamespace(monotonic=clock.monotonic, time=real_time.time)
    cmd._kick, cmd._stop = SimEvent(clock), SimEvent(clock)
    ticks: list[tuple[float, TickTiming]] = []
    real_tick = cmd.tick

    def tick(timing: TickTiming = commander_module.ON_GRID):
        ticks.append((clock.now, timing))
        return real_tick(timing)

    cmd.tick = tick
    try:
        yield ticks
    finally:
        commander_module.time = saved


def run_loop(cmd: Commander, clock: SimClock, ready: list[float],
             seconds: float) -> list[tuple[float, TickTiming]]:
    """``cmd``'s own loop for ``seconds`` of simulated time, a prediction noted at each time in
    ``ready`` (as the model thread does); returns each tick's (start, timing)."""
    end = clock.now + seconds
    for t in ready:
        if t < end:
            clock.at(t, lambda t=t: cmd.note_ready(t))
    with on_sim_clock(cmd, clock) as ticks:
        clock.at(end, lambda: (cmd._stop.set(), cmd._kick.set()))  # as stop() does
        cmd._loop()
    return ticks
