"""Early ticks: a fresh prediction brings its tick forward by up to half a period.

On a simulated clock (the loop's own arithmetic: :meth:`Commander.window_opens` and
:meth:`Commander._phase_shift`): every period of the grid still carries exactly one command,
two commands are never less than half a period apart, and with 20 FPS frames on the 50 Hz
grid neither frame of a pair waits the extra 10 ms it waits on the grid. On the real thread
and a real (virtual) bus: predictions go out when they are ready; the one-period check asks
the safety layer without stepping it, and is due exactly one period after an early tick
(test_commander.py's hung-model test runs with early ticks too). Nothing here depends on the
machine's speed.
"""

from __future__ import annotations

import random
import sys
import time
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
from feeder import Feeder, rig, run_engaged, wait_until  # noqa: E402

DBW = load_profile("dbw")
FRAME_S = 0.05  # 20 FPS


def _commander(early: bool = True, **config) -> Commander:
    cfg = load_safety_config(None, auto_engage=True, **config)
    safety = Safety(cfg, DBW.override_torque)
    bus = can.Bus(interface="virtual", channel=f"early-{uuid.uuid4().hex[:8]}")
    return Commander(bus, DBW, safety, lambda now: SafetyInputs(), phase_lock=True,
                     early_s=cfg.early_s if early else 0.0, peek=lambda now: SafetyInputs())


def _simulate(cmd: Commander, start: float, offset: float, jitter: float, seconds: float,
              seed: int = 0):
    """The loop on a simulated clock, ticks starting when due: predictions ready at
    ``offset + 50 ms k`` +- ``jitter``; returns (grid times, due times, each prediction's
    wait from ready to the tick that carried it)."""
    rng = random.Random(seed)
    period = cmd.period
    slew, reach = cmd._lock_limits()
    ready = [offset + FRAME_S * k + rng.uniform(-jitter, jitter)
             for k in range(int(seconds / FRAME_S) + 2)]
    deadline, last, j, grid, due, waits = start, None, 0, [], [], []
    while deadline < seconds:
        opens = cmd.window_opens(deadline, last)
        fresh = ready[j] if ready[j] < deadline else None  # the next unsent prediction
        t = max(fresh, opens) if cmd.early_s and fresh is not None else deadline
        while ready[j] <= t:  # what this tick carries
            cmd.note_ready(ready[j])
            waits.append(t - ready[j])
            j += 1
        grid.append(deadline)
        due.append(t)
        last = t
        deadline += period
        deadline += cmd._phase_shift(deadline, slew, reach)
    return grid, due, waits


