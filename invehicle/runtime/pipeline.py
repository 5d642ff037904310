"""The runtime's threads: reader -> state -> sync -> model -> safety -> commander -> bus.

:class:`Runtime` wires stages it is given (constructor injection, so a test can hand it a
fault-injecting model or bus, and a car another camera) and owns only the threads between
them; docs/runtime.md has the picture. Threads:

* the bus reader's Notifier: frames -> :class:`VehicleReader` -> field updates into the
  estimator and the input board; the run folder's bus-log listener; E2E verdicts into
  :class:`E2EWatch`;
* ``camera``: ``read`` -> :class:`FrameStateAligner` (live, causal) -> ``note_frame`` -> a
  one-slot mailbox to the model (newest wins; a replaced frame is counted ``model_skipped``);
* ``model``: ``predictor.step`` on the newest aligned frame -> ``note_prediction`` (the
  frame's capture time, so the prediction timeout covers frame age plus inference);
* the commander (50 Hz, absolute deadlines): ``inputs(now)`` -> safety -> SteerCmd;
* the run folder's writer.

Commands keep to the commander's fixed-period grid, one per period (no extra send on a fresh
prediction): the kit, the jitter figure and the watchdog all see one frame per period. The
grid is phase-locked to the predictions (:class:`~invehicle.control.commander.Commander`'s
``phase_lock``: the model thread reports each prediction's ready time), and a fresh
prediction may bring its period's tick forward by up to the safety file's ``early_ms`` (half
a period by default), so the wait between a prediction and the command that carries it
(``lat_tick_ms``) is a few ms for both frames of each pair, rather than about 2 and 12 ms on
the locked grid alone, or 0-20 ms by the phase the grid had at start. The commander's check
between ticks reads the inputs through :meth:`Runtime._peek_inputs`, which consumes nothing.

The predictor is reset only after a gap longer than ``max_gap_s``: a reset costs
``receptive_frames - 1`` frames without a prediction (250 ms for Deep Steering, more than the
150 ms prediction timeout), so resetting on every conflated or late frame would disengage the
car for one lost frame. Shorter gaps are counted (``frames_skipped``) and stepped over.
"""

from __future__ import annotations

import logging
import math
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import replace

import can

from ..bus.reasons import Reason
from ..bus.txguard import TxGuard
from ..camera.frame import CameraSource, Frame
from ..control.commander import Commander, SentCommand
from ..control.inputs import InputBoard
from ..control.safety import Safety, SafetyInputs, Transition
from ..sync import AlignedFrame, FrameStateAligner
from ..vehicle.fields import FieldUpdate
from ..vehicle.live import VehicleReader
from ..vehicle.profile import VehicleProfile
from ..vehicle.state import StateEstimator
from .latency import CommandMatcher, LatencyStats
from .predictor import Predictor
from .runfolder import RunFolder

__all__ = ["E2EWatch", "Runtime"]

log = logging.getLogger(__name__)

_E2E_REASONS = frozenset({Reason.BAD_CRC, Reason.BAD_COUNTER})


class E2EWatch:
    """Per tick: the longest run of consecutive E2E failures since the last tick, and the most
    E2E failures of one message among its last ``window`` frames.

    The reader's run counter restarts at the next good frame, so an injector that slips five
    bad frames between two good ones (10 ms apart) would be invisible to a check that only
    reads the current value at 50 Hz; this keeps the peak between two ticks as well. And a
    pattern of four bad frames and one good one, repeated, never makes a run of five: the
    window count catches it (the safety layer's ``e2e_window_failures``).
    """

    def __init__(self, reader: VehicleReader, messages: frozenset[str], window: int = 50) -> None:
        self.reader, self.messages = reader, messages
        self._lock = threading.Lock()
        self._peak = 0
        self._windows: dict[str, deque[bool]] = {m: deque(maxlen=window) for m in messages}

    def on_verdict(self, verdict: object) -> None:
        message = getattr(verdict, "message", None)
        if message not in self.messages:
            return
        failed = getattr(verdict, "reason", None) in _E2E_REASONS
        with self._lock:
            self._windows[message].append(failed)
        if getattr(verdict, "reason", None) is not None:
            run = self.reader.e2e_failure_run(message)
            with self._lock:
                self._peak = max(self._peak, run)

    def peek(self, current: dict[str, int]) -> tuple[int, int]:
        """What :meth:`take` would return now, leaving the peak for the next tick."""
        now = max((run for m, run in current.items() if m in self.messages), default=0)
        with self._lock:
            return (max(self._peak, now),
                    max((sum(w) for w in self._windows.values()), default=0))

    def take(self, current: dict[str, int]) -> tuple[int, int]:
        now = max((run for m, run in current.items() if m in self.messages), default=0)
        with self._lock:
            peak, self._peak = max(self._peak, now), now
            window = max((sum(w) for w in self._windows.values()), default=0)
        return peak, window


