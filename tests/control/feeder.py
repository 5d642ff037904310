"""The threads around the commander, played in tests: the bus reader posting fresh vehicle
state at 100 Hz, the camera and the model posting frames and predictions at 20 Hz."""

from __future__ import annotations

import math
import threading
import time

from invehicle.control.commander import Commander
from invehicle.control.inputs import InputBoard
from invehicle.vehicle.fields import FieldUpdate
from invehicle.vehicle.state import StateEstimator


class Feeder:
    """Plays the reader, camera and model threads: fresh state at 100 Hz, frames and
    predictions at 20 Hz, until told to stop one of them. With ``commander``, each prediction
    is posted to the board and then noted by the commander, as the runtime's model thread
    does (what early ticks and the phase lock act on)."""

    def __init__(self, board: InputBoard, estimator: StateEstimator,
                 target: float = math.radians(4.0), commander: Commander | None = None) -> None:
        self.board, self.estimator, self.target = board, estimator, target
        self.commander = commander
        self.predicting = threading.Event()
        self.predicting.set()
        self.last_prediction_t = math.nan
        self.noted: list[float] = []  # when each prediction was posted (CAN clock)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        k = 0
        while not self._stop.wait(0.01):
            now = time.time()
            for field, value in (("angle", math.radians(3.0)), ("speed", 12.0), ("torque", 0.2)):
                update = FieldUpdate(now, field, value, "test", None)
                self.estimator.update(update)
                self.board.note_field(update)
            k += 1
            if k % 5 == 0:
                self.board.note_frame(now - 0.02)
                if self.predicting.is_set():
                    self.last_prediction_t = now - 0.02
                    self.board.note_prediction(self.last_prediction_t, self.target)
                    self.noted.append(time.time())
                    if self.commander is not None:
                        self.commander.note_ready()

    def __enter__(self) -> Feeder:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def wait_until(predicate, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "condition not reached in time"
        time.sleep(0.005)
