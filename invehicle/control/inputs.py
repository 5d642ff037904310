"""The board the pipeline's threads post their latest facts to, and the safety layer reads.

The bus reader posts driver torque and flags (on its Notifier thread), the camera/aligner
thread posts frame times, the model thread posts predictions, the commander and reader post
bus errors; the commander takes one consistent :class:`~.safety.SafetyInputs` per tick with
:meth:`InputBoard.snapshot`. Posting is a few assignments under a lock, so no producer can
stall the commander, and a producer that hangs simply stops refreshing its timestamp - which
is exactly what the safety layer's timeouts watch.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import replace

from ..sync import StateSource
from ..vehicle.fields import FieldUpdate
from .safety import SafetyInputs

__all__ = ["InputBoard"]

log = logging.getLogger(__name__)

_FLAGS = {"override": "override_flag", "kit_fault": "kit_fault"}


class InputBoard:
    """Latest inputs, thread-safe; ``states`` gives the vehicle state at the snapshot time.

    ``e2e_failure_run``: optional callable returning the current longest run of consecutive
    E2E failures (e.g. ``lambda: max(reader.health().e2e_failure_runs.values(), default=0)``),
    read at each snapshot so it is never older than the tick. ``clock`` stamps each reader
    post (``SafetyInputs.reader_t``) under the same lock as its value, so a snapshot that
    holds a value also holds a time no earlier than when that value arrived.
    """

    def __init__(self, states: StateSource,
                 e2e_failure_run: Callable[[], int] | None = None, *,
                 clock: Callable[[], float] = time.time) -> None:
        self.states = states
        self.e2e_failure_run = e2e_failure_run
        self.clock = clock
        self._lock = threading.Lock()
        self._inputs = SafetyInputs()

    def _set(self, **changes: object) -> None:
        with self._lock:
            self._inputs = replace(self._inputs, **changes)

    def note_field(self, update: FieldUpdate) -> None:
        """A reader field/flag update: torque (raw, unfiltered) and the profile's flags."""
        if update.field == "torque":
            changes: dict[str, object] = {"driver_torque": update.value}
        elif update.field in _FLAGS:
            changes = {_FLAGS[update.field]: bool(update.value)}
        else:
            return
        with self._lock:
            self._inputs = replace(self._inputs, reader_t=self.clock(), **changes)

    def note_frame(self, t: float) -> None:
        """A camera frame was aligned; ``t`` its capture time on the CAN clock (s)."""
        self._set(frame_t=t)

    def note_prediction(self, t: float, angle: float) -> None:
        """The model predicted steering-wheel ``angle`` (rad) for the frame captured at ``t``."""
        self._set(prediction_t=t, prediction_angle=angle)

    def note_e2e(self, run: int, window_failures: int = 0) -> None:
        """The current longest E2E failure run (when no ``e2e_failure_run`` callable is
        given), and the most failures of one message within the safety layer's window."""
        self._set(e2e_failure_run=run, e2e_window_failures=window_failures)

    def note_bus_error(self, t: float, detail: str) -> None:
        """The bus failed at ``t`` (a send or receive error)."""
        log.warning("bus error at %.3f: %s", t, detail)
        self._set(bus_error_t=t)

    def snapshot(self, now: float) -> SafetyInputs:
        """The inputs as of ``now``, with the vehicle state predicted to ``now``."""
        with self._lock:
            inputs = self._inputs
        changes: dict[str, object] = {"state": self.states.state_at(now)}
        if self.e2e_failure_run is not None:
            changes["e2e_failure_run"] = int(self.e2e_failure_run())
        return replace(inputs, **changes)