class _Mailbox:
    """One slot, newest wins; ``put`` returns True when it replaced an unread frame."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: tuple[AlignedFrame, dict] | None = None

    def put(self, item: tuple[AlignedFrame, dict]) -> bool:
        with self._cond:
            replaced = self._item is not None
            self._item = item
            self._cond.notify()
            return replaced

    def take(self, timeout: float) -> tuple[AlignedFrame, dict] | None:
        with self._cond:
            if self._item is None:
                self._cond.wait(timeout)
            item, self._item = self._item, None
            return item


class Runtime:
    """The in-vehicle pipeline over injected stages; see the module docstring.

    ``bus``: an open python-can bus (not closed here); ``camera``: a CameraSource (closed at
    stop); ``predictor``: see :class:`~.predictor.Predictor`; ``folder``: the run folder
    (started and closed here). ``clock``: the CAN clock (Unix-epoch seconds).
    """

    def __init__(self, profile: VehicleProfile, bus: can.BusABC, camera: CameraSource,
                 predictor: Predictor, safety: Safety, folder: RunFolder, *,
                 estimator: StateEstimator | None = None,
                 aligner: FrameStateAligner | None = None, camera_offset_s: float = 0.0,
                 max_gap_s: float = 0.25, max_late_s: float = 0.2,
                 kernel_filters: bool = False,
                 clock: Callable[[], float] = time.time, phase_lock: bool = True) -> None:
        self.profile, self.bus, self.camera, self.predictor = profile, bus, camera, predictor
        self.safety, self.folder, self.clock = safety, folder, clock
        self.estimator = estimator or StateEstimator(profile)
        self.aligner = aligner or FrameStateAligner(self.estimator, mode="live",
                                                    offset_s=camera_offset_s, clock=clock,
                                                    max_late_s=max_late_s)
        self.max_gap_s, self.kernel_filters = max_gap_s, kernel_filters
        self.reader = VehicleReader(profile, clock=clock)
        self.board = InputBoard(self.estimator, clock=clock)
        self.e2e = E2EWatch(self.reader, profile.watched_messages, safety.config.e2e_window)
        self.latency = LatencyStats()
        self.matcher = CommandMatcher(self._emit_frame, clock=clock)
        self.tx = TxGuard(bus, profile.command_keys(), "invehicle run")
        self.commander = Commander(self.tx, profile, safety, self._inputs,
                                   on_bus_error=self.board.note_bus_error,
                                   on_sent=self._on_sent, clock=clock,
                                   phase_lock=phase_lock, early_s=safety.config.early_s,
                                   hold_s=safety.config.hold_s, peek=self._peek_inputs)
        self.counts: Counter = Counter()
        self.scheduling = "normal"  # what the builder was granted (see invehicle/realtime.py)
        self.started: float | None = None
        self._engaged_since: float | None = None
        self._engaged_s = 0.0
        self._bus_errors_seen = 0
        self._tick_inputs: SafetyInputs | None = None
        self._tick_reader_t: float | None = None
        self._stop = threading.Event()
        self._mailbox = _Mailbox()
        self._threads: list[threading.Thread] = []
        self.closers: list[Callable[[], None]] = []  # run at the end of stop (owned buses)
        self._lock = threading.Lock()
        self.failure: str | None = None  # why the supervisor stopped the run, if it did
        self._died: dict[str, str] = {}

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> Runtime:
        self.started = self.clock()
        if self.profile.unprotected:
            log.warning("vehicle profile %s: %s carry no checksum or counter (declared "
                        "e2e = \"none\"): their frames are accepted unchecked",
                        self.profile.name, ", ".join(sorted(self.profile.unprotected)))
        sys.setswitchinterval(0.001)  # a waiting commander gets the GIL within 1 ms, not 5
        self.reader.subscribe_fields(self._on_field)
        self.reader.subscribe(self.e2e.on_verdict)
        self.safety.listeners.append(self._on_transition)
        self._warm_up()
        self.folder.start()
        notifier = self.reader.start(self.bus, kernel_filters=self.kernel_filters)
        notifier.add_listener(self.folder.listener)
        self.commander.start()
        for name, body in (("camera", self._camera_frames), ("model", self._model_frames)):
            thread = threading.Thread(target=self._guarded, args=(name, body), name=name,
                                      daemon=True)
            thread.start()
            self._threads.append(thread)
        log.info("runtime started (%s)", self.scheduling)
        return self

    def _warm_up(self) -> None:
        """A few blank frames through the model before going live: the first steps of a
        fresh torch model allocate and take tens of milliseconds; the car's should not."""
        import numpy as np

        blank = np.zeros((240, 320, 3), np.uint8)
        t0 = time.perf_counter()
        try:
            for _ in range(max(int(getattr(self.predictor, "receptive_frames", 1)), 1) + 2):
                self.predictor.step(blank, None)
        except Exception:  # a model that cannot step shows at the first real frame, counted
            log.exception("model warm-up failed")
        self.predictor.reset()
        log.info("model warm-up %.0f ms", (time.perf_counter() - t0) * 1e3)

    def stop(self) -> dict:
        """Stop cleanly: enable=0 goes out last, then every file is completed."""
        self._stop.set()
        self.commander.stop()
        for thread in self._threads:
            thread.join(2.0)
        self.reader.stop()
        try:
            self.camera.close()
        except Exception:  # closing a broken source must not lose the run folder
            log.exception("camera close failed")
        self.matcher.flush()
        self.folder.close()  # every row on disk before the final figures read them back
        summary = self.summary(final=True)
        summary["angle_vs_bus"] = self._angle_vs_bus()
        self.folder.write_summary(summary)
        for close in self.closers:
            close()
        return summary

    def _angle_vs_bus(self) -> dict:
        from .report import angle_vs_bus

        try:
            return angle_vs_bus(self.folder.root, self.profile)
        except Exception as exc:  # figures must not cost the run folder its final summary
            log.exception("angle RMSE from the run folder failed")
            return {"error": f"{type(exc).__name__}: {exc}"}

    def wait(self, timeout: float | None = None) -> bool:
        """Block until :meth:`request_stop` (True), ``timeout`` (False), or a worker thread's
        death (True, with :attr:`failure` set): this loop is the runtime's supervisor."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return False
            if self._stop.wait(_SUPERVISE_S if left is None else min(_SUPERVISE_S, left)):
                return True
            problem = self.supervise()
            if problem is not None:
                self.failure = problem
                log.critical("runtime: %s; stopping (ENABLE=0 goes out last)", problem)
                self._stop.set()
                return True

    def supervise(self) -> str | None:
        """What is wrong with the threads, or None: the commander or a worker has ended."""
        if not self.commander.alive():
            return f"the commander thread died ({self.commander.failure or 'no reason'})"
        for thread in self._threads:
            if not thread.is_alive() and not self._stop.is_set():
                why = self._died.get(thread.name, "ended")
                return f"the {thread.name} thread died ({why})"
        return None

    def request_stop(self) -> None:
        """Ask :meth:`wait` to return (safe from a signal handler)."""
        self._stop.set()

    # -- reader side (Notifier thread) -------------------------------------------------------
    def _on_field(self, update: FieldUpdate) -> None:
        self.estimator.update(update)
        self.board.note_field(update)

    # -- commander side ----------------------------------------------------------------------
    def _inputs(self, now: float) -> SafetyInputs:
        health = self.reader.health()
        if health.bus_errors > self._bus_errors_seen:
            self._bus_errors_seen = health.bus_errors
            self.board.note_bus_error(now, f"receive: {health.last_bus_error}")
        self.board.note_e2e(*self.e2e.take(health.e2e_failure_runs))
        inputs = self.board.snapshot(now)
        self._tick_inputs = inputs  # read back by _on_sent, on this same thread
        # the newest reader fact this tick acted on: a field on the board, or a checked frame
        # or bus error in the health read above (each stamped together with what it carries)
        times = [t for t in (inputs.reader_t, health.handled_t) if t is not None]
        self._tick_reader_t = max(times) if times else None
        return inputs

    def _peek_inputs(self, now: float) -> SafetyInputs:
        """The inputs a tick at ``now`` would see, read without taking anything: the
        commander's one-period check between ticks (it must not consume the E2E peak or the
        bus-error count the next tick acts on)."""
        health = self.reader.health()
        run, window = self.e2e.peek(health.e2e_failure_runs)
        inputs = replace(self.board.snapshot(now), e2e_failure_run=run,
                         e2e_window_failures=window)
        if health.bus_errors > self._bus_errors_seen:  # not yet on the board
            inputs = replace(inputs, bus_error_t=now)
        return inputs

    def _on_sent(self, record: SentCommand) -> None:
        t_sent = self.clock()
        inputs, self._tick_inputs = self._tick_inputs, None  # None: the shutdown frame
        reader_t, self._tick_reader_t = self._tick_reader_t, None
        prediction_t = None if inputs is None else inputs.prediction_t
        self.matcher.sent(record, t_sent, prediction_t)
        cmd = record.command
        row = {"t": record.t, "t_sent": t_sent, "enable": cmd.enable, "angle_deg": cmd.angle_deg,
               "target_deg": cmd.target_deg, "state": cmd.state.value,
               "failed": "|".join(cmd.failed), "lateness_ms": record.lateness_s * 1e3,
               "sent": record.sent, "prediction_t": prediction_t, "reader_t": reader_t,
               "early_ms": record.early_s * 1e3, "shift_ms": record.shift_s * 1e3,
               "trigger": record.trigger}
        self.folder.command(row, record.frame if record.sent else None)

    def _on_transition(self, transition: Transition) -> None:
        now = transition.t
        with self._lock:
            if transition.to_state.value == "engaged":
                self._engaged_since = now
            elif self._engaged_since is not None:
                self._engaged_s += now - self._engaged_since
                self._engaged_since = None
        self.folder.transition(transition.as_dict())

    def _guarded(self, name: str, body) -> None:
        """A worker thread's body; an exception there is a bug: the thread ends, its input
        ages, the safety layer faults on the timeout, and the supervisor (:meth:`wait`)
        stops the run with the reason (counted and logged, not silent)."""
        try:
            body()
        except Exception as exc:
            self.counts["thread_died"] += 1
            self._died[name] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
            log.exception("runtime: the %s thread died (steering will time out)", name)

    # -- camera thread -----------------------------------------------------------------------
    def _camera_frames(self) -> None:
        while not self._stop.is_set():
            started = time.monotonic()
            try:
                frame = self.camera.read(timeout=0.05)
            except Exception:  # a broken source: count, back off, keep the watchdogs running
                self._count_error("camera_errors", "camera read failed")
                self._stop.wait(0.05)
                continue
            if frame is None:
                self._stop.wait(max(0.0, 0.05 - (time.monotonic() - started)))
                continue
            self._on_frame(frame)

    def _on_frame(self, frame: Frame) -> None:
        t_received = self.clock()
        self.counts["frames_received"] += 1
        aligned = self.aligner.align(frame, now=t_received)
        t_aligned = self.clock()
        t_frame = frame.capture_ns / 1e9 + self.aligner.offset_s
        row = {"capture_ns": frame.capture_ns, "seq": frame.seq, "t_frame": t_frame,
               "t_received": t_received, "lat_receive_ms": (t_received - t_frame) * 1e3}
        if aligned is None:
            self.counts["frames_dropped_sync"] += 1
            row["flags"] = "dropped_by_sync"
            self._emit_frame(row)
            return
        self.board.note_frame(aligned.t)
        row.update(t_aligned=t_aligned, lat_align_ms=(t_aligned - t_received) * 1e3)
        _state_columns(row, aligned)
        if self._mailbox.put((aligned, row)):
            self.counts["model_skipped"] += 1

    # -- model thread ------------------------------------------------------------------------
    def _model_frames(self) -> None:
        last_t: float | None = None
        while not self._stop.is_set():
            item = self._mailbox.take(timeout=0.1)
            if item is None:
                continue
            aligned, row = item
            flags = [row["flags"]] if row.get("flags") else []
            if last_t is None or aligned.t - last_t > self.max_gap_s:
                self.predictor.reset()
                self.counts["model_resets"] += 1
                flags.append("reset")
            elif aligned.t - last_t > 1.5 / 20.0:
                self.counts["frames_skipped"] += 1
                flags.append("gap")
            last_t = aligned.t
            self._predict(aligned, row, flags)

    def _predict(self, aligned: AlignedFrame, row: dict, flags: list[str]) -> None:
        t_start = self.clock()
        try:
            pred = self.predictor.step(aligned.frame.image, self._feedback(aligned))
        except Exception:
            self._count_error("model_errors", "model step failed")
            row.update(t_model_start=t_start, flags="|".join(flags + ["model_error"]))
            self._emit_frame(row)
            return
        t_pred = self.clock()
        row.update(t_model_start=t_start, t_predicted=t_pred, ready=bool(pred.ready),
                   pred_angle=float(pred.angle_rad), pred_speed=float(pred.speed_mps),
                   pred_torque=float(pred.torque), lat_queue_ms=(t_start - row["t_aligned"]) * 1e3,
                   lat_model_ms=(t_pred - t_start) * 1e3,
                   lat_to_prediction_ms=(t_pred - row["t_frame"]) * 1e3, flags="|".join(flags))
        if not pred.ready:
            self.counts["not_ready"] += 1
            self._emit_frame(row)
            return
        self.counts["predictions"] += 1
        if not math.isfinite(pred.angle_rad):
            self.counts["predictions_not_finite"] += 1
        self.matcher.expect(aligned.t, row)  # before posting: no tick can carry it unseen
        self.board.note_prediction(aligned.t, float(pred.angle_rad))
        self.commander.note_ready()  # the phase lock aligns the grid with this moment

    def _feedback(self, aligned: AlignedFrame) -> tuple[float, float, float] | None:
        state = aligned.state
        if state is None or self.predictor.feedback_mode != "measured":
            return None
        return (state.speed, state.torque, state.angle)

    def _emit_frame(self, row: dict) -> None:
        self.latency.add(row)
        self.folder.frame(row)

    def _count_error(self, key: str, what: str) -> None:
        self.counts[key] += 1
        if self.counts[key] <= 5 or self.counts[key] % 1000 == 0:
            log.exception("%s (%d so far)", what, self.counts[key])

    # -- numbers -----------------------------------------------------------------------------
    def engaged_s(self, now: float) -> float:
        with self._lock:
            running = 0.0 if self._engaged_since is None else now - self._engaged_since
            return self._engaged_s + running

    def summary(self, final: bool = False) -> dict:
        """Everything counted so far (the run folder writes it every second and at exit)."""
        from .summary import runtime_summary

        return runtime_summary(self, final=final)


_SUPERVISE_S = 0.05  # how often the main thread looks at the others


def _state_columns(row: dict, aligned: AlignedFrame) -> None:
    state = aligned.state
    if state is None:
        row["flags"] = "no_state"
        return
    row.update(state_angle=state.angle, state_rate=state.angle_rate, state_speed=state.speed,
               state_accel=state.accel, state_torque=state.torque,
               state_age_max_ms=state.max_age * 1e3)
