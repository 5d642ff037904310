"""The input board: what producers post is what the safety layer sees, state predicted to now."""

from __future__ import annotations

import math

import pytest

from invehicle.control.inputs import InputBoard
from invehicle.vehicle.fields import FieldUpdate
from invehicle.vehicle.state import StateEstimator


def field(t: float, name: str, value: float) -> FieldUpdate:
    return FieldUpdate(t, name, value, "SteerReport1", None)


def test_posts_reach_the_snapshot_and_state_is_predicted_to_now() -> None:
    est = StateEstimator()
    board = InputBoard(est)
    assert board.snapshot(10.0).state is None  # nothing measured: deny by default downstream
    for update in (field(10.0, "angle", 0.1), field(10.0, "speed", 12.0),
                   field(10.0, "torque", 2.5), field(10.0, "override", 1.0),
                   field(10.0, "kit_fault", 0.0), field(10.0, "yaw", 3.0)):
        est.update(update)
        board.note_field(update)
    board.note_frame(9.98)
    board.note_prediction(9.97, math.radians(5.0))
    board.note_e2e(3)
    board.note_bus_error(9.5, "send failed")
    snap = board.snapshot(10.05)
    assert snap.state.t == 10.05 and snap.state.age["angle"] == pytest.approx(0.05)
    assert (snap.driver_torque, snap.override_flag, snap.kit_fault) == (2.5, True, False)
    assert (snap.frame_t, snap.prediction_t) == (9.98, 9.97)
    assert snap.prediction_angle == math.radians(5.0)
    assert (snap.e2e_failure_run, snap.bus_error_t) == (3, 9.5)
    board.note_field(field(10.1, "override", 0.0))
    assert board.snapshot(10.1).override_flag is False


def test_e2e_run_is_read_at_each_snapshot() -> None:
    runs = iter([0, 5, 1])
    board = InputBoard(StateEstimator(), e2e_failure_run=lambda: next(runs))
    board.note_e2e(9)  # a provider wins over posted values
    assert [board.snapshot(1.0).e2e_failure_run for _ in range(3)] == [0, 5, 1]


def test_reader_posts_are_stamped_with_the_boards_clock_and_nothing_else_is() -> None:
    """``reader_t``: when the newest reader field reached the board (for the run's record)."""
    now = iter([50.0, 50.02, 50.04])
    board = InputBoard(StateEstimator(), clock=lambda: next(now))
    assert board.snapshot(1.0).reader_t is None
    board.note_field(field(10.0, "torque", 0.4))
    assert board.snapshot(1.0).reader_t == 50.0
    board.note_field(field(10.0, "yaw", 3.0))  # not a safety input: no post, no stamp
    board.note_frame(9.98)
    board.note_prediction(9.97, 0.1)
    board.note_e2e(1)
    board.note_bus_error(9.9, "send failed")
    assert board.snapshot(1.0).reader_t == 50.0
    board.note_field(field(10.02, "override", 1.0))
    snap = board.snapshot(1.0)
    assert (snap.reader_t, snap.override_flag, snap.driver_torque) == (50.02, True, 0.4)