@pytest.mark.parametrize("start", [0.0, 0.0031, 0.0077, 0.0123, 0.0191])
@pytest.mark.parametrize("seed", [0, 1])
def test_one_command_per_period_and_no_frame_waits_half_a_period(start: float, seed: int):
    cmd = _commander()
    try:
        cmd.safety.state = EngageState.ENGAGED  # the slow, engaged lock: the harder case
        grid, due, waits = _simulate(cmd, start, 0.0123, jitter=0.0015, seconds=20.0, seed=seed)
    finally:
        cmd.bus.shutdown()
    period, early = cmd.period, cmd.early_s
    assert early == pytest.approx(period / 2)
    # every period of the (phase-locked) grid carries exactly its own tick
    assert all(g - early - 1e-12 <= t <= g + 1e-12 for g, t in zip(grid, due, strict=True))
    assert all(b - a > 0 for a, b in zip(grid, grid[1:], strict=False))
    gaps = [b - a for a, b in zip(due, due[1:], strict=False)]
    assert min(gaps) >= period - early - 1e-9  # never two commands within half a period
    assert max(gaps) <= period + early + cmd.slew_s + 1e-9
    assert len(due) == pytest.approx(20.0 / period, abs=2 + 20.0 / period * 0.0125)
    locked = waits[len(waits) // 4:]
    # on the grid one frame of each pair waits margin + 10 ms (test_phase_lock.py); here
    # neither waits more than the lock's margin plus the jitter's spread
    assert max(locked) < cmd.margin_s + 2 * 0.0015 + 0.0006
    assert sorted(locked)[len(locked) // 2] < cmd.margin_s + 0.0015


def test_without_early_ticks_every_command_is_on_the_grid():
    cmd = _commander(early=False)
    try:
        cmd.safety.state = EngageState.ENGAGED
        grid, due, waits = _simulate(cmd, 0.0, 0.0123, jitter=0.0015, seconds=10.0)
    finally:
        cmd.bus.shutdown()
    assert due == grid
    assert max(waits[len(waits) // 4:]) > 0.010  # the frame that waits for the next tick


def test_early_ticks_need_the_one_period_check_and_at_most_half_a_period():
    cfg = load_safety_config(None)
    safety = Safety(cfg, DBW.override_torque)
    bus = can.Bus(interface="virtual", channel=f"early-{uuid.uuid4().hex[:8]}")
    try:
        with pytest.raises(ConfigError, match="peek"):
            Commander(bus, DBW, safety, lambda now: SafetyInputs(), early_s=0.005)
        with pytest.raises(ConfigError, match="half the period"):
            Commander(bus, DBW, safety, lambda now: SafetyInputs(), early_s=0.011,
                      peek=lambda now: SafetyInputs())
    finally:
        bus.shutdown()


# -- the real thread on a real (virtual) bus ------------------------------------------------
def test_the_thread_sends_predictions_early_one_command_per_period(buses) -> None:
    tx, rx = buses
    safety, estimator, board, commander = rig(tx, early=True)
    records, feeder = run_engaged(safety, estimator, board, commander, 1.0)
    counts, period = commander.counts, commander.period
    assert len(list(_drain(rx))) == len(records) + 1
    # every period ticked once or was counted as missed (true under any load)
    periods = (records[-1].t - records[0].t + records[0].early_s - records[-1].early_s) / period + 1
    assert abs(len(records) + counts["missed_periods"] - periods) <= 2 + counts["reanchored"]
    assert all(0.0 <= r.early_s <= commander.early_s + 1e-9 for r in records)
    assert {r.trigger for r in records} <= {"grid", "prediction", "check"}
    early = [r for r in records if r.trigger == "prediction"]
    # predictions arrive at 20 Hz, 2.5 periods apart, and each brings a tick forward unless
    # the thread woke only after the grid's own time (a loaded machine); on the grid none would
    assert counts["early_prediction"] == len(early) >= 0.25 * len(feeder.noted) - 2
    assert commander.stats()["early"]["max_ms"] <= commander.early_s * 1e3 + 1e-6


def _drain(rx: can.BusABC):
    while (msg := rx.recv(timeout=0.0)) is not None:
        yield msg


def test_the_one_period_check_fires_only_for_a_fault_or_a_disengage(buses) -> None:
    """After an early tick, one period on, the commander asks whether the car must be let go:
    yes for a failing check or a disengage request while engaged, no otherwise; a broken peek
    counts as yes. Asking steps nothing."""
    tx, _ = buses
    safety, estimator, board, commander = rig(tx, early=True)
    assert not commander._urgent()  # not engaged, no inputs: nothing to let go of
    with Feeder(board, estimator, commander=commander):
        def engaged() -> bool:  # the commander's steps, by hand
            safety.step(time.time(), board.snapshot(time.time()))
            return safety.state is EngageState.ENGAGED

        wait_until(engaged)
        transitions = len(safety.transitions_copy())
        assert not commander._urgent()  # engaged, every input fresh
        safety.request_disengage()
        assert commander._urgent()  # the driver's request waits for the next tick
        assert len(safety.transitions_copy()) == transitions  # nothing was stepped
    commander.peek = lambda now: SafetyInputs()  # engaged with no inputs: every check fails
    assert commander._urgent()
    commander.peek = lambda now: (_ for _ in ()).throw(RuntimeError("broken"))
    assert commander._urgent() and commander.counts["peek_errors"] == 1  # fail closed


def test_when_a_tick_is_due_after_an_early_one(buses) -> None:
    """The waiting itself, at known instants (the grid time far enough away that no load can
    reach it): one period after an early tick, a fault makes the tick due at exactly that
    moment; without one the tick waits for its grid time; a prediction ready before the window
    opens makes it due when the window opens."""
    tx, _ = buses
    safety, estimator, board, commander = rig(tx, early=True)
    period, early = commander.period, commander.early_s
    safety.state = EngageState.ENGAGED  # as Safety.step sets it; the peek below fails all checks
    commander.peek = lambda now: SafetyInputs()
    now = time.monotonic()
    last = now - period + 0.005  # an early tick began 15 ms ago
    due, trigger = commander._wait_until_due(now + 10.0, last)
    assert (due, trigger) == (last + period, "check") and commander.counts["early_check"] == 1
    commander.peek = board.snapshot  # not engaged any more: nothing to let go of
    safety.state = EngageState.DISENGAGED
    now = time.monotonic()
    deadline = now + 0.03
    assert commander._wait_until_due(deadline, now - period + 0.005) == (deadline, "grid")
    now = time.monotonic()
    commander.note_ready(now)  # ready before the window of the tick 30 ms from now opens
    deadline = now + 0.03
    assert commander._wait_until_due(deadline, None) == (deadline - early, "prediction")
    assert commander.counts["early_prediction"] == 1
    commander._consumed = now  # a tick began after it: nothing fresh any more
    deadline = time.monotonic() + 0.015
    assert commander._wait_until_due(deadline, None) == (deadline, "grid")
