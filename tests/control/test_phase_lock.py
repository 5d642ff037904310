"""The commander's phase lock, on a simulated clock: the grid keeps one tick per period and
moves at most ``slew_s`` per period, and the predictions' waits for their tick converge to
``margin`` for one frame of each pair and ``margin`` + 10 ms for the other (20 FPS on a 50 Hz
grid), whatever phase the grid started with. Nothing here depends on the machine's speed."""

from __future__ import annotations

import can
import pytest

from invehicle.control.commander import Commander
from invehicle.control.limits import load_safety_config
from invehicle.control.safety import Safety
from invehicle.vehicle.profile import load_profile


def _commander() -> Commander:
    profile = load_profile("dbw")
    safety = Safety(load_safety_config(None, auto_engage=True), profile.override_torque)
    bus = can.Bus(interface="virtual", channel="phase-lock-test")
    return Commander(bus, profile, safety, lambda now: None, phase_lock=True)


def _simulate(cmd: Commander, start_phase: float, ready_offset: float, seconds: float = 6.0):
    """The loop's deadline arithmetic with predictions ready at ``ready_offset`` + 50 ms k."""
    period, frame = cmd.period, 0.05
    deadline, next_ready, ticks, waits, periods = start_phase, ready_offset, [], [], []
    while deadline < seconds:
        while next_ready <= deadline:  # predictions ready before this tick
            cmd.note_ready(next_ready)
            waits.append(deadline - next_ready)
            next_ready += frame
        ticks.append(deadline)
        shift = cmd._phase_shift(deadline + period)
        assert abs(shift) <= cmd.slew_s + 1e-12
        periods.append(period + shift)
        deadline += period + shift
    return ticks, waits, periods


@pytest.mark.parametrize("start_phase", [0.0, 0.003, 0.0071, 0.0133, 0.0199])
def test_waits_converge_to_the_margin(start_phase: float) -> None:
    cmd = _commander()
    try:
        ticks, waits, periods = _simulate(cmd, start_phase, ready_offset=0.0123)
    finally:
        cmd.bus.shutdown()
    late = waits[-40:]  # the last 2 s: locked
    short = sorted(late)[: len(late) // 2]
    long = sorted(late)[len(late) // 2:]
    assert max(short) == pytest.approx(cmd.margin_s, abs=0.0006)
    assert min(long) == pytest.approx(cmd.margin_s + 0.010, abs=0.0006)
    assert max(late) < cmd.margin_s + 0.0106  # never the full 20 ms wait
    # the rate is the rate: one tick per period, each period within the slew
    assert all(abs(p - cmd.period) <= cmd.slew_s + 1e-12 for p in periods)
    assert len(ticks) == pytest.approx(6.0 / cmd.period, abs=2 + 6.0 / cmd.period * 0.0125)


def test_without_predictions_the_grid_does_not_move() -> None:
    cmd = _commander()
    try:
        assert cmd._phase_shift(1.0) == 0.0
        assert cmd.stats()["phase_lock"]["shifts"] == 0
    finally:
        cmd.bus.shutdown()


def test_the_thread_runs_phase_locked() -> None:
    """The real loop with the lock on: it ticks, and the lock sees the predictions."""
    import time

    cmd = _commander()
    try:
        cmd.start()
        for _ in range(8):
            cmd.note_ready()
            time.sleep(0.05)
        cmd.stop()
    finally:
        cmd.bus.shutdown()
    stats = cmd.stats()
    assert stats["ticks"] >= 2 and stats["tick_errors"] == stats["ticks"]  # inputs() is None
    assert stats["phase_lock"]["wait_ms"] is not None
