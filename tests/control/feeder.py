"""The threads around the commander, played in tests: the bus reader posting fresh vehicle
state at 100 Hz, the camera and the model posting frames and predictions at 20 Hz; and the
commander with its safety layer, estimator and input board, as the runtime wires them."""

from __future__ import annotations

import math
import threading
import time

import can

from invehicle.control.commander import Commander
from invehicle.control.inputs import InputBoard
from invehicle.control.limits import load_safety_config
from invehicle.control.safety import EngageState, Safety
from invehicle.vehicle.fields import FieldUpdate
from invehicle.vehicle.profile import load_profile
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


DBW = load_profile("dbw")


def rig(bus: can.BusABC, early: bool = False, hold: bool = False, **config):
    """Safety, estimator, board and commander; with ``early``, the runtime's early ticks (a
    fresh prediction brings its tick forward; the Feeder must then be given the commander),
    with ``hold`` also its held ticks (a tick waits for a prediction the rhythm says is due)."""
    cfg = load_safety_config(auto_engage=True, recover_hold_s=0.1, **config)
    safety = Safety(cfg, DBW.override_torque)
    estimator = StateEstimator(DBW)
    board = InputBoard(estimator)
    commander = Commander(bus, DBW, safety, board.snapshot, on_bus_error=board.note_bus_error,
                          early_s=cfg.early_s if early else 0.0,
                          hold_s=cfg.hold_s if hold else 0.0, peek=board.snapshot,
                          phase_lock=early)
    return safety, estimator, board, commander


def run_engaged(safety: Safety, estimator: StateEstimator, board: InputBoard,
                commander: Commander, seconds: float) -> tuple[list, Feeder]:
    """Start ``commander`` fed by a :class:`Feeder` that notes each prediction to it, drive
    ``seconds`` once engaged, stop; returns the sent ticks (not stop()'s last frame) and the
    feeder."""
    with Feeder(board, estimator, commander=commander) as feeder:
        commander.start()
        wait_until(lambda: safety.state is EngageState.ENGAGED)
        time.sleep(seconds)
        commander.stop()
    return [r for r in commander.records if r.sent][:-1], feeder
