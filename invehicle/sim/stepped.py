"""The runtime itself, without its threads, stepped by the lock-step evaluator.

:class:`~invehicle.runtime.pipeline.Runtime` joins its stages with threads and the wall clock
(a Notifier, camera and model threads, the commander's 50 Hz deadlines). The lock-step
evaluator needs exactly that runtime, in simulated time and on one thread, so that a run is a
pure function of the seed and the checkpoint. :class:`SteppedRuntime` *is* a ``Runtime``
(same constructor, same estimator, aligner, E2E watch, input board, transmit guard, commander,
latency matcher and summary), given a clock the caller sets; only what the threads do is
called by the caller instead:

* :meth:`receive`: a frame off the bus into the reader (what the Notifier thread does);
* :meth:`step_frame`: one camera frame through ``Runtime._on_frame`` (alignment, frame time)
  and ``Runtime._predict`` (model step with the Kalman state at capture as feedback,
  prediction onto the board), with the model thread's reset-after-a-gap rule;
* :meth:`tick`: one :meth:`Commander.tick` (safety step, SteerCmd onto the bus).

Its estimator is the runtime's :class:`StateEstimator` with F and Q remembered per exact ``dt``
(:class:`_RememberingEstimator`): in simulated time the same few dts recur, and building
F and Q (scipy's block_diag, filterpy's Q_continuous_white_noise) was a third of the loop's
time. The arrays are the ones ``transition`` returns, made read-only, so the filter's numbers
are bit for bit those of the uncached estimator.

Nothing is written unless a :class:`~invehicle.runtime.runfolder.RunFolder` is handed in (then
it gets the runtime's own frames.csv, commands.csv, bus.log and transitions.jsonl, which is what
``plot_angles`` reads); the final summary is ``Runtime.summary``'s.
"""

from __future__ import annotations

from typing import Any

import can
import numpy as np

from ..camera.frame import Frame
from ..control.commander import SentCommand
from ..control.safety import Safety
from ..runtime.pipeline import Runtime
from ..runtime.predictor import Predictor
from ..runtime.runfolder import RunFolder
from ..vehicle.profile import VehicleProfile
from ..vehicle.state import StateEstimator

__all__ = ["SteppedRuntime"]

_FRAME_PERIOD_S = 1.0 / 20.0  # the model thread's "gap" threshold is 1.5 frame periods


class _HandedFrames:
    """The camera stage's place: frames are handed in, so none is read here or lost."""

    def __init__(self) -> None:
        self.received = 0

    def read(self, timeout: float | None = None) -> None:  # noqa: ARG002 - CameraSource
        return None

    def close(self) -> None:
        """Nothing to close."""

    def stats(self) -> dict[str, int]:
        return {"received": self.received, "dropped": 0}


class _Drop(can.Listener):
    def on_message_received(self, msg: can.Message) -> None:
        """Dropped."""


class _NoFolder:
    """A run folder that keeps nothing (no run folder was asked for)."""

    root = None
    summary_fn = None

    def __init__(self) -> None:
        self.listener = _Drop()

    def start(self) -> _NoFolder:
        return self

    def frame(self, row: dict) -> None:
        """Dropped."""

    def command(self, row: dict, msg: can.Message | None) -> None:
        """Dropped."""

    def transition(self, record: dict) -> None:
        """Dropped."""

    def close(self) -> None:
        """Nothing to close."""

    def write_summary(self, summary: dict) -> None:
        """Dropped."""


class _RememberingEstimator(StateEstimator):
    """The runtime's estimator, with ``transition(dt)`` remembered per exact ``dt``."""

    _KEEP = 512

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._transitions: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        known = self._transitions.get(dt)
        if known is None:
            if len(self._transitions) >= self._KEEP:
                self._transitions.clear()
            f, q = super().transition(dt)
            f.flags.writeable = q.flags.writeable = False  # shared: nobody may change them
            known = self._transitions[dt] = (f, q)
        return known


class SteppedRuntime(Runtime):
    """See the module docstring. ``bus``: the runtime's end of the wire; ``folder``: a run
    folder to fill, or None for none."""

    def __init__(self, profile: VehicleProfile, bus: can.BusABC, predictor: Predictor,
                 safety: Safety, *, camera_offset_s: float = 0.0, max_gap_s: float = 0.25,
                 folder: RunFolder | None = None) -> None:
        self.now = 0.0
        super().__init__(profile, bus, _HandedFrames(), predictor, safety,
                         folder if folder is not None else _NoFolder(),  # type: ignore[arg-type]
                         estimator=_RememberingEstimator(profile),
                         camera_offset_s=camera_offset_s, max_gap_s=max_gap_s,
                         clock=lambda: self.now)
        self.scheduling = "lock-step (simulated time)"
        self._last_frame_t: float | None = None

    def start_stepped(self, now: float) -> SteppedRuntime:
        """What :meth:`Runtime.start` wires, without its threads (and without the model
        warm-up, which only matters for wall-clock latency)."""
        self.now = self.started = now
        self.reader.subscribe_fields(self._on_field)
        self.reader.subscribe(self.e2e.on_verdict)
        self.safety.listeners.append(self._on_transition)
        self.folder.start()
        return self

    def receive(self, msg: can.Message) -> None:
        """One frame off the bus, at its receive time (the Notifier's work)."""
        self.now = msg.timestamp
        self.reader.on_message_received(msg)
        self.folder.listener.on_message_received(msg)

    def step_frame(self, frame: Frame, now: float) -> dict[str, Any] | None:
        """The camera and model threads' work on ``frame``, arriving at ``now``; returns its
        frames.csv row (None if the aligner dropped it)."""
        self.now = now
        self.camera.received += 1  # type: ignore[attr-defined]
        self._on_frame(frame)
        item = self._mailbox.take(timeout=0.0)
        if item is None:
            return None
        aligned, row = item
        flags = [row["flags"]] if row.get("flags") else []
        last = self._last_frame_t  # Runtime._model_frames' rule, one frame at a time
        if last is None or aligned.t - last > self.max_gap_s:
            self.predictor.reset()
            self.counts["model_resets"] += 1
            flags.append("reset")
        elif aligned.t - last > 1.5 * _FRAME_PERIOD_S:
            self.counts["frames_skipped"] += 1
            flags.append("gap")
        self._last_frame_t = aligned.t
        self._predict(aligned, row, flags)
        return row

    def tick(self, now: float) -> SentCommand | None:
        """One commander period at ``now``."""
        self.now = now
        return self.commander.tick()

    def close(self, now: float) -> dict:
        """:meth:`Runtime.stop` without threads to join: the last enable=0 command, rows still
        waiting for a command, the run folder closed; returns the final summary."""
        self.now = now
        self._stop.set()
        self.commander.stop(timeout=0.0)
        self.matcher.flush()
        self.folder.close()
        summary = self.summary(final=True)
        self.folder.write_summary(summary)
        return summary
