"""Held ticks: a tick that finds nothing fresh at its grid time waits up to ``hold_s`` for the
prediction the camera's rhythm says is due, so neither frame of a pair waits for its tick.

The commander's own loop runs on a simulated clock (sim_clock.py), so every instant below is
exact at any machine speed: with 20 FPS frames on the 50 Hz grid, one frame of each pair goes
out early and the other held, both the moment they are ready; every period still carries
exactly one command, none closer than ``period - early_s`` to the one before; a hold that runs
out sends on its own; a fault found by the one-period check during a hold goes out at that
check. Then the rhythm estimate itself, the configuration, and the real thread on a real
(virtual) bus.
"""

from __future__ import annotations

import math
import random
import statistics
import sys
import uuid
from pathlib import Path

import can
import pytest

from invehicle.control.commander import Commander
from invehicle.control.limits import load_safety_config
from invehicle.control.safety import EngageState, Safety, SafetyInputs
from invehicle.errors import ConfigError
from invehicle.vehicle.profile import load_profile

sys.path.insert(0, str(Path(__file__).parent))
from feeder import rig, run_engaged  # noqa: E402
from sim_clock import SimClock, on_sim_clock, run_loop  # noqa: E402

DBW = load_profile("dbw")
FRAME_S = 0.05  # 20 FPS


def _commander(hold: bool = True, engaged: bool = True, **config) -> Commander:
    cfg = load_safety_config(None, auto_engage=True, **config)
    safety = Safety(cfg, DBW.override_torque)
    bus = can.Bus(interface="virtual", channel=f"held-{uuid.uuid4().hex[:8]}")
    cmd = Commander(bus, DBW, safety, lambda now: SafetyInputs(), phase_lock=True,
                    early_s=cfg.early_s, hold_s=cfg.hold_s if hold else 0.0,
                    peek=lambda now: SafetyInputs())
    if engaged:  # the slow, engaged lock from the first tick (latched by _lock_limits)
        safety.state = EngageState.ENGAGED
        cmd._lock_limits()
    return cmd


def _frames(start: float, offset: float, jitter: float, seconds: float, seed: int = 0,
            drop_every: int = 0) -> list[float]:
    rng = random.Random(seed)
    return [start + offset + FRAME_S * k + rng.uniform(-jitter, jitter)
            for k in range(int(seconds / FRAME_S) + 1)
            if not drop_every or k % drop_every != drop_every - 1]


def _waits(ready: list[float], ticks) -> list[float]:
    """Each prediction's wait from ready to the start of the first tick after it."""
    starts = [t for t, _ in ticks]
    out, k = [], 0
    for r in ready:
        while k < len(starts) and starts[k] < r:
            k += 1
        if k < len(starts):
            out.append(starts[k] - r)
    return out


def _check_grid(cmd: Commander, ticks) -> None:
    """The kit's view at any load: every tick inside its own period's reach of its grid time,
    grid times a period (+- the lock's slew) apart, due times never closer than
    ``period - early_s``."""
    period, early, hold = cmd.period, cmd.early_s, cmd.hold_s
    assert all(-hold - 1e-12 <= timing.early <= early + 1e-12 for _, timing in ticks)
    assert all(timing.lateness == 0.0 for _, timing in ticks)  # the simulated clock is exact
    grid = [t + timing.early for t, timing in ticks]
    steps = [b - a for a, b in zip(grid, grid[1:], strict=False)]
    assert all(abs(s - period) <= cmd.slew_s + 1e-9 for s in steps)
    gaps = [b[0] - a[0] for a, b in zip(ticks, ticks[1:], strict=False)]
    assert min(gaps) >= period - early - 1e-9
    assert max(gaps) <= period + early + hold + cmd.slew_s + 1e-9


