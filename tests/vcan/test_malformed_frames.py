"""Malformed frames sent with can-utils are rejected and counted by the live reader.

Two VehicleReaders listen on vcan0 through python-can's socketcan interface: one as by default,
one with ``kernel_filters`` (CAN_RAW_FILTER: the kernel hands it only the profile's message
IDs). The frames are written as cansend arguments (valid ones encoded with FrameEncoder), so
the wire bytes come from outside python-can. A repeated rolling counter is only an error
within the message's timeout (100 ms for SteerReport1; after it any value is accepted again),
which separate cansend processes cannot promise in an emulated guest: that case is played by
canplayer from a three-line log, 1 ms apart.
"""

from __future__ import annotations

import math
import subprocess
from collections import Counter

import pytest

from invehicle.bus.codec import FrameEncoder
from invehicle.vehicle.live import open_vehicle_reader
from invehicle.vehicle.profile import load_profile

from .helpers import one_cpu

pytestmark = pytest.mark.vcan


def _report(angle: float) -> dict:
    flags = ("LIMITING_VALUE", "LIMITING_RATE", "EXTERNAL_CONTROL", "OVERRIDE_ACTIVE",
             "OVERRIDE_OTHER", "OVERRIDE_LATCHED", "READY", "ENABLED", "FAULT", "TIMEOUT",
             "BAD_CRC", "BAD_RC")
    return {"ANGLE": angle, "TORQUE": 0.5, "CMD_TYPE": 2, "CMD_ANGLE": 0.0,
            **{flag: 0 for flag in flags}}


def _text(msg) -> str:
    return f"{msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()}"


def _frames() -> tuple[list[tuple[str, str | None]], list[tuple[str, str | None]]]:
    """(frame as ``ID#DATA``, reason the reader must give or None for accepted), in send order:
    the cansend frames, then the canplayer burst."""
    enc = FrameEncoder(load_profile("dbw").codec())
    first = _text(enc.frame("SteerReport1", _report(1.0)))                # RC 0
    second = enc.frame("SteerReport1", _report(2.0))                      # RC 1
    third = _text(enc.frame("SteerReport1", _report(3.0)))                # RC 2
    data = bytes(second.data)
    velocity = _text(enc.frame("VehicleVelocity", {"VEH_VEL_BRK": 36.0, "VEH_VEL_PRPL": 36.0,
                                                   "DIR_SRC": 0}))
    cansend = [
        (first, None),
        ("100#" + data[:7].hex().upper(), "bad_dlc"),                     # 7 bytes, DBC says 8
        ("100#" + (data[:7] + bytes([data[7] ^ 0x01])).hex().upper(), "bad_crc"),
        ("123#0011223344556677", "unknown_id"),
        ("100#R", "remote_frame"),
        (velocity, None),
    ]
    burst = [(_text(second), None), (_text(second), "bad_counter"), (third, None)]
    return cansend, burst


def test_malformed_frames_from_can_utils_are_rejected_and_counted_by_reason(vcan_iface,
                                                                            tmp_path):
    profile = load_profile("dbw")
    plain = open_vehicle_reader(profile, f"socketcan:{vcan_iface}")
    filtered = open_vehicle_reader(profile, f"socketcan:{vcan_iface}", kernel_filters=True)
    cansend, burst = _frames()
    burst_log = tmp_path / "burst.log"
    burst_log.write_text("".join(f"(1700000000.{k:06d}) {vcan_iface} {text}\n"
                                 for k, (text, _reason) in enumerate(burst, start=1000)))
    try:
        for text, _reason in cansend:
            subprocess.run(["cansend", vcan_iface, text], check=True, timeout=60)
        subprocess.run(one_cpu(["canplayer", "-I", str(burst_log)]), check=True, timeout=60)
        # the last frame is valid: once it is in, everything before it has been judged
        for reader in (plain, filtered):
            assert reader.wait_for(lambda r: r.value("angle") is not None
                                   and r.value("angle").value == pytest.approx(math.radians(3)),
                                   timeout=60), reader.health().as_dict()
    finally:
        plain.stop()
        filtered.stop()
    frames = cansend + burst
    expected = dict(Counter(reason for _frame, reason in frames if reason))
    health = plain.health()
    assert plain.frames_seen == len(frames)
    assert health.rejected == expected
    assert health.accepted == 4 and health.bus_errors == 0
    assert health.e2e_failure_runs == {}  # E2E failures, then a valid frame: the run is over
    # the kernel never delivered 0x123 to the filtered reader: it cannot even count it
    del expected["unknown_id"]
    assert filtered.frames_seen == len(frames) - 1
    assert filtered.health().rejected == expected and filtered.health().accepted == 4
    assert plain.value("speed").value == pytest.approx(10.0)  # 36 km/h
