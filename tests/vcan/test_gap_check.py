"""The closed-loop gap check on records built by hand (runs on the host, no vcan needed).

:func:`.helpers.check_commander_gaps` is what lets the vcan closed loop pass under a starved
guest and still fail a hung commander; it is checked here on the cases that decided its bounds.
"""

from __future__ import annotations

from dataclasses import replace

import pytest

from .helpers import Ticks, check_commander_gaps

PERIOD = 0.02


def _ticks(t: list[float], send_s: list[float], lateness: list[float]) -> Ticks:
    return Ticks(t=t, t_sent=[a + s for a, s in zip(t, send_s, strict=True)], lateness=lateness,
                 sent=[True] * len(t), enable=[1] * (len(t) - 1) + [0])


def _bus(ticks: Ticks) -> list[float]:
    return list(ticks.t_sent)  # the kernel stamps each frame inside its send


def test_a_steady_commander_passes_with_its_margin():
    t = [k * PERIOD for k in range(10)]
    ticks = _ticks(t, [0.001] * 10, [0.0] * 10)
    gaps = check_commander_gaps(_bus(ticks), ticks, PERIOD)
    assert gaps["max_gap_s"] == pytest.approx(PERIOD)
    assert gaps["margin_s"] > 0


def test_a_silence_its_own_lateness_does_not_show_fails():
    t = [k * PERIOD for k in range(5)] + [0.08 + 0.5 + k * PERIOD for k in range(1, 6)]
    ticks = _ticks(t, [0.001] * 10, [0.0] * 10)  # 0.5 s silent, every tick on time: hung
    with pytest.raises(AssertionError, match="silent 0.520 s before row 5"):
        check_commander_gaps(_bus(ticks), ticks, PERIOD)


def test_a_late_tick_explained_by_its_lateness_passes():
    t = [0.0, 0.02, 0.04, 0.04 + 0.02 + 0.3, 0.38, 0.40, 0.42]
    late = [0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0]
    ticks = _ticks(t, [0.001] * 7, late)
    check_commander_gaps(_bus(ticks), ticks, PERIOD)


def test_the_last_tick_with_a_long_send_is_bounded_by_its_own_lateness():
    # the guest run that failed the old bound: the last tick woke 0.208 s late, its send took
    # 0.948 s (the stop came meanwhile), and the worst lateness of the run was 0.720 s
    t = [0.0, 0.02, 0.04, 0.06, 0.06 + 0.228]
    ticks = _ticks(t + [t[-1] + 0.95], [0.001] * 4 + [0.948, 0.001],
                   [0.0, 0.0, 0.720, 0.0, 0.208, 0.0])
    check_commander_gaps(_bus(ticks), ticks, PERIOD)
    # ... and a last tick later than its lateness and the worst delay explain still fails
    t[-1] = 0.06 + PERIOD + 0.208 + 0.720 + 0.05
    ticks = _ticks(t + [t[-1] + 0.95], [0.001] * 4 + [0.948, 0.001],
                   [0.0, 0.0, 0.720, 0.0, 0.208, 0.0])
    with pytest.raises(AssertionError, match="before row 4 of 6"):
        check_commander_gaps(_bus(ticks), ticks, PERIOD)


def test_a_command_outside_its_tick_fails():
    t = [k * PERIOD for k in range(4)]
    ticks = _ticks(t, [0.001] * 4, [0.0] * 4)
    bus = _bus(ticks)
    bus[2] += 0.01
    with pytest.raises(AssertionError, match="command 2 on the bus"):
        check_commander_gaps(bus, ticks, PERIOD)


def test_a_gap_after_an_early_tick_is_explained_by_how_early_it_went():
    # row 2 went out 10 ms before its grid time (a fresh prediction); the gap after it is
    # longer by as much, and only its recorded early start explains that
    t = [0.0, 0.02, 0.03, 0.075, 0.095, 0.115, 0.135]
    ticks = _ticks(t, [0.001] * 7, [0.0] * 7)
    with pytest.raises(AssertionError, match="before row 3 of 7"):
        check_commander_gaps(_bus(ticks), ticks, PERIOD)
    ticks = replace(ticks, early=[0.0, 0.0, 0.010, 0.0, 0.0, 0.0, 0.0])
    check_commander_gaps(_bus(ticks), ticks, PERIOD)


def test_a_gap_the_phase_lock_made_is_explained_by_its_recorded_shift():
    t = [0.0, 0.02, 0.04, 0.04 + 0.045, 0.105, 0.125, 0.145]
    ticks = _ticks(t, [0.001] * 7, [0.0] * 7)
    with pytest.raises(AssertionError, match="before row 3 of 7"):
        check_commander_gaps(_bus(ticks), ticks, PERIOD)
    ticks = replace(ticks, shift=[0.0, 0.0, 0.0, 0.005, 0.0, 0.0, 0.0])  # a quarter period
    check_commander_gaps(_bus(ticks), ticks, PERIOD)


def test_a_gap_around_a_held_tick_is_explained_by_how_long_it_was_held():
    # row 3 was held 8 ms past its grid time for an expected prediction: the gap before it
    # is longer by as much, and only its recorded hold explains that
    t = [0.0, 0.02, 0.04, 0.04 + 0.045, 0.105, 0.125, 0.145]
    ticks = _ticks(t, [0.001] * 7, [0.0] * 7)
    with pytest.raises(AssertionError, match="before row 3 of 7"):
        check_commander_gaps(_bus(ticks), ticks, PERIOD)
    ticks = replace(ticks, early=[0.0, 0.0, 0.0, -0.008, 0.0, 0.0, 0.0])
    check_commander_gaps(_bus(ticks), ticks, PERIOD)
    # a hold does not excuse what it does not explain
    ticks = replace(ticks, early=[0.0, 0.0, 0.0, -0.002, 0.0, 0.0, 0.0])
    with pytest.raises(AssertionError, match="before row 3 of 7"):
        check_commander_gaps(_bus(ticks), ticks, PERIOD)
