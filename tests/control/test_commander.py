"""The commander on a real python-can bus (virtual), fed by a real estimator and input board."""

from __future__ import annotations

import math
import threading
import time
import uuid

import can
import numpy as np
import pytest

from invehicle.bus.validate import DecodedFrame, FrameValidator
from invehicle.control.commander import Commander
from invehicle.control.inputs import InputBoard
from invehicle.control.limits import load_safety_config
from invehicle.control.safety import Check, EngageState, Safety
from invehicle.errors import ConfigError
from invehicle.vehicle.fields import FieldUpdate
from invehicle.vehicle.profile import load_profile
from invehicle.vehicle.state import StateEstimator

DBW = load_profile("dbw")


class Feeder:
    """Plays the reader, camera and model threads: fresh state at 100 Hz, frames and
    predictions at 20 Hz, until told to stop one of them."""

    def __init__(self, board: InputBoard, estimator: StateEstimator,
                 target: float = math.radians(4.0)) -> None:
        self.board, self.estimator, self.target = board, estimator, target
        self.predicting = threading.Event()
        self.predicting.set()
        self.last_prediction_t = math.nan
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

    def __enter__(self) -> Feeder:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


@pytest.fixture
def buses():
    channel = f"cmd-{uuid.uuid4().hex[:8]}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    yield tx, rx
    tx.shutdown()
    rx.shutdown()


def rig(bus: can.BusABC, **config):
    cfg = load_safety_config(auto_engage=True, recover_hold_s=0.1, **config)
    safety = Safety(cfg, DBW.override_torque)
    estimator = StateEstimator(DBW)
    board = InputBoard(estimator)
    commander = Commander(bus, DBW, safety, board.snapshot, on_bus_error=board.note_bus_error)
    return safety, estimator, board, commander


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


def wait_until(predicate, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "condition not reached in time"
        time.sleep(0.005)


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


def test_a_hung_model_disengages_within_one_period(buses) -> None:
    tx, rx = buses
    safety, estimator, board, commander = rig(tx)
    with Feeder(board, estimator) as feeder:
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
