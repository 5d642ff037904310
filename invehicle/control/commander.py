"""The commander: the profile's steering command on the bus at a fixed rate, on its own thread.

Each tick asks the safety layer for the command *now* (with the inputs as of now), so a model
thread that hangs cannot keep an old command alive: its prediction ages, the safety layer
disengages at the next tick, and enable=0 goes out within one period. Frames are built by
:class:`~invehicle.bus.codec.FrameEncoder` (CRC and rolling counter filled in). Ticks run on
absolute deadlines (``start + k * period`` on the monotonic clock), so sleep overshoot never
accumulates into drift; a tick more than half a period late (the process was stalled) restarts
the grid from itself, so missed periods are skipped and counted rather than sent in a burst. A send that fails is reported as a bus error to the safety inputs.

The commander cannot die engaged. Everything a tick does (read the inputs, step the safety
layer, encode, send, hand the record on) is guarded: an exception anywhere faults the safety
layer with its reason (:meth:`Safety.fault`) and sends an ENABLE=0 frame in the same tick if
the bus takes one. The frames it can ever be asked to build are encoded once at construction
(ENABLE=0, and ENABLE=1 at both ends of ``max_angle_deg``), so a profile whose fixed fields
the DBC cannot carry, or a safety file whose angle limit the command signal cannot hold, is a
ConfigError before anything is sent. If the thread itself ends for any other reason, the
reason is kept in :attr:`Commander.failure` and :meth:`Commander.alive` turns False: the
runtime's supervisor stops the run on that (see :mod:`invehicle.runtime.pipeline`).

Phase lock (``phase_lock=True``, what the runtime uses): the grid keeps its fixed period, one
frame per period, but its phase follows the predictions. The model thread reports when each
prediction became ready (:meth:`note_ready`); before each tick the commander looks at how long
the recent predictions waited for the tick after them, and moves the grid earlier or later by
at most ``slew_s`` (0.25 ms) per period until the shortest waits are ``margin_s`` (2 ms,
room for the model's jitter). Until the safety layer first engages, the lock may move the
grid by up to ``acquire_s`` (a quarter period) per tick instead: those ticks send ENABLE=0,
which steers nothing, and the lock is acquired from the first few predictions, during the
safety layer's recover hold, rather than over up to a second of 0.25 ms steps (which put the
first frames' waits into the p99 of a short run). What the kit sees with the lock alone
(``early_s`` = 0): SteerCmd every 20 ms;
before the first engagement a few periods of 15-25 ms, all ENABLE=0; engaged, each period
between 19.75 and 20.25 ms while the lock moves and exactly 20 ms once it holds; nothing else
changes
(the same frames, counters and CRCs; every tick still asks the safety layer with the inputs as
of now, so the watchdogs keep their meaning and their one-period reaction). Frames come at 20
FPS and commands at 50 Hz, so the two predictions in each 100 ms fall 10 ms apart on the
20 ms grid: one is sent ``margin_s`` after it is ready, the other ``margin_s`` + 10 ms, instead
of anywhere in 0-20 ms as the grid's phase at start happened to give.

Early ticks (``early_s``, half a period in the runtime: ``[command] early_ms`` in the safety
file): a tick may go out up to ``early_s`` before its grid time, the moment a fresh prediction
is ready, instead of waiting for the grid. The window lies inside the tick's own period, so
every period of the grid still carries exactly one command (50 per second at 20 ms), and no
tick begins less than ``period - early_s`` after the one before; a tick that did not go out
early goes out on the grid. With the lock the pattern becomes: one frame of each pair is
sent at once (its tick brought forward by about the margin), the other when its tick's window
opens, about the margin after it was ready, instead of ``margin_s`` + 10 ms. What the kit
sees at 20 ms: one SteerCmd in every 20 ms period, consecutive ones 10-30 ms apart (in each
100 ms one pair about 10 ms apart and one about 30 ms apart), the same frames, counters and
CRCs. The
watchdogs keep their one-period reaction: after a tick that went out early the next grid time
is up to ``period + early_s`` away, so one period after that tick the commander asks the safety
layer, without stepping it, whether the car must be let go (:meth:`Safety.would_disengage`,
on ``peek(now)``, inputs read without consuming anything); if so the tick goes out then. Each
record says how early its tick was due and why (``early_s``, ``trigger``), and how far the lock
moved its grid time (``shift_s``), so a record of the ticks bounds every gap between them.

Held ticks (``hold_s``, as ``early_s`` in the runtime: ``[command] hold_ms``): early ticks alone
still left one frame of each pair waiting now and then. The pair's two frames are half a period
apart on the grid, so the lock had to put one at its window's opening and the other at its
grid time, and a few ms of jitter (the camera's frames wander by that much in a loaded
demo) made one of them wait for the window to open or miss its tick by a hair and wait half
a period. So a tick that reaches its grid time with nothing fresh, while the camera's rhythm
(the newest prediction plus the median interval, :meth:`Commander._expected_ready`) says one
is due within ``hold_s``, waits up to ``hold_s`` for it: trigger ``prediction`` if it comes,
``hold`` if the hold runs out (then the tick goes out on its own, and that expected time is
spent: a lost frame holds one tick, not the ones after it). With ``early_s`` and ``hold_s`` at
half a period every instant is in some tick's reach, and the lock (its cost is
:meth:`Commander._risk`) puts one frame of each pair 5 ms before its grid time and the other
5 ms after its own, each with 5 ms of jitter to spare. Still one tick per period of the grid,
each within ``[grid - early_s, grid + hold_s]``; no tick less than ``period - early_s`` after
the one before (the grid time after a held tick is kept that far from it, and the move is
recorded in ``shift_s``). What the kit sees at 20 ms: consecutive SteerCmd frames 10-40 ms
apart, in each 100 ms about 15, 25, 25, 15 and 20 ms; the same frames, counters and CRCs. The
one-period check covers holds too: a tick may be up to ``period + early_s + hold_s`` after the
one before, and one period after that one the safety layer is asked, so a fault found
during a hold goes out then. The record's ``early_s`` is negative for a held tick (it was due
that long after its grid time).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np

from ..bus.codec import FrameEncoder
from ..errors import ConfigError
from ..vehicle.profile import VehicleProfile
from .safety import EngageState, Safety, SafetyInputs, SteerCommand

__all__ = ["TickTiming", "SentCommand", "Commander"]

_CANDIDATES = np.linspace(-0.5, 0.5, 401)  # grid shifts tried by the phase lock, x period

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TickTiming:
    """When a tick ran against when it was due: ``lateness`` (s after it was due), ``early``
    (s before its grid time it was due; negative: held after it), ``trigger`` (``grid``,
    ``prediction``, ``check``, ``hold``) and ``shift`` (the phase lock's move of its grid
    time); :class:`SentCommand` has them."""

    lateness: float = 0.0
    early: float = 0.0
    trigger: str = "grid"
    shift: float = 0.0


ON_GRID = TickTiming()


@dataclass(frozen=True)
class SentCommand:
    """One tick: the command, the frame, when it was sent (CAN clock, s), and whether it was.

    ``lateness_s``: how far after it was due the tick ran (the commander's jitter): due at
    its grid time, or, brought forward, when its prediction was ready (or the tick's window
    opened) or when the one-period check found a fault. ``early_s``: how far before its grid
    time it was due (0 on the grid, negative for a tick held past its grid time for an
    expected prediction); ``trigger``: ``grid``, ``prediction``, ``check``, or ``hold`` (held
    and the prediction did not come);
    ``shift_s``: how far the phase lock moved this tick's grid time from one period after the
    last one (so a record of the ticks bounds every gap between them exactly).
    """

    t: float
    command: SteerCommand
    frame: can.Message
    sent: bool
    lateness_s: float
    early_s: float = 0.0
    trigger: str = "grid"
    shift_s: float = 0.0


class Commander:
    """Sends ``profile``'s command message every ``safety.config.command_period_s``.

    ``inputs(now)`` returns the safety inputs at ``now`` (e.g. ``InputBoard.snapshot``);
    ``on_bus_error(t, detail)`` is told about failed sends (e.g. ``InputBoard.note_bus_error``);
    ``on_sent(record)`` sees every tick (the run-folder writer). ``clock`` is the CAN clock.

    ``early_s`` > 0 lets a fresh prediction bring its tick forward by up to that much (at
    most half a period; module docstring); it needs ``peek(now)``, the safety inputs as of
    ``now`` read without side effects, for the check that keeps a fault's reaction within
    one period after a tick that went out early.
    """

    def __init__(self, bus: can.BusABC, profile: VehicleProfile, safety: Safety,
                 inputs: Callable[[float], SafetyInputs], *,
                 on_bus_error: Callable[[float, str], None] | None = None,
                 on_sent: Callable[[SentCommand], None] | None = None,
                 clock: Callable[[], float] = time.time, keep: int = 3000,
                 phase_lock: bool = False, margin_s: float = 0.002,
                 slew_s: float = 0.00025, acquire_s: float | None = None,
                 early_s: float = 0.0, hold_s: float = 0.0,
                 peek: Callable[[float], SafetyInputs] | None = None) -> None:
        spec = profile.command
        if spec is None or spec.kind != "angle":
            kind = "none" if spec is None else spec.kind
            raise ConfigError(f"vehicle profile {profile.name}: the commander needs an angle "
                              f"command (this profile's command is {kind})")
        self.bus, self.safety, self.inputs = bus, safety, inputs
        self.spec = spec
        self.encoder = FrameEncoder(profile.codec())
        self.period = safety.config.command_period_s
        if not 0.0 <= early_s <= self.period / 2 + 1e-12:
            raise ConfigError(f"commander: early_s must be within 0..{self.period / 2:g} s "
                              f"(half the period), got {early_s!r}")
        if not 0.0 <= hold_s <= early_s + 1e-12:
            # held longer, the tick after it could come less than period - early_s later
            raise ConfigError(f"commander: hold_s must be within 0..early_s ({early_s:g} s), "
                              f"got {hold_s!r}")
        if early_s and peek is None:
            raise ConfigError("commander: early ticks need peek(now) for the one-period "
                              "fault check")
        self.early_s, self.hold_s, self.peek = early_s, hold_s, peek
        self.on_bus_error, self.on_sent, self.clock = on_bus_error, on_sent, clock
        self.records: deque[SentCommand] = deque(maxlen=keep)
        self.counts = {"ticks": 0, "sent": 0, "send_errors": 0, "missed_periods": 0,
                       "reanchored": 0, "tick_errors": 0, "early_prediction": 0,
                       "early_check": 0, "peek_errors": 0, "holds": 0, "held_prediction": 0,
                       "hold_expired": 0}
        self.failure: str | None = None  # why the thread ended, if it ended on its own
        self._lateness: deque[float] = deque(maxlen=10_000)
        self.phase_lock, self.margin_s, self.slew_s = phase_lock, margin_s, slew_s
        self.acquire_s = self.period / 4 if acquire_s is None else acquire_s
        self._engaged_once = False  # the fast acquisition ends for good at the first engage
        self._ready: deque[float] = deque(maxlen=20)  # monotonic times predictions were ready
        self._consumed = -math.inf  # the newest ready time when the last tick began
        self._held_for = -math.inf  # the expected ready time the last hold waited for
        self._kick = threading.Event()  # set by note_ready and stop: wakes an early tick
        # how early each tick was due (s before its grid time; negative: held after it)
        self._early: deque[float] = deque(maxlen=10_000)
        self.phase = {"shifts": 0, "shifted_ms": 0.0, "wait_ms": None}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._check_encodable(profile, safety.limits.max_angle_deg)

    def _check_encodable(self, profile: VehicleProfile, max_angle_deg: float) -> None:
        """Build every kind of frame once, so none can fail mid-drive (module docstring)."""
        for enable, angle in ((False, 0.0), (True, max_angle_deg), (True, -max_angle_deg)):
            command = SteerCommand(0.0, enable, angle, EngageState.DISENGAGED, (), None)
            try:
                self.encoder.frame(self.spec.message, self.signals(command), timestamp=0.0)
            except Exception as exc:  # cantools' range and type errors, NaN fixed fields
                what = (f"the command at max_angle_deg = {angle:g} deg" if enable
                        else "the ENABLE=0 command")
                raise ConfigError(f"vehicle profile {profile.name}: {self.spec.message} cannot "
                                  f"carry {what} (command.fixed and the safety file's "
                                  f"limits.max_angle_deg must fit the DBC): "
                                  f"{' '.join(str(exc).split()) or type(exc).__name__}"
                                  ) from None

    def signals(self, command: SteerCommand) -> dict[str, float]:
        """The DBC signal values for ``command`` (angle in the command signal's unit)."""
        value = math.radians(command.angle_deg) / self.spec.factor
        return {**self.spec.fixed, self.spec.value_signal: value,
                self.spec.enable_signal: 1 if command.enable else 0}

    # -- thread ------------------------------------------------------------------------------
    def start(self) -> Commander:
        if self._thread is not None:
            raise RuntimeError("commander already started")
        self._thread = threading.Thread(target=self._run, name="commander", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 1.0) -> None:
        """Stop ticking, then send one last enable=0 command from ``Safety.shutdown``."""
        self._stop.set()
        self._kick.set()
        if self._thread is not None:
            self._thread.join(timeout)
        now = self.clock()
        try:
            command = self.safety.shutdown(now)
        except Exception:  # a broken safety object must not cost the car its final ENABLE=0
            log.exception("commander: safety shutdown failed at %.3f", now)
            command = _disabled(now)
        self._guarded_send(command, now)

    def alive(self) -> bool:
        """True while the thread runs (or was never started); False once it has ended
        without :meth:`stop` having been asked for."""
        thread = self._thread
        return thread is None or thread.is_alive() or self._stop.is_set()

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # noqa: BLE001 - anything: the supervisor must know
            self.failure = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
            log.critical("commander: thread ended: %s", self.failure, exc_info=True)
            now = self.clock()
            self._guarded_send(_disabled(now), now)

    def _loop(self) -> None:
        deadline, last, shift = time.monotonic(), None, 0.0
        while not self._stop.is_set():
            due, trigger = self._wait_until_due(deadline, last)
            if due is None:
                break
            start = last = time.monotonic()
            # before the inputs are read: a prediction posted after this may or may not be
            # in them, and if it is, the next tick's early start carries nothing new (harmless)
            self._consumed = self._ready[-1] if self._ready else -math.inf
            self.tick(TickTiming(max(start - due, 0.0), deadline - due, trigger, shift))
            deadline, shift = self._advance(deadline, due, start)

    def _advance(self, deadline: float, due: float, start: float) -> tuple[float, float]:
        """The next tick's grid time, and how far it was moved from one period after this
        one's (``shift``), after the tick with grid time ``deadline``, due at ``due``, began at
        ``start``: one period on, moved by the phase lock; restarted from ``start`` if the tick
        ran more than half a period late; never sooner than ``period - early_s`` after a
        tick that was held past its grid time began (so no two ticks come closer than that:
        a hold that ran out and then woke late would otherwise leave less; seen in a demo,
        5-9 ms after an expired hold that woke 1-5 ms late)."""
        late = start - max(due, deadline)
        if late > self.period / 2:
            # Too late to keep the grid without two frames nearly back to back: the missed
            # periods are skipped (counted), and the grid restarts from this tick.
            self.counts["missed_periods"] += int(late // self.period)
            self.counts["reanchored"] += 1
            base = start + self.period
        else:
            base = deadline + self.period
        shift = self._phase_shift(base, *self._lock_limits()) if self.phase_lock else 0.0
        if due > deadline:
            shift = max(shift, self._spaced_from(start) - base)
        return base + shift, shift

    def _wait_until_due(self, deadline: float, last: float | None) -> tuple[float | None, str]:
        """Sleep until the next tick is due; returns (when it was due, why), or (None, "")
        once stopped.

        On the grid the tick is due at ``deadline``. With ``early_s``, a prediction that is
        ready within ``early_s`` before the deadline (its window) makes the tick due at once,
        and one ready before the window opens makes it due when the window opens. With
        ``hold_s``, a tick that reaches its deadline with nothing fresh while the camera's
        rhythm says a prediction is due within ``hold_s`` (:meth:`_expects`) waits up to
        ``hold_s`` for it (trigger ``prediction`` if it comes, ``hold`` if not). Either way
        the tick belongs to its own period, so every period carries exactly one command, and
        no tick begins less than ``period - early_s`` after the last (:meth:`window_opens`,
        :meth:`_advance`). A tick can be up to ``period + early_s + hold_s`` after the last,
        so one period after the last tick the safety layer is asked, without stepping it,
        whether the car must be let go (:meth:`Safety.would_disengage`); if so the tick is due
        then, and a fault still reaches the bus within one period of the command before it."""
        watch = bool(self.early_s or self.hold_s)
        opens = self.window_opens(deadline, last)
        final, holding = deadline, False  # the latest the tick may wait; a hold moves it
        check = last + self.period if watch and last is not None else None
        while True:
            now = time.monotonic()
            if self._stop.is_set():
                return None, ""
            ready = None
            if watch:
                self._kick.clear()  # before looking: a note after this wakes the wait below
                ready = self._fresh_ready()
            if not holding and now >= deadline:
                if ready is not None or not self.hold_s or not self._expects(deadline):
                    return deadline, "grid"
                holding, final = True, deadline + self.hold_s
                self.counts["holds"] += 1
            # when a fresh prediction makes the tick due (None: none does, by the hold's end)
            due = None if ready is None else max(ready, opens)
            if due is not None and due > final:
                due = None
            if due is not None and now >= due:
                self.counts["early_prediction" if due < deadline else "held_prediction"] += 1
                return due, "prediction"
            if holding and now >= final:
                self.counts["hold_expired"] += 1
                return final, "hold"
            pending = check if check is not None and check < final else None
            if pending is not None and now >= pending:
                check = pending + self.period
                if self._urgent():
                    self.counts["early_check"] += 1
                    return pending, "check"
                pending = check if check < final else None
            wake = min(t for t in (final, pending, due) if t is not None)
            # Waiting for a prediction, a note wakes the thread at once; with one in hand (its
            # window not yet open) or on the grid alone, only the time does. One wake per tick,
            # plus one for a prediction and one for the check: every wake asks for the GIL.
            if watch and due is None:
                self._kick.wait(wake - now)
            else:
                self._stop.wait(wake - now)

    def window_opens(self, deadline: float, last: float | None) -> float:
        """When the tick due at ``deadline`` may go out for a fresh prediction: ``early_s``
        before it, and never sooner than ``period - early_s`` after the last tick began at
        ``last`` (a late tick does not shorten the gap after it)."""
        opens = deadline - self.early_s
        if last is not None:
            opens = max(opens, self._spaced_from(last))
        return opens

    def _spaced_from(self, last: float) -> float:
        """The soonest a tick may begin after one that began at ``last``."""
        return last + self.period - self.early_s

    def _fresh_ready(self) -> float | None:
        """When the newest prediction became ready, if no tick has begun since."""
        newest = self._ready[-1] if self._ready else None
        return newest if newest is not None and newest > self._consumed else None

    def _expected_ready(self, deadline: float) -> float | None:
        """When the next prediction should be ready (monotonic s), as seen by the tick due at
        ``deadline``: the newest one plus the median interval of the last eight (a dropped
        frame moves that little), one interval further for each time that was overdue by a
        period or more, or had already held a tick in vain (a lost frame holds one tick, not
        every tick after it); None without a rhythm of at least one period (a faster one
        gives every tick its own prediction).

        Projecting from several past frames was tried on the recorded demos' ready times:
        the frames' intervals wander by a few ms (the plant's rendering, the machine's load),
        so older frames projected further forward were worse guides than the newest."""
        recent = np.fromiter(self._ready, dtype=float)[-9:]
        if recent.size < 3:
            return None
        interval = float(np.median(np.diff(recent)))
        if not self.period <= interval <= 1.0:
            return None
        expected = float(recent[-1]) + interval
        spent = max(deadline - self.period, self._held_for)
        if expected <= spent:
            expected += interval * (math.floor((spent - expected) / interval) + 1)
        return expected

    def _expects(self, deadline: float) -> bool:
        """Whether the tick due at ``deadline`` should be held for a prediction: the next is
        expected within ``hold_s`` after the deadline, or is overdue by less than a period
        (:meth:`_expected_ready`). No margin is taken off the hold: the lock keeps the
        expected frames mid-span, and for one expected near its end a hold that runs out
        costs no more than not holding. The expected time is kept: it cannot hold again."""
        expected = self._expected_ready(deadline)
        if expected is None or expected > deadline + self.hold_s:
            return False
        self._held_for = expected
        return True

    def _urgent(self) -> bool:
        """Whether the safety layer would let go of the car now; a peek that fails counts as
        yes (the tick then runs, and faults itself if its inputs fail too)."""
        try:
            now = self.clock()
            return self.safety.would_disengage(now, self.peek(now))
        except Exception:
            self.counts["peek_errors"] += 1
            log.exception("commander: the one-period check failed (ticking now instead)")
            return True

    def note_ready(self, t_monotonic: float | None = None) -> None:
        """A prediction became ready now (or at ``t_monotonic``, ``time.monotonic`` clock):
        what the phase lock aligns the grid with, and what brings a tick forward (with
        ``early_s``). Safe from any thread."""
        self._ready.append(time.monotonic() if t_monotonic is None else t_monotonic)
        self._kick.set()

    def _lock_limits(self) -> tuple[float, float]:
        """(slew, reach) for this tick's :meth:`_phase_shift`: until the safety layer first
        engages (its commands until then are ENABLE=0), ``acquire_s`` per tick over the whole
        period; from then on, for good, ``slew_s`` within a quarter period."""
        if not self._engaged_once and self.safety.state is EngageState.ENGAGED:
            self._engaged_once = True
        return (self.slew_s, 0.25) if self._engaged_once else (self.acquire_s, 0.5)

    def _phase_shift(self, deadline: float, slew: float | None = None,
                     reach: float = 0.5) -> float:
        """How far to move the next deadline (s, negative = earlier): towards the grid phase
        that gives the recent predictions the shortest mean wait for their tick, at most
        ``slew`` (default ``slew_s``) per period. Scheduling only: it never skips or adds a
        tick.

        ``reach``: the phases looked at, within +-``reach`` periods of the current one. The
        whole period (0.5) finds the nearest optimum from any start; once engaged the loop
        looks within a quarter period only. On the 20 ms grid the 100 ms pattern has two
        equal optima half a period apart, and with the predictions' jitter the mean wait of
        the last 20 favours one or the other by chance: searching the whole period, the lock
        hunted between them (about 500 ms of moves in 120 s of jittery frames in
        tests/control/test_phase_lock.py), and while it crossed, one frame of each pair just
        missed its tick and waited a whole period. A quarter period still follows any drift
        of the predictions, a step at a time.

        The mean is over the last 20 predictions (both frames of each 100 ms pattern, with
        the model's jitter): a phase that puts the tick just before a jittery prediction
        costs that frame a whole period, so the best phase leaves room for the jitter; at
        least ``margin_s`` is kept after the latest frames of the shorter-waiting cluster.
        """
        ready = np.fromiter(self._ready, dtype=float)
        if ready.size < 4:
            return 0.0
        period = self.period
        # candidate shifts of the whole grid within the reach, in steps of a quarter slew
        shifts = _CANDIDATES[np.abs(_CANDIDATES) <= reach + 1e-9] * period
        # each prediction's time to the unshifted tick, then for every shift, wrapped into
        # one period with two compares (np.mod on the whole table cost 50 us of a 50 Hz tick);
        # without holds the margin is taken off here, with them it is _risk's
        offset = 0.0 if self.hold_s else self.margin_s
        until = np.mod(deadline - offset - ready, period)[None, :] + shifts[:, None]
        until += period * (until < 0)
        until -= period * (until >= period)
        waits = self._waited(until)
        if self.hold_s:
            waits = waits + self._risk(until)
        # of (nearly) equal phases the nearest: the 100 ms pattern has two equal optima, and
        # hunting between them would move the grid for ever
        cost = waits.mean(axis=1) + 0.02 * np.abs(shifts)
        best = float(shifts[int(np.argmin(cost))])
        wait = self._waited(np.mod(deadline + best - ready, period))
        self.phase["wait_ms"] = float(wait.mean() * 1e3)
        slew = self.slew_s if slew is None else slew
        shift = min(max(best, -slew), slew)
        if abs(best) < 0.5 * period * (_CANDIDATES[1] - _CANDIDATES[0]):  # best: hold still
            return 0.0
        self.phase["shifts"] += 1
        self.phase["shifted_ms"] += shift * 1e3
        return shift

    def _waited(self, until_tick: np.ndarray) -> np.ndarray:
        """What predictions ``until_tick`` s before their tick wait: with early ticks one
        within the tick's window goes out at once, so only the time before it opens; with
        holds, one ready up to ``hold_s`` after a grid time (``until_tick`` >= period -
        hold_s) goes out at once too."""
        if not self.early_s:
            return until_tick
        waits = np.maximum(until_tick - self.early_s, 0.0)
        if self.hold_s:
            waits = np.where(until_tick >= self.period - self.hold_s, 0.0, waits)
        return waits

    def _risk(self, until_tick: np.ndarray) -> np.ndarray:
        """With holds, how close predictions ``until_tick`` s before a grid time are to an
        edge of the span around each grid time that goes out at once (from ``early_s`` before
        it to ``hold_s`` after it): closer than a quarter of the span costs the difference.

        Without this the wait alone would be zero all over the span when ``early_s`` +
        ``hold_s`` is the whole period, and the lock would rest wherever it was. A frame
        just past the late edge costs the most in fact (its hold ran out just before it, and
        the next window opens ``period - early_s`` later), yet margins leaning to that edge
        did worse on the recorded demos' frames (docs/runtime.md), so the cost is symmetric.
        On the 20 ms grid with 20 FPS frames the two frames of each 100 ms lie half a period
        apart, so the cheapest phase puts one 5 ms before its grid time and the other 5 ms
        after its own: each has 5 ms of jitter to spare on either side, where without holds
        the two sat on the window's two edges."""
        period, early, hold = self.period, self.early_s, self.hold_s
        into = np.where(until_tick <= early, until_tick + hold,
                        np.where(until_tick >= period - hold,
                                 until_tick - (period - hold), -1.0))
        span = early + hold
        edge = np.where(into < 0, 0.0, np.minimum(into, span - into))
        return np.maximum(span / 4 - edge, 0.0)

    def tick(self, timing: TickTiming = ON_GRID) -> SentCommand | None:
        """One period's work: ask the safety layer, encode, send. Public for tests and for
        running without the thread. Returns None when the tick failed (then the safety layer
        is faulted and an ENABLE=0 frame went out if the bus took it)."""
        self.counts["ticks"] += 1
        self._lateness.append(timing.lateness)
        self._early.append(timing.early)
        now = self.clock()
        try:
            command = self.safety.step(now, self.inputs(now))
            return self._send(command, now, timing)
        except Exception as exc:  # a bug upstream or an unencodable command: fail safe
            self.counts["tick_errors"] += 1
            reason = f"tick failed: {type(exc).__name__}: {' '.join(str(exc).split())}"
            log.exception("commander: %s at %.3f (ENABLE=0 sent instead)", reason, now)
            try:
                self.safety.fault(now, reason)
            except Exception:
                log.exception("commander: could not fault the safety layer")
            self._guarded_send(_disabled(now), now, timing)
            return None

    def _guarded_send(self, command: SteerCommand, now: float,
                      timing: TickTiming = ON_GRID) -> None:
        """Send ``command`` (an ENABLE=0 one) and never raise: the last resort of a tick."""
        try:
            self._send(command, now, timing)
        except Exception:
            log.exception("commander: could not send ENABLE=0 at %.3f", now)

    def _send(self, command: SteerCommand, now: float,
              timing: TickTiming = ON_GRID) -> SentCommand:
        frame = self.encoder.frame(self.spec.message, self.signals(command), timestamp=now)
        try:
            self.bus.send(frame, timeout=self.period / 2)
            sent = True
            self.counts["sent"] += 1
        except (can.CanError, OSError) as exc:
            sent = False
            self.counts["send_errors"] += 1
            detail = " ".join(str(exc).split()) or type(exc).__name__
            if self.counts["send_errors"] <= 5 or self.counts["send_errors"] % 500 == 0:
                log.warning("commander: send failed (%d so far): %s", self.counts["send_errors"],
                            detail)
            if self.on_bus_error is not None:
                self.on_bus_error(now, f"send failed: {detail}")
        record = SentCommand(now, command, frame, sent, timing.lateness, timing.early,
                             timing.trigger, timing.shift)
        self.records.append(record)
        if self.on_sent is not None:
            self.on_sent(record)
        return record

    def stats(self) -> dict:
        """Counts, the tick lateness (jitter) in ms (mean, p99, max), how early the ticks were
        due (ms before their grid times) and how long the held ones were held (ms after)."""
        early = np.asarray(self._early, dtype=float)
        return {**self.counts, "period_ms": self.period * 1e3, "early_ms": self.early_s * 1e3,
                "hold_ms": self.hold_s * 1e3, "lateness": _spread_ms(self._lateness),
                "early": _spread_ms(np.maximum(early, 0.0)), "held": _spread_ms(-early[early < 0]),
                **({"phase_lock": dict(self.phase)} if self.phase_lock else {})}


def _spread_ms(seconds) -> dict[str, float]:
    """Mean, p99 and max of ``seconds`` in ms ({} when there are none)."""
    ms = np.asarray(seconds, dtype=float) * 1e3
    if not ms.size:
        return {}
    return {"mean_ms": float(ms.mean()), "p99_ms": float(np.percentile(ms, 99)),
            "max_ms": float(ms.max())}


def _disabled(now: float) -> SteerCommand:
    """The ENABLE=0 command the commander falls back to when a tick cannot make its own."""
    return SteerCommand(now, False, 0.0, EngageState.FAULT, ("commander_error",), None)
