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
first frames' waits into the p99 of a short run). What the kit sees: SteerCmd every 20 ms;
before the first engagement a few periods of 15-25 ms, all ENABLE=0; engaged, each period
between 19.75 and 20.25 ms while the lock moves and exactly 20 ms once it holds; nothing else changes
(the same frames, counters and CRCs; every tick still asks the safety layer with the inputs as
of now, so the watchdogs keep their meaning and their one-period reaction). Frames come at 20
FPS and commands at 50 Hz, so the two predictions in each 100 ms fall 10 ms apart on the
20 ms grid: one is sent ``margin_s`` after it is ready, the other ``margin_s`` + 10 ms, instead
of anywhere in 0-20 ms as the grid's phase at start happened to give.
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

__all__ = ["SentCommand", "Commander"]

_CANDIDATES = np.linspace(-0.5, 0.5, 401)  # grid shifts tried by the phase lock, x period

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SentCommand:
    """One tick: the command, the frame, when it was sent (CAN clock, s), and whether it was.

    ``lateness_s``: how far after its deadline the tick ran (the commander's jitter).
    """

    t: float
    command: SteerCommand
    frame: can.Message
    sent: bool
    lateness_s: float


class Commander:
    """Sends ``profile``'s command message every ``safety.config.command_period_s``.

    ``inputs(now)`` returns the safety inputs at ``now`` (e.g. ``InputBoard.snapshot``);
    ``on_bus_error(t, detail)`` is told about failed sends (e.g. ``InputBoard.note_bus_error``);
    ``on_sent(record)`` sees every tick (the run-folder writer). ``clock`` is the CAN clock.
    """

    def __init__(self, bus: can.BusABC, profile: VehicleProfile, safety: Safety,
                 inputs: Callable[[float], SafetyInputs], *,
                 on_bus_error: Callable[[float, str], None] | None = None,
                 on_sent: Callable[[SentCommand], None] | None = None,
                 clock: Callable[[], float] = time.time, keep: int = 3000,
                 phase_lock: bool = False, margin_s: float = 0.002,
                 slew_s: float = 0.00025, acquire_s: float | None = None) -> None:
        spec = profile.command
        if spec is None or spec.kind != "angle":
            kind = "none" if spec is None else spec.kind
            raise ConfigError(f"vehicle profile {profile.name}: the commander needs an angle "
                              f"command (this profile's command is {kind})")
        self.bus, self.safety, self.inputs = bus, safety, inputs
        self.spec = spec
        self.encoder = FrameEncoder(profile.codec())
        self.period = safety.config.command_period_s
        self.on_bus_error, self.on_sent, self.clock = on_bus_error, on_sent, clock
        self.records: deque[SentCommand] = deque(maxlen=keep)
        self.counts = {"ticks": 0, "sent": 0, "send_errors": 0, "missed_periods": 0,
                       "reanchored": 0, "tick_errors": 0}
        self.failure: str | None = None  # why the thread ended, if it ended on its own
        self._lateness: deque[float] = deque(maxlen=10_000)
        self.phase_lock, self.margin_s, self.slew_s = phase_lock, margin_s, slew_s
        self.acquire_s = self.period / 4 if acquire_s is None else acquire_s
        self._engaged_once = False  # the fast acquisition ends for good at the first engage
        self._ready: deque[float] = deque(maxlen=20)  # monotonic times predictions were ready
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
        if self._thread is not None:
            self._thread.join(timeout)
        now = self.clock()
        try:
            command = self.safety.shutdown(now)
        except Exception:  # a broken safety object must not cost the car its final ENABLE=0
            log.exception("commander: safety shutdown failed at %.3f", now)
            command = _disabled(now)
        self._guarded_send(command, now, 0.0)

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
            self._guarded_send(_disabled(now), now, 0.0)

    def _loop(self) -> None:
        deadline = time.monotonic()
        while not self._stop.is_set():
            delay = deadline - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                break
            start = time.monotonic()
            lateness = start - deadline
            self.tick(lateness=max(lateness, 0.0))
            if lateness > self.period / 2:
                # Too late to keep the grid without two frames nearly back to back: the
                # missed periods are skipped (counted), and the grid restarts from this tick.
                self.counts["missed_periods"] += int(lateness // self.period)
                self.counts["reanchored"] += 1
                deadline = start + self.period
            else:
                deadline += self.period
            if self.phase_lock:
                deadline += self._phase_shift(deadline, *self._lock_limits())

    def note_ready(self, t_monotonic: float | None = None) -> None:
        """A prediction became ready now (or at ``t_monotonic``, ``time.monotonic`` clock):
        what the phase lock aligns the grid with. Safe from any thread."""
        self._ready.append(time.monotonic() if t_monotonic is None else t_monotonic)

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
        # each prediction's wait for the unshifted tick, then for every shift, wrapped into
        # one period with two compares (np.mod on the whole table cost 50 us of a 50 Hz tick)
        waits = np.mod(deadline - self.margin_s - ready, period)[None, :] + shifts[:, None]
        waits += period * (waits < 0)
        waits -= period * (waits >= period)
        # of (nearly) equal phases the nearest: the 100 ms pattern has two equal optima, and
        # hunting between them would move the grid for ever
        cost = waits.mean(axis=1) + 0.02 * np.abs(shifts)
        best = float(shifts[int(np.argmin(cost))])
        self.phase["wait_ms"] = float(np.mod(deadline + best - ready, period).mean() * 1e3)
        slew = self.slew_s if slew is None else slew
        shift = min(max(best, -slew), slew)
        if abs(best) < 0.5 * period * (_CANDIDATES[1] - _CANDIDATES[0]):  # best: hold still
            return 0.0
        self.phase["shifts"] += 1
        self.phase["shifted_ms"] += shift * 1e3
        return shift

    def tick(self, lateness: float = 0.0) -> SentCommand | None:
        """One period's work: ask the safety layer, encode, send. Public for tests and for
        running without the thread. Returns None when the tick failed (then the safety layer
        is faulted and an ENABLE=0 frame went out if the bus took it)."""
        self.counts["ticks"] += 1
        self._lateness.append(lateness)
        now = self.clock()
        try:
            command = self.safety.step(now, self.inputs(now))
            return self._send(command, now, lateness)
        except Exception as exc:  # a bug upstream or an unencodable command: fail safe
            self.counts["tick_errors"] += 1
            reason = f"tick failed: {type(exc).__name__}: {' '.join(str(exc).split())}"
            log.exception("commander: %s at %.3f (ENABLE=0 sent instead)", reason, now)
            try:
                self.safety.fault(now, reason)
            except Exception:
                log.exception("commander: could not fault the safety layer")
            self._guarded_send(_disabled(now), now, lateness)
            return None

    def _guarded_send(self, command: SteerCommand, now: float, lateness: float) -> None:
        """Send ``command`` (an ENABLE=0 one) and never raise: the last resort of a tick."""
        try:
            self._send(command, now, lateness)
        except Exception:
            log.exception("commander: could not send ENABLE=0 at %.3f", now)

    def _send(self, command: SteerCommand, now: float, lateness: float) -> SentCommand:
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
        record = SentCommand(now, command, frame, sent, lateness)
        self.records.append(record)
        if self.on_sent is not None:
            self.on_sent(record)
        return record

    def stats(self) -> dict:
        """Counts and the tick lateness (jitter) in ms: mean, p99, max."""
        late = np.asarray(self._lateness, dtype=float) * 1e3
        jitter = ({"mean_ms": float(late.mean()), "p99_ms": float(np.percentile(late, 99)),
                   "max_ms": float(late.max())} if late.size else {})
        return {**self.counts, "period_ms": self.period * 1e3, "lateness": jitter,
                **({"phase_lock": dict(self.phase)} if self.phase_lock else {})}


def _disabled(now: float) -> SteerCommand:
    """The ENABLE=0 command the commander falls back to when a tick cannot make its own."""
    return SteerCommand(now, False, 0.0, EngageState.FAULT, ("commander_error",), None)
