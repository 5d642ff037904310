"""``kernel_filters``: a reader receives only its own messages (python-can filters on the bus).

On socketcan the filters go into the kernel (tests/vcan/test_fullload_vcan.py proves that on a
real vcan0 at full bus load); here the virtual interface applies the same filters in python-can,
which is enough to show what gets through and that the default is unchanged.
"""

from __future__ import annotations

import math

import can
import pytest

from invehicle.bus.codec import FrameEncoder
from invehicle.bus.reader import BusReader, message_filters
from invehicle.bus.spec import open_bus
from invehicle.errors import ConfigError
from invehicle.vehicle.live import VehicleReader, open_vehicle_reader


def _report(angle: float = 1.0) -> dict:
    flags = ("LIMITING_VALUE", "LIMITING_RATE", "EXTERNAL_CONTROL", "OVERRIDE_ACTIVE",
             "OVERRIDE_OTHER", "OVERRIDE_LATCHED", "READY", "ENABLED", "FAULT", "TIMEOUT",
             "BAD_CRC", "BAD_RC")
    return {"ANGLE": angle, "TORQUE": 0.0, "CMD_TYPE": 2, "CMD_ANGLE": 0.0,
            **{flag: 0 for flag in flags}}


def _traffic(enc: FrameEncoder) -> list[can.Message]:
    """Watched messages, our own SteerCmd, a filler ID and an extended frame with a DBC's ID."""
    return [
        enc.frame("SteerReport1", _report(1.0)),
        can.Message(arbitration_id=0x300, is_extended_id=False, data=b"\x01" * 8),
        enc.frame("VehicleVelocity", {"VEH_VEL_BRK": 10.0, "VEH_VEL_PRPL": 10.0, "DIR_SRC": 0}),
        enc.frame("SteerCmd", {"CMD_TYPE": 2, "CMD_ANGLE": 5.0, "ENABLE": 1, "CLEAR": 0,
                               "IGNORE": 0, "RATE_LIMIT": 0, "ACCEL_LIMIT": 0}),
        can.Message(arbitration_id=0x100, is_extended_id=True, data=b"\x00" * 8),
        enc.frame("SteerReport1", _report(2.0)),
    ]


def test_message_filters_match_ids_exactly_with_the_frame_format(dbw):
    filters = message_filters(dbw.codec(), ["VehicleVelocity", "SteerReport1"])
    assert filters == [{"can_id": 0x100, "can_mask": 0x7FF, "extended": False},
                       {"can_id": 0x107, "can_mask": 0x7FF, "extended": False}]
    with pytest.raises(ConfigError, match="not in the DBC"):
        message_filters(dbw.codec(), ["NoSuchMessage"])


@pytest.mark.parametrize("kernel_filters", [False, True])
def test_vehicle_reader_with_filters_sees_only_watched_messages(dbw, request, kernel_filters):
    channel = f"filters_{request.node.name}"
    reader = open_vehicle_reader(dbw, f"virtual:{channel}", kernel_filters=kernel_filters)
    tx = open_bus(f"virtual:{channel}")
    enc = FrameEncoder(dbw.codec())
    try:
        for msg in _traffic(enc):
            tx.send(msg)
        expected = 3 if kernel_filters else 6
        assert reader.wait_for(lambda r: r.frames_seen >= expected, timeout=5)
        # a last frame proves nothing else was still on its way
        tx.send(enc.frame("VehicleVelocity", {
            "VEH_VEL_BRK": 11.0, "VEH_VEL_PRPL": 11.0, "DIR_SRC": 0}))
        assert reader.wait_for(lambda r: r.latest("VehicleVelocity").signals["VEH_VEL_BRK"]
                               == pytest.approx(11.0), timeout=5)
    finally:
        reader.stop()
        tx.shutdown()
    health = reader.health()
    if kernel_filters:
        assert reader.frames_seen == 4
        assert health.rejected == {} and health.accepted == 4
        assert reader.latest("SteerCmd") is None
    else:  # the default is what it always was: everything on the bus is judged
        assert reader.frames_seen == 7
        assert health.rejected == {"unknown_id": 2}
        assert reader.latest("SteerCmd") is not None
    assert reader.value("angle").value == pytest.approx(math.radians(2.0))


def test_bus_reader_filters_on_every_dbc_message(dbw, request):
    channel = f"filters_{request.node.name}"
    rx, tx = open_bus(f"virtual:{channel}"), open_bus(f"virtual:{channel}")
    reader = BusReader(dbw.codec())
    try:
        reader.start(rx, own=True, kernel_filters=True)
        assert rx.filters == message_filters(dbw.codec(), ["SteerCmd", "SteerReport1",
                                                           "VehicleVelocity"])
        for msg in _traffic(FrameEncoder(dbw.codec())):
            tx.send(msg)
        assert reader.wait_for(lambda r: r.frames_seen >= 4, timeout=5)
    finally:
        reader.stop()
        tx.shutdown()
    assert reader.health().accepted == 4 and reader.health().rejected == {}


def test_a_bus_with_its_own_filters_is_refused_and_left_as_it_was(dbw, request):
    own = [{"can_id": 0x300, "can_mask": 0x7FF, "extended": False}]
    bus = open_bus(f"virtual:filters_{request.node.name}", can_filters=own)
    try:
        with pytest.raises(ConfigError, match="already has filters"):
            VehicleReader(dbw).start(bus, kernel_filters=True)
        assert bus.filters == own
    finally:
        bus.shutdown()
