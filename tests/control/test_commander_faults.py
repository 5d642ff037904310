"""The commander cannot die engaged: encode failures, thread death, unencodable configuration.

Real python-can virtual buses, the real safety layer, estimator and input board; the faults
are injected into the encoder and the tick, where a cantools range error or a bug would
strike.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import can
import pytest

from invehicle.bus.txguard import TxGuard
from invehicle.control.commander import Commander
from invehicle.control.limits import load_safety_config
from invehicle.control.safety import EngageState, Safety, SafetyInputs
from invehicle.errors import ConfigError
from invehicle.vehicle.profile import load_profile
from invehicle.vehicle.state import COMPONENTS, VehicleState

DBW = load_profile("dbw")
CMD = DBW.codec().spec("SteerCmd").message


def good(now: float) -> SafetyInputs:
    state = VehicleState(now, math.radians(2.0), 0.0, 12.0, 0.0, 0.1,
                         std={c: 0.01 for c in COMPONENTS},
                         age={"angle": 0.005, "speed": 0.005, "torque": 0.005})
    return SafetyInputs(state=state, driver_torque=0.1, frame_t=now - 0.03,
                        prediction_t=now - 0.04, prediction_angle=math.radians(3.0))


def engaged_commander(bus: can.BusABC, clock) -> tuple[Safety, Commander]:
    safety = Safety(load_safety_config(auto_engage=True, recover_hold_s=0.02),
                    DBW.override_torque)
    commander = Commander(bus, DBW, safety, good, clock=clock)
    while safety.state is not EngageState.ENGAGED:
        commander.tick()
        clock.advance(0.02)
    return safety, commander


class FakeClock:
    def __init__(self) -> None:
        self.t = 1_700_000_000.0

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


def decoded(rx: can.BusABC) -> list[dict]:
    out = []
    while (msg := rx.recv(timeout=0.0)) is not None:
        out.append(CMD.decode(bytes(msg.data), decode_choices=False))
    return out


def test_an_encode_failure_mid_drive_sends_enable_0_in_that_tick_and_faults(buses):
    tx, rx = buses
    clock = FakeClock()
    safety, commander = engaged_commander(tx, clock)
    decoded(rx)
    original = commander.encoder.frame

    def broken(name, signals, timestamp=0.0):
        if signals["ENABLE"] == 1:
            raise ValueError('"CMD_ANGLE" value 9999 is greater than the maximum')
        return original(name, signals, timestamp)

    commander.encoder.frame = broken
    assert commander.tick() is None
    (frame,) = decoded(rx)
    assert frame["ENABLE"] == 0
    assert safety.state is EngageState.FAULT
    assert safety.transitions_copy()[-1].reason.startswith(
        "commander_error: tick failed: ValueError:")
    for _ in range(3):  # FAULT: ENABLE=0 frames, which encode fine
        clock.advance(0.02)
        assert commander.tick().command.enable is False
    commander.encoder.frame = original
    while safety.state is not EngageState.ENGAGED:  # recovers after the hold, like any fault
        clock.advance(0.02)
        commander.tick()
    assert commander.counts["tick_errors"] == 1


def test_an_encoder_that_cannot_build_anything_still_faults_and_never_raises(buses):
    tx, rx = buses
    clock = FakeClock()
    safety, commander = engaged_commander(tx, clock)
    decoded(rx)

    def dead(name, signals, timestamp=0.0):
        raise RuntimeError("encoder gone")

    commander.encoder.frame = dead
    assert commander.tick() is None  # nothing could be sent, but nothing escaped either
    assert decoded(rx) == [] and safety.state is EngageState.FAULT
    commander.stop()  # the final ENABLE=0 also fails to build: logged, not raised


def test_a_thread_that_dies_is_seen_dead_with_its_reason_and_sends_enable_0(buses):
    tx, rx = buses
    safety = Safety(load_safety_config(auto_engage=True, recover_hold_s=0.02),
                    DBW.override_torque)
    commander = Commander(tx, DBW, safety, good)
    assert commander.alive()  # not started yet: nothing to supervise

    def fatal(timing=None):
        raise SystemExit("interpreter shutting down")  # not an Exception: tick cannot catch it

    commander.tick = fatal
    commander.start()
    deadline = time.monotonic() + 5
    while commander.alive() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not commander.alive()
    assert commander.failure == "SystemExit: interpreter shutting down"
    assert [f["ENABLE"] for f in decoded(rx)] == [0]
    commander.stop()
    assert commander.alive()  # stopped on purpose: not a death


def test_a_broken_safety_shutdown_still_sends_the_final_enable_0(buses):
    tx, rx = buses
    clock = FakeClock()
    safety, commander = engaged_commander(tx, clock)
    decoded(rx)

    def broken(now, inputs=None):
        raise RuntimeError("bug in shutdown")

    safety.shutdown = broken
    commander.stop()
    assert [f["ENABLE"] for f in decoded(rx)] == [0]


def test_a_safety_file_whose_angle_the_command_cannot_carry_is_refused_at_start(buses):
    tx, _ = buses
    cfg = load_safety_config()
    wide = replace(cfg, limits=replace(cfg.limits, max_angle_deg=5000.0,
                                       model_output_max_deg=6000.0))
    with pytest.raises(ConfigError, match=r"SteerCmd cannot carry the command at "
                                          r"max_angle_deg = 5000 deg"):
        Commander(tx, DBW, Safety(wide, 2.0), good)


def test_fixed_fields_the_dbc_cannot_carry_are_refused_at_start(buses):
    tx, _ = buses
    broken = replace(DBW, command=replace(DBW.command, fixed={**DBW.command.fixed,
                                                              "CMD_TYPE": math.nan}))
    with pytest.raises(ConfigError, match="cannot carry the ENABLE=0 command"):
        Commander(tx, broken, Safety(load_safety_config(), 2.0), good)


def test_a_tx_guard_refuses_foreign_ids_and_the_commander_sees_a_bus_error(buses):
    tx, rx = buses
    clock = FakeClock()
    errors = []
    guard = TxGuard(tx, [(0x123, False)], "test")  # not SteerCmd
    safety = Safety(load_safety_config(auto_engage=True, recover_hold_s=0.02), 2.0)
    commander = Commander(guard, DBW, safety, good, clock=clock,
                          on_bus_error=lambda t, d: errors.append(d))
    record = commander.tick()
    assert record is not None and not record.sent
    assert guard.refused == 1 and rx.recv(timeout=0.0) is None
    assert errors and "test may not transmit 0x210 (allowed: 0x123)" in errors[0]
    guard.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
    assert rx.recv(timeout=1.0).arbitration_id == 0x123
    assert guard.channel_info == tx.channel_info  # the rest passes through


def test_every_record_reaches_on_sent_and_a_safety_that_cannot_fault_is_survived(buses):
    tx, rx = buses
    clock = FakeClock()
    seen = []
    safety = Safety(load_safety_config(auto_engage=True, recover_hold_s=0.02), 2.0)
    commander = Commander(tx, DBW, safety, good, clock=clock, on_sent=seen.append)
    commander.tick()
    assert [r.command.t for r in seen] == [clock.t] and seen[0].sent

    def no_inputs(now):
        raise KeyError("board gone")

    def cannot_fault(now, reason):
        raise RuntimeError("safety broken too")

    commander.inputs, safety.fault = no_inputs, cannot_fault
    clock.advance(0.02)
    assert commander.tick() is None
    assert [f["ENABLE"] for f in decoded(rx)] == [0, 0]  # the good tick, then the fail-safe one
    assert not seen[-1].command.enable


def test_a_state_without_field_ages_is_judged_by_its_own_time():
    safety = Safety(load_safety_config(), 2.0)
    now = 1_700_000_000.0
    bare = VehicleState(now - 1.0, 0.0, 0.0, 10.0, 0.0, 0.0, std={c: 0.0 for c in COMPONENTS},
                        age={})
    failed = safety.check(now, replace(good(now), state=bare))
    assert [(c.value, d) for c, d in failed] == [("state_stale", "state 1000 ms old")]
    assert safety.check(now, replace(good(now), state=replace(bare, t=now))) == []