@pytest.mark.parametrize("offset", [0.0, 0.0031, 0.0077, 0.0123, 0.0191])
@pytest.mark.parametrize("seed", [0, 1])
def test_both_frames_of_each_pair_go_out_the_moment_they_are_ready(offset: float, seed: int):
    clock = SimClock()
    cmd = _commander()
    try:
        ready = _frames(clock.now, offset, 0.0015, 20.0, seed)
        ticks = run_loop(cmd, clock, ready, 20.0)
    finally:
        cmd.bus.shutdown()
    _check_grid(cmd, ticks)
    assert len(ticks) == pytest.approx(20.0 / cmd.period, abs=2)
    locked = ready[len(ready) // 4:]
    assert max(_waits(locked, ticks)) < 1e-9  # not a microsecond, either frame of a pair
    held = [t for t in ticks[len(ticks) // 4:] if t[1].early < 0]
    early = [t for t in ticks[len(ticks) // 4:] if t[1].early > 0]
    # half the frames out early, half held; the lock centres each 5 ms from its grid time
    assert len(held) == pytest.approx(len(locked) / 2, abs=2)
    assert len(early) == pytest.approx(len(locked) / 2, abs=2)
    assert all(0.002 < -t.early < 0.008 for _, t in held)
    assert all(0.002 < t.early < 0.008 for _, t in early)
    assert all(t.trigger == "prediction" for _, t in held + early)
    assert cmd.counts["hold_expired"] == 0


def test_without_holds_one_frame_of_each_pair_waits():
    """The same frames with early ticks alone: the pair sits on the two edges of the window,
    and the jitter makes one of them wait (what holds take away)."""
    clock = SimClock()
    cmd = _commander(hold=False)
    try:
        ready = _frames(clock.now, 0.0123, 0.0015, 20.0)
        ticks = run_loop(cmd, clock, ready, 20.0)
    finally:
        cmd.bus.shutdown()
    waits = _waits(ready[len(ready) // 4:], ticks)
    assert sum(w > 0.001 for w in waits) > len(waits) / 4
    assert all(t.early >= 0 for _, t in ticks)  # never held


@pytest.mark.parametrize("drop_every", [0, 7])
def test_frames_off_their_rhythm_keep_the_period_rules(drop_every: int):
    """Jitter of +-4 ms, and every seventh frame lost: holds may run out (trigger ``hold``,
    due exactly ``hold_s`` after the grid time), yet every period carries one command, none
    closer than half a period; a frame that waits, waits less than a period, and the frames
    wait a third as long as with early ticks alone, or less."""
    waits = {}
    for hold in (True, False):
        clock = SimClock()
        cmd = _commander(hold=hold)
        try:
            ready = _frames(clock.now, 0.0077, 0.004, 30.0, seed=3, drop_every=drop_every)
            ticks = run_loop(cmd, clock, ready, 30.0)
        finally:
            cmd.bus.shutdown()
        _check_grid(cmd, ticks)
        assert max(_waits(ready, ticks)) < cmd.period
        waits[hold] = _waits(ready[len(ready) // 4:], ticks)
        if not hold:
            continue
        expired = [t for _, t in ticks if t.trigger == "hold"]
        assert len(expired) == cmd.counts["hold_expired"]
        assert all(t.early == pytest.approx(-cmd.hold_s) for t in expired)
        if drop_every:  # the tick held for a lost frame waits its hold out, and one only
            lost = len(ready) / (drop_every - 1)
            assert 0.5 * lost <= cmd.counts["hold_expired"] <= 2 * lost
        else:  # nine frames in ten: no wait at all
            assert sorted(waits[hold])[int(0.9 * len(waits[hold]))] < 1e-9
    assert statistics.mean(waits[True]) < statistics.mean(waits[False]) / 3


# -- _wait_until_due at exact instants ------------------------------------------------------
def _rhythm(cmd: Commander, next_at: float) -> None:
    """Predictions 50 ms apart so that the next is expected at ``next_at``; all consumed."""
    for k in range(4, 0, -1):
        cmd.note_ready(next_at - k * FRAME_S)
    cmd._consumed = cmd._ready[-1]


@pytest.mark.parametrize("comes_after", [0.004, None], ids=["prediction", "nothing"])
def test_a_hold_ends_when_the_prediction_comes_or_after_hold_s(comes_after):
    clock = SimClock()
    cmd = _commander(engaged=False)  # the one-period check finds nothing to let go of
    try:
        deadline = clock.now
        _rhythm(cmd, deadline + 0.005)
        with on_sim_clock(cmd, clock):
            if comes_after is not None:
                clock.at(deadline + comes_after, lambda: cmd.note_ready(deadline + comes_after))
            due, trigger = cmd._wait_until_due(deadline, deadline - cmd.period)
    finally:
        cmd.bus.shutdown()
    assert cmd.counts["holds"] == 1
    if comes_after is None:
        assert (due, trigger) == (deadline + cmd.hold_s, "hold")
        assert cmd.counts["hold_expired"] == 1
    else:
        assert (due, trigger) == (deadline + comes_after, "prediction")
        assert cmd.counts["held_prediction"] == 1


def test_no_hold_without_a_prediction_due_or_with_one_in_hand():
    clock = SimClock()
    cmd = _commander(engaged=False)
    try:
        deadline = clock.now
        _rhythm(cmd, deadline + 0.015)  # expected after the hold would end: on the grid
        with on_sim_clock(cmd, clock):
            assert cmd._wait_until_due(deadline, deadline - cmd.period) == (deadline, "grid")
            _rhythm(cmd, deadline + 0.004)
            cmd.note_ready(deadline - 0.001)  # fresh at the grid time: the grid tick takes it
            assert cmd._wait_until_due(deadline, deadline - cmd.period) == (deadline, "grid")
    finally:
        cmd.bus.shutdown()
    assert cmd.counts["holds"] == 0


def test_the_one_period_check_runs_during_a_hold():
    """The tick before began 17 ms before this grid time (it was early), so one period after
    it falls inside the hold: a fault found then goes out then, not at the hold's end."""
    clock = SimClock()
    cmd = _commander()
    try:
        deadline = clock.now
        last = deadline - cmd.period + 0.003
        _rhythm(cmd, deadline + 0.008)
        with on_sim_clock(cmd, clock):
            due, trigger = cmd._wait_until_due(deadline, last)  # engaged, no inputs: a fault
    finally:
        cmd.bus.shutdown()
    assert (due, trigger) == (last + cmd.period, "check")
    assert cmd.counts["holds"] == 1 and cmd.counts["early_check"] == 1


def test_the_rhythm_estimate():
    cmd = _commander()
    try:
        assert cmd._expected_ready(0.0) is None  # no rhythm yet
        for t in (0.0, 0.05, 0.10, 0.20, 0.25, 0.30):  # one frame lost
            cmd.note_ready(t)
        assert cmd._expected_ready(0.34) == pytest.approx(0.35)
        assert not cmd._expects(0.339)  # more than hold_s after the grid time
        # overdue by a period or more: the next one in the rhythm
        assert cmd._expected_ready(0.371) == pytest.approx(0.40)
        assert cmd._expects(0.345)  # held for the one due at 0.35 ...
        assert not cmd._expects(0.365)  # ... which did not come: spent, not held for again
        cmd._held_for = -math.inf
        assert cmd._expects(0.365)  # (overdue by less than a period, it would have been)
        fast = _commander()
        for t in (0.0, 0.01, 0.02, 0.03):  # faster than the commands: every tick has one
            fast.note_ready(t)
        assert fast._expected_ready(0.04) is None
        fast.bus.shutdown()
    finally:
        cmd.bus.shutdown()


def test_holds_are_at_most_early_s_and_configured_from_the_safety_file(tmp_path):
    cfg = load_safety_config(None)
    assert cfg.hold_s == cfg.early_s == pytest.approx(cfg.command_period_s / 2)
    assert load_safety_config(None, command_early_s=0.0).hold_s == 0.0  # the grid alone
    assert load_safety_config(None, command_hold_s=0.0).hold_s == 0.0  # early ticks alone
    with pytest.raises(ConfigError, match=r"command.hold_ms must be at most command.early_ms"):
        load_safety_config(None, command_early_s=0.004, command_hold_s=0.006)
    safety = Safety(cfg, DBW.override_torque)
    bus = can.Bus(interface="virtual", channel=f"held-{uuid.uuid4().hex[:8]}")
    try:
        with pytest.raises(ConfigError, match="hold_s must be within 0..early_s"):
            Commander(bus, DBW, safety, lambda now: SafetyInputs(), early_s=0.004,
                      hold_s=0.005, peek=lambda now: SafetyInputs())
    finally:
        bus.shutdown()


# -- the real thread on a real (virtual) bus ------------------------------------------------
def test_the_thread_holds_ticks_for_predictions(buses) -> None:
    tx, rx = buses
    safety, estimator, board, commander = rig(tx, early=True, hold=True)
    records, feeder = run_engaged(safety, estimator, board, commander, 1.5)
    counts = commander.counts
    assert sum(1 for _ in iter(lambda: rx.recv(timeout=0.0), None)) == len(records) + 1
    assert {r.trigger for r in records} <= {"grid", "prediction", "check", "hold"}
    assert all(-commander.hold_s - 1e-9 <= r.early_s <= commander.early_s + 1e-9
               for r in records)
    assert counts["held_prediction"] + counts["hold_expired"] <= counts["holds"]
    # the feeder's frames come on a sleeping thread's 10 ms steps, so their rhythm is rough;
    # still, at any load some go out held and some early, and none is left unaccounted
    moved = counts["held_prediction"] + counts["early_prediction"]
    assert moved == sum(r.trigger == "prediction" for r in records) >= 0.25 * len(feeder.noted) - 2
    assert commander.stats()["held"].get("max_ms", 0.0) <= commander.hold_s * 1e3 + 1e-6


def test_after_a_held_tick_the_next_keeps_half_a_period_from_when_it_began():
    """A hold that ran out at grid + 10 ms and woke 3 ms late began 7 ms before the next grid
    time: that grid time moves (and the move is the record's shift) so the next tick is
    still half a period after it. A grid tick 3 ms late moves nothing (it is 17 ms before
    the next)."""
    cmd = _commander()  # no predictions noted: the lock itself stays still
    try:
        period, early = cmd.period, cmd.early_s
        deadline, held_due = 1.0, 1.0 + cmd.hold_s
        nxt, shift = cmd._advance(deadline, held_due, held_due + 0.003)
        assert nxt == pytest.approx(held_due + 0.003 + period - early)
        assert shift == pytest.approx(nxt - (deadline + period)) and shift > 0
        assert cmd._advance(deadline, deadline, deadline + 0.003) == (deadline + period, 0.0)
    finally:
        cmd.bus.shutdown()


def test_a_prediction_whose_window_opens_after_the_grid_time_goes_with_the_grid_tick():
    """With ``early_ms`` under half a period a late tick can push the next window past the
    next grid time (here: early 4 ms, the last tick 8 ms late, the window opening 4 ms after
    the grid time). A prediction ready before then does not hold the tick past its grid
    time: it goes with the grid tick, at the grid time."""
    clock = SimClock()
    cmd = _commander(engaged=False, command_early_s=0.004)
    try:
        deadline = clock.now + 0.003
        last = deadline - cmd.period + 0.008
        assert cmd.window_opens(deadline, last) == pytest.approx(deadline + 0.004)
        cmd.note_ready(clock.now - 0.0005)
        with on_sim_clock(cmd, clock):
            assert cmd._wait_until_due(deadline, last) == (deadline, "grid")
    finally:
        cmd.bus.shutdown()
    assert cmd.counts["early_prediction"] == cmd.counts["holds"] == 0
