"""The commander on a real python-can bus (virtual), fed by a real estimator and input board."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from invehicle.bus.validate import DecodedFrame, FrameValidator
from invehicle.control.commander import Commander
from invehicle.control.safety import Check, EngageState
from invehicle.errors import ConfigError
from invehicle.vehicle.profile import load_profile

sys.path.insert(0, str(Path(__file__).parent))
from feeder import Feeder, rig, wait_until  # noqa: E402

DBW = load_profile("dbw")


def drain(rx: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := rx.recv(timeout=0.0)) is not None:
        out.append(msg)
    return out


def on_grid(records, period: float, tolerance: float = 0.001) -> float:
    """Share of ticks that ran on the commander's deadline grid.

    ``t - lateness`` is the tick's deadline: one period after the previous deadline, or one
    period after the previous tick's start when that tick was too late and restarted the grid.
    This holds however loaded the machine is, unlike the gaps between ticks themselves.
    """
    ok = 0
    for a, b in zip(records, records[1:], strict=False):
        step = period + (a.lateness_s if a.lateness_s > period / 2 else 0.0)
        ok += abs((b.t - b.lateness_s) - (a.t - a.lateness_s) - step) < tolerance
    return ok / max(len(records) - 1, 1)


def test_fixed_rate_frames_carry_crc_counter_and_the_safety_command(buses) -> None:
    tx, rx = buses
    safety, estimator, board, commander = rig(tx)
    with Feeder(board, estimator):
        commander.start()
        wait_until(lambda: safety.state is EngageState.ENGAGED)
        time.sleep(0.6)
        commander.stop()
    frames = drain(rx)
    validator = FrameValidator(DBW.codec())
    decoded = [validator.check(m) for m in frames]
    assert all(isinstance(d, DecodedFrame) for d in decoded)  # CRC and counter accepted
    counters = [int(d.signals["RC"]) for d in decoded]
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:], strict=False))
    ticks = [r for r in commander.records if r.sent][:-1]  # the last is stop()'s
    counts = commander.counts
    periods = (ticks[-1].t - ticks[0].t) / commander.period + 1
    # every period was either ticked or counted as missed (true under any load)
    assert abs(len(ticks) + counts["missed_periods"] - periods) <= 2 + counts["reanchored"]
    assert on_grid(ticks, commander.period) >= 0.9  # absolute deadlines: no accumulated drift
    assert [bytes(m.data) for m in frames] == [bytes(r.frame.data) for r in commander.records]
    enables = [int(d.signals["ENABLE"]) for d in decoded]
    assert enables[0] == 0 and 1 in enables and enables[-1] == 0  # off, engaged, off at stop
    for d, r in zip(decoded, commander.records, strict=True):
        assert d.signals["ENABLE"] == r.command.enable
        assert d.signals["CMD_ANGLE"] == pytest.approx(r.command.angle_deg, abs=0.05)
        assert d.signals["CMD_TYPE"] == 2
    engaged = [r.command.angle_deg for r in commander.records if r.command.enable]
    assert engaged[-1] == pytest.approx(4.0)  # reached the model's 4 deg from the wheel's 3
    stats = commander.stats()
    assert stats["sent"] == len(frames) and stats["send_errors"] == 0
    assert stats["lateness"]["max_ms"] >= stats["lateness"]["mean_ms"] >= 0


@pytest.mark.parametrize(("early", "hold"), [(False, False), (True, False), (True, True)],
                         ids=["grid", "early-ticks", "held-ticks"])
def test_a_hung_model_disengages_within_one_period(buses, early: bool, hold: bool) -> None:
    """Also with early ticks: after a tick brought forward the next grid time is up to 30 ms
    away, and the one-period check keeps the reaction within one period; and with held
    ticks, where the tick after the last prediction waits for one that never comes."""
    tx, rx = buses
    safety, estimator, board, commander = rig(tx, early, hold)
    with Feeder(board, estimator, commander=commander if early else None) as feeder:
        commander.start()
        wait_until(lambda: safety.state is EngageState.ENGAGED)
        time.sleep(0.1)
        cleared = time.time()
        feeder.predicting.clear()  # the model thread hangs; frames keep coming
        wait_until(lambda: safety.state is EngageState.FAULT)
        deadline = feeder.last_prediction_t + safety.config.prediction_timeout_s
        time.sleep(0.05)
        commander.stop()
    records = list(commander.records)
    # the check is exact at each tick, however the threads were scheduled
    assert all("prediction_timeout" not in r.command.failed
               for r in records if cleared <= r.t <= deadline)
    first = next(i for i, r in enumerate(records) if r.t > deadline)
    first_off = records[first]
    assert not first_off.command.enable
    assert Check.PREDICTION_TIMEOUT.value in first_off.command.failed
    assert first_off.t - deadline <= commander.period + first_off.lateness_s + 1e-3
    if records[first - 1].command.enable:  # (unless starved inputs had disengaged it already)
        fault = [t for t in safety.transitions_copy() if t.t == first_off.t]
        assert fault[0].to_state is EngageState.FAULT and "prediction_timeout" in fault[0].reason
    assert len(drain(rx)) == len(records)
    assert not early or sum(r.trigger == "prediction" for r in records) >= 3  # early ticks ran
    assert hold or commander.counts["holds"] == 0


def test_send_errors_fault_the_bus_and_recovery_follows_a_working_bus(buses) -> None:
    tx, rx = buses
    safety, estimator, board, commander = rig(tx, bus_error_hold_s=0.1)
    with Feeder(board, estimator):
        commander.start()
        wait_until(lambda: safety.state is EngageState.ENGAGED)
        tx.shutdown()  # the interface goes away: every send now raises
        wait_until(lambda: safety.state is EngageState.FAULT)
        assert "bus_error" in safety.transitions_copy()[-1].reason
        spare = can.Bus(interface="virtual", channel=rx.channel_id)
        commander.bus = spare  # the bus comes back (a reopened interface)
        wait_until(lambda: safety.state is EngageState.ENGAGED)
        commander.stop()
    spare.shutdown()
    assert commander.counts["send_errors"] >= 1
    failed = [r for r in commander.records if not r.sent]
    assert failed and all(r.t < safety.transitions_copy()[-1].t for r in failed)


def test_a_stall_skips_periods_instead_of_bursting(buses) -> None:
    tx, rx = buses
    safety, estimator, board, commander = rig(tx)
    stalled = threading.Event()

    def slow_snapshot(now: float):
        if not stalled.is_set():
            stalled.set()
            time.sleep(0.09)  # the process is descheduled for 4+ periods
        return board.snapshot(now)

    commander.inputs = slow_snapshot
    commander.start()
    time.sleep(0.3)
    commander.stop()
    assert commander.counts["missed_periods"] >= 3
    records = list(commander.records)[:-1]
    gaps = np.diff([r.t for r in records])
    assert gaps[0] > 0.08  # the stalled tick
    # no catch-up burst: the grid restarts after the stall (never two frames within P/2)
    assert min(gaps) > 0.5 * commander.period - 0.002
    assert commander.counts["reanchored"] >= 1 and on_grid(records, commander.period) >= 0.9


def test_tick_errors_send_enable_0_and_fault_and_torque_profiles_are_refused(buses) -> None:
    tx, rx = buses
    safety, estimator, board, commander = rig(tx)

    def broken(now: float):
        raise ValueError("upstream bug")

    commander.inputs = broken
    assert commander.tick() is None
    assert commander.counts["tick_errors"] == 1
    (fail_safe,) = drain(rx)  # the failed tick still put ENABLE=0 on the bus
    assert DBW.codec().spec("SteerCmd").message.decode(bytes(fail_safe.data))["ENABLE"] == 0
    assert safety.state is EngageState.FAULT
    assert "commander_error: tick failed: ValueError: upstream bug" in (
        safety.transitions_copy()[-1].reason)
    commander.stop()  # still sends the final enable=0
    (last,) = drain(rx)
    assert commander.records[-1].command.enable is False and bytes(last.data)
    with pytest.raises(ConfigError, match="needs an angle command"):
        Commander(tx, load_profile("toyota_rav4"), safety, board.snapshot)
    with pytest.raises(RuntimeError, match="already started"):
        commander._thread = threading.current_thread()
        commander.start()
