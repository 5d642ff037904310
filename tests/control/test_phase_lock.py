"""The commander's phase lock, on a simulated clock: the grid keeps one tick per period and
moves at most ``slew_s`` per period, and the predictions' waits for their tick converge to
``margin`` for one frame of each pair and ``margin`` + 10 ms for the other (20 FPS on a 50 Hz
grid), whatever phase the grid started with; with a 10 ms period, which divides the 50 ms frame
period, every frame's wait converges to ``margin``. Nothing here depends on the machine's
speed."""

from __future__ import annotations

import can
import pytest

from invehicle.control.commander import Commander
from invehicle.control.limits import load_safety_config
from invehicle.control.safety import EngageState, Safety
from invehicle.vehicle.profile import load_profile


def _commander(period_s: float | None = None) -> Commander:
    profile = load_profile("dbw")
    overrides = {} if period_s is None else {"command_period_s": period_s}
    safety = Safety(load_safety_config(None, auto_engage=True, **overrides),
                    profile.override_torque)
    bus = can.Bus(interface="virtual", channel="phase-lock-test")
    return Commander(bus, profile, safety, lambda now: None, phase_lock=True)


def _simulate(cmd: Commander, start_phase: float, ready_offset: float, seconds: float = 6.0,
              slew: float | None = None):
    """The loop's deadline arithmetic with predictions ready at ``ready_offset`` + 50 ms k;
    the lock moves at most ``slew`` per tick (default: the engaged ``slew_s``)."""
    slew = cmd.slew_s if slew is None else slew
    period, frame = cmd.period, 0.05
    deadline, next_ready, ticks, waits, periods = start_phase, ready_offset, [], [], []
    while deadline < seconds:
        while next_ready <= deadline:  # predictions ready before this tick
            cmd.note_ready(next_ready)
            waits.append(deadline - next_ready)
            next_ready += frame
        ticks.append(deadline)
        shift = cmd._phase_shift(deadline + period, slew)
        assert abs(shift) <= slew + 1e-12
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


@pytest.mark.parametrize("start_phase", [0.0, 0.0031, 0.0067, 0.0099])
def test_a_10_ms_period_gives_every_frame_the_margin(start_phase: float) -> None:
    """What the 10 ms command period (100 Hz) buys: a tick just after each prediction."""
    cmd = _commander(period_s=0.010)
    try:
        assert cmd.period == pytest.approx(0.010)
        ticks, waits, periods = _simulate(cmd, start_phase, ready_offset=0.0123)
    finally:
        cmd.bus.shutdown()
    late = waits[-40:]
    assert max(late) == pytest.approx(cmd.margin_s, abs=0.0006)
    assert min(late) == pytest.approx(cmd.margin_s, abs=0.0006)
    assert all(abs(p - cmd.period) <= cmd.slew_s + 1e-12 for p in periods)
    assert len(ticks) == pytest.approx(6.0 / cmd.period, abs=2 + 6.0 / cmd.period * 0.025)


@pytest.mark.parametrize("period_s", [0.020, 0.010])
def test_before_the_first_engagement_the_lock_is_acquired_within_a_few_frames(period_s) -> None:
    """Not yet engaged (ENABLE=0 commands), the grid may move a quarter period per tick: from
    the worst starting phase the waits reach the margin within 0.3 s, not the 0.4-0.8 s that
    0.25 ms steps take, and no period is shorter or longer than 3/4 or 5/4 of the period."""
    cmd = _commander(period_s)
    try:
        assert cmd._lock_limits() == pytest.approx((period_s / 4, 0.5))  # not engaged
        # 4.8 ms from the nearest locked phase (they are 10 ms apart for both periods): the
        # farthest a grid can start from one
        ticks, waits, periods = _simulate(cmd, 0.0123 + cmd.margin_s + 0.0048, 0.0123,
                                          seconds=1.0, slew=cmd._lock_limits()[0])
    finally:
        cmd.bus.shutdown()
    late = sorted(w for w, t in zip(waits, _ready_times(0.0123, len(waits)), strict=True)
                  if t > 0.3)
    extra = 0.010 if period_s == 0.020 else 0.0  # the other frame of a pair, 10 ms later
    short, long = late[: len(late) // 2], late[len(late) // 2:]
    assert max(short) == pytest.approx(cmd.margin_s, abs=0.0006)
    assert min(long) == pytest.approx(cmd.margin_s + extra, abs=0.0006)
    assert max(late) < cmd.margin_s + extra + 0.0006
    assert all(0.75 * period_s - 1e-12 <= p <= 1.25 * period_s + 1e-12 for p in periods)


def test_the_first_engagement_ends_the_fast_acquisition_for_good() -> None:
    cmd = _commander()
    try:
        assert cmd._lock_limits() == pytest.approx((cmd.period / 4, 0.5))
        cmd.safety.state = EngageState.ENGAGED  # what Safety.step sets when it engages
        assert cmd._lock_limits() == (cmd.slew_s, 0.25)
        cmd.safety.state = EngageState.DISENGAGED  # a takeover: the car steered, keep it slow
        assert cmd._lock_limits() == (cmd.slew_s, 0.25)
    finally:
        cmd.bus.shutdown()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_engaged_on_jittery_predictions_the_lock_does_not_hunt(seed: int) -> None:
    """Predictions jittering +-1.5 ms: on the 20 ms grid the two equal optima, half a period
    apart, differ by chance in every window. Engaged, the lock stays at its own and follows
    it; searching the whole period it crossed to the other one again and again (about 500 ms
    of moves in 120 s, and waits up to a whole period while crossing)."""
    import random

    rng = random.Random(seed)
    cmd = _commander()
    try:
        cmd.safety.state = EngageState.ENGAGED
        slew, reach = cmd._lock_limits()
        assert (slew, reach) == (cmd.slew_s, 0.25)
        deadline, k, moved, waits = 0.0123 + cmd.margin_s, 0, 0.0, []
        ready = 0.0123 + rng.uniform(-0.0015, 0.0015)
        while deadline < 120.0:
            while ready <= deadline:
                cmd.note_ready(ready)
                waits.append(deadline - ready)
                k += 1
                ready = 0.0123 + 0.05 * k + rng.uniform(-0.0015, 0.0015)
            shift = cmd._phase_shift(deadline + cmd.period, slew, reach)
            moved += abs(shift)
            deadline += cmd.period + shift
    finally:
        cmd.bus.shutdown()
    late = waits[100:]
    # one frame of each pair waits the margin plus the jitter, the other 10 ms more; none
    # waits a whole period
    assert max(late) < cmd.margin_s + 0.010 + 0.003 + 0.0005
    assert moved < 0.15  # s of grid moves in 120 s (hunting: about 0.5)


def _ready_times(offset: float, n: int) -> list[float]:
    return [offset + 0.05 * k for k in range(n)]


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
