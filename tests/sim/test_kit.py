"""The kit's SteerCmd acceptance: CRC, rolling counter, 100 ms timeout, flags, engage states."""

from __future__ import annotations

import can
import pytest

from invehicle.bus.codec import FrameEncoder
from invehicle.sim.busframes import steer_report
from invehicle.sim.kit import DEFAULT_RATE_DPS, Kit
from invehicle.vehicle.profile import load_profile

PROFILE = load_profile("dbw")
T0 = 1_767_225_600.0


def command(encoder: FrameEncoder, t: float, angle: float = 12.5, enable: int = 1,
            **extra) -> can.Message:
    signals = {**PROFILE.command.fixed, "CMD_ANGLE": angle, "ENABLE": enable, **extra}
    return encoder.frame("SteerCmd", signals, t)


@pytest.fixture()
def kit() -> Kit:
    return Kit(PROFILE.codec())


@pytest.fixture()
def enc() -> FrameEncoder:
    return FrameEncoder(PROFILE.codec())


def test_valid_command_engages_and_is_followed(kit, enc):
    assert kit.state == "idle" and kit.actuator_command() is None
    assert kit.receive(command(enc, T0, angle=-30.0))
    kit.update(T0 + 0.01)
    assert kit.engaged
    cmd = kit.actuator_command()
    assert cmd is not None and cmd.angle_deg == pytest.approx(-30.0)
    assert cmd.rate_dps == DEFAULT_RATE_DPS
    status = kit.status()
    assert status.enabled and not (status.bad_crc or status.bad_rc or status.timeout)


def test_bad_crc_is_ignored_and_flagged_until_a_good_command(kit, enc):
    kit.receive(command(enc, T0, angle=10.0))
    bad = command(enc, T0 + 0.02, angle=200.0)
    data = bytearray(bad.data)
    data[7] ^= 0x5A
    bad.data = data
    assert not kit.receive(bad)
    assert kit.counts["bad_crc"] == 1
    assert kit.actuator_command().angle_deg == pytest.approx(10.0)  # the bad one not applied
    assert kit.status().bad_crc
    report = steer_report(0.0, 0.0, kit.status())
    assert report["BAD_CRC"] == 1
    assert kit.receive(command(enc, T0 + 0.04, angle=11.0))
    assert not kit.status().bad_crc


def test_repeated_rolling_counter_is_ignored_and_flagged(kit, enc):
    first = command(enc, T0, angle=5.0)
    assert kit.receive(first)
    stale = can.Message(timestamp=T0 + 0.02, arbitration_id=first.arbitration_id,
                        data=first.data, is_extended_id=False)  # same rc, same CRC: a replay
    assert not kit.receive(stale)
    assert kit.counts["bad_rc"] == 1 and kit.status().bad_rc
    assert steer_report(0.0, 0.0, kit.status())["BAD_RC"] == 1


def test_no_valid_command_for_100_ms_times_out_and_hands_back(kit, enc):
    kit.receive(command(enc, T0))
    kit.update(T0 + 0.099)
    assert kit.engaged and not kit.status().timeout
    kit.update(T0 + 0.101)
    assert not kit.engaged and kit.actuator_command() is None
    assert kit.status().timeout
    events = kit.take_events()
    assert [e.kind for e in events] == ["timeout"]
    assert events[0].t == pytest.approx(T0 + 0.1)
    assert kit.counts["timeouts"] == 1


def test_bad_commands_do_not_keep_the_kit_alive(kit, enc):
    kit.receive(command(enc, T0))
    for i in range(1, 8):  # a stream of bad-CRC frames every 20 ms
        bad = command(enc, T0 + 0.02 * i)
        bad.data = bytearray(bad.data[:7]) + bytes([bad.data[7] ^ 1])
        kit.receive(bad)
        kit.update(T0 + 0.02 * i)
    assert not kit.engaged and kit.status().timeout and kit.status().bad_crc
    assert kit.counts["bad_crc"] == 7 and kit.counts["timeouts"] == 1


def test_a_gap_between_commands_is_a_timeout_even_if_noticed_late(kit, enc):
    kit.receive(command(enc, T0))
    kit.receive(command(enc, T0 + 0.15))  # the plant was busy: both drained at once
    events = kit.take_events()
    assert [e.kind for e in events] == ["timeout"]
    assert kit.counts["timeouts"] == 1


def test_after_a_timeout_any_counter_value_is_accepted_again(kit, enc):
    first = command(enc, T0)
    kit.receive(first)
    kit.update(T0 + 0.2)
    again = can.Message(timestamp=T0 + 0.25, arbitration_id=first.arbitration_id,
                        data=first.data, is_extended_id=False)
    assert kit.receive(again)
    assert kit.counts["bad_rc"] == 0


def test_wrong_length_and_torque_commands_are_rejected(kit, enc):
    short = command(enc, T0)
    short.data = short.data[:6]
    short.dlc = 6
    assert not kit.receive(short) and kit.counts["bad_dlc"] == 1
    torque = enc.frame("SteerCmd", {**PROFILE.command.fixed, "CMD_TYPE": 1, "CMD_TORQUE": 1.0,
                                    "ENABLE": 1}, T0 + 0.02)
    assert not kit.receive(torque) and kit.counts["unsupported_cmd_type"] == 1
    assert not kit.engaged


def test_enable_zero_disengages_without_a_timeout(kit, enc):
    kit.receive(command(enc, T0))
    kit.receive(command(enc, T0 + 0.02, enable=0))
    kit.update(T0 + 0.03)
    assert kit.state == "idle" and kit.take_events() == []
    assert kit.counts["disengaged_by_command"] == 1


def test_override_blocks_engagement_until_it_ends(kit, enc):
    kit.receive(command(enc, T0))
    kit.override(T0 + 0.01, 6.0)
    assert kit.status().override and not kit.engaged
    kit.receive(command(enc, T0 + 0.03))
    kit.update(T0 + 0.04)
    assert kit.state == "override"
    kit.update(T0 + 6.02)
    kit.receive(command(enc, T0 + 6.03))
    assert kit.engaged


@pytest.mark.parametrize("raw, dps", [(0, DEFAULT_RATE_DPS), (100, 100.0), (1020, 2000.0)])
def test_rate_limit_field(kit, enc, raw, dps):
    kit.receive(command(enc, T0, RATE_LIMIT=raw))
    assert kit.actuator_command().rate_dps == pytest.approx(dps)


def test_a_simulator_stall_pauses_the_kit_clock(kit, enc):
    kit.receive(command(enc, T0))
    kit.pause(0.2)  # the plant could not run for 200 ms: simulated time stood still
    kit.update(T0 + 0.25)
    assert kit.engaged and not kit.status().timeout
    kit.update(T0 + 0.31)
    assert not kit.engaged and kit.status().timeout
