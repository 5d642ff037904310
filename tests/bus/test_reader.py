"""The live reader on real python-can buses (virtual, udp_multicast) under a can.Notifier."""

from __future__ import annotations

import math
import threading
import time

import can
import pytest

from invehicle.bus.codec import FrameEncoder
from invehicle.bus.reader import E2E_FAILURE_LIMIT, BusReader
from invehicle.bus.spec import open_bus
from invehicle.vehicle.live import VehicleReader, open_vehicle_reader


class FakeClock:
    """A settable clock for staleness (the reader's clock is injectable for exactly this)."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def _report(angle_deg=1.5, torque=0.5, override=0, fault=0):
    return {"ANGLE": angle_deg, "LIMITING_VALUE": 0, "LIMITING_RATE": 0, "CMD_TYPE": 2,
            "CMD_ANGLE": 0, "TORQUE": torque, "EXTERNAL_CONTROL": 0,
            "OVERRIDE_ACTIVE": override, "OVERRIDE_OTHER": 0, "OVERRIDE_LATCHED": 0, "READY": 1,
            "ENABLED": 0, "FAULT": fault, "TIMEOUT": 0, "BAD_CRC": 0, "BAD_RC": 0}


def _velocity(kmh=36.0):
    return {"VEH_VEL_BRK": kmh, "VEH_VEL_PRPL": kmh, "DIR_SRC": 0}


@pytest.fixture()
def virtual_pair(request):
    name = f"reader_{request.node.name}"
    rx, tx = open_bus(f"virtual:{name}"), open_bus(f"virtual:{name}")
    yield rx, tx
    rx.shutdown()
    tx.shutdown()


def test_vehicle_reader_keeps_latest_fields_flags_and_freshness(dbw, virtual_pair):
    rx, tx = virtual_pair
    clock = FakeClock()
    reader = VehicleReader(dbw, clock=clock)
    updates = []
    reader.subscribe_fields(updates.append)
    encoder = FrameEncoder(dbw.codec())
    reader.start(rx)
    try:
        tx.send(encoder.frame("SteerReport1", _report(angle_deg=-12.3, torque=1.25, override=1)))
        tx.send(encoder.frame("VehicleVelocity", _velocity(72.0)))
        assert reader.wait_for(lambda r: r.frames_seen >= 2, timeout=5)
    finally:
        reader.stop()
    snap = reader.vehicle_snapshot()
    assert snap.fields["angle"].value == pytest.approx(math.radians(-12.3))
    assert snap.fields["speed"].value == pytest.approx(20.0)
    assert snap.fields["torque"].value == pytest.approx(1.25)
    assert snap.flags["override"].value == 1.0 and snap.flags["kit_fault"].value == 0.0
    assert snap.complete and snap.ages["angle"] == 0.0
    assert sorted(u.field for u in updates) == ["angle", "kit_fault", "override", "speed",
                                                "torque"]
    # staleness on the reader's clock: SteerReport1 times out after 100 ms, velocity after 200
    clock.t += 0.15
    assert not reader.field_is_fresh("angle") and reader.field_is_fresh("speed")
    assert not reader.is_fresh("SteerReport1") and reader.is_fresh("VehicleVelocity")
    assert reader.age("SteerReport1") == pytest.approx(0.15)
    clock.t += 0.1
    assert not reader.vehicle_snapshot().fresh["speed"]
    assert reader.age("SteerCmd") == math.inf and reader.latest("SteerCmd") is None
    assert reader.health().accepted == 2 and reader.health().bus_errors == 0
    assert reader.health().handled_t == 100.0  # the clock when it checked its last frame


def test_invalid_marker_gives_no_update_so_the_field_goes_stale(dbw):
    clock = FakeClock()
    reader = VehicleReader(dbw, clock=clock)
    encoder = FrameEncoder(dbw.codec())
    reader.on_message_received(encoder.frame("SteerReport1", _report(angle_deg=3.0),
                                             timestamp=1.0))
    clock.t += 0.05
    reader.on_message_received(encoder.frame("SteerReport1", _report(angle_deg=-819.2),
                                             timestamp=1.05))
    assert reader.value("angle").value == pytest.approx(math.radians(3.0))
    assert reader.field_age("angle") == pytest.approx(0.05)  # not refreshed by the invalid one
    assert reader.age("SteerReport1") == 0.0  # the message itself is fine
    assert reader.stream.stats()["rejected"]["invalid_value"] == 1
    with pytest.raises(KeyError, match="neither a field nor a flag"):
        reader.value("yaw")


def test_consecutive_e2e_failures_are_counted_per_message_and_reset(dbw):
    clock = FakeClock()
    reader = VehicleReader(dbw, clock=clock)
    encoder = FrameEncoder(dbw.codec())
    assert reader.health().handled_t is None
    for k in range(E2E_FAILURE_LIMIT):
        clock.t = 100.0 + k
        frame = encoder.frame("SteerReport1", _report(), timestamp=k * 0.01)
        frame.data[7] ^= 0x01  # CRC broken
        reader.on_message_received(frame)
    health = reader.health()
    assert health.rejected == {"bad_crc": E2E_FAILURE_LIMIT}
    assert health.handled_t == 100.0 + E2E_FAILURE_LIMIT - 1  # a rejected frame counts too
    assert health.e2e_faulted() == ["SteerReport1"]
    repeat = encoder.frame("VehicleVelocity", _velocity(), timestamp=0.1)
    reader.on_message_received(repeat)
    reader.on_message_received(can.Message(timestamp=0.11, arbitration_id=repeat.arbitration_id,
                                           is_extended_id=False, data=repeat.data))  # same rc
    assert reader.e2e_failure_run("VehicleVelocity") == 1
    reader.on_message_received(encoder.frame("SteerReport1", _report(), timestamp=0.2))
    assert reader.health().e2e_faulted() == [] and reader.e2e_failure_run("SteerReport1") == 0


def test_bus_errors_are_counted_and_flagged_not_raised(dbw, virtual_pair):
    """A bus that fails under the Notifier (here: shut down beneath it) is counted."""
    rx, tx = virtual_pair
    reader = BusReader(dbw.codec())
    reader.start(rx)
    try:
        rx.shutdown()  # every recv now raises CanOperationError
        assert reader.wait_for(lambda r: r.health().bus_errors >= 2, timeout=5)
        health = reader.health()
        assert "closed" in health.last_bus_error or "CanOperationError" in health.last_bus_error
        assert health.handled_t is not None and health.handled_t <= time.time()
        started, count = time.monotonic(), health.bus_errors
        time.sleep(0.3)
        errors, waited = reader.health().bus_errors - count, time.monotonic() - started
        # backed off: a failing bus does not spin the Notifier thread (fewer than one error per
        # 10 ms of the window as measured, however long a loaded machine made the sleep)
        assert errors < waited / 0.01, (errors, waited)
    finally:
        reader.stop()


def test_a_failing_subscriber_is_counted_and_others_still_run(dbw):
    reader = BusReader(dbw.codec())
    got = []

    def broken(_verdict):
        raise RuntimeError("subscriber bug")
    reader.subscribe(broken)
    unsubscribe = reader.subscribe(got.append)
    encoder = FrameEncoder(dbw.codec())
    reader.on_message_received(encoder.frame("VehicleVelocity", _velocity(), timestamp=1.0))
    assert len(got) == 1 and reader.health().callback_errors == 1
    unsubscribe()
    reader.on_message_received(encoder.frame("VehicleVelocity", _velocity(), timestamp=1.02))
    assert len(got) == 1 and reader.health().accepted == 2


def test_snapshots_from_another_thread_are_consistent_while_frames_stream(dbw, virtual_pair):
    rx, tx = virtual_pair
    reader = VehicleReader(dbw)
    encoder = FrameEncoder(dbw.codec())
    reader.start(rx)
    stop = threading.Event()
    problems = []

    def poll():
        while not stop.is_set():
            snap = reader.vehicle_snapshot()
            if set(snap.fields) - {"angle", "speed", "torque"} or \
                    any(not math.isfinite(u.value) for u in snap.fields.values()):
                problems.append(snap)
    poller = threading.Thread(target=poll)
    poller.start()
    try:
        for k in range(400):
            tx.send(encoder.frame("SteerReport1", _report(angle_deg=k / 10)))
        assert reader.wait_for(lambda r: r.frames_seen >= 400, timeout=10)
    finally:
        stop.set()
        poller.join()
        reader.stop()
    assert not problems
    assert reader.value("angle").value == pytest.approx(math.radians(39.9))
    assert reader.health().accepted == 400


def test_open_vehicle_reader_over_udp_multicast_uses_epoch_receive_times(dbw, mcast_group):
    reader = open_vehicle_reader(dbw, mcast_group)
    tx = open_bus(mcast_group)
    encoder = FrameEncoder(dbw.codec())
    try:
        before = time.time()
        # udp_multicast carries the sender's timestamp field but python-can replaces it with
        # the kernel's receive time (Unix epoch), which is what the pipeline's clock is.
        tx.send(encoder.frame("VehicleVelocity", _velocity(18.0), timestamp=12.5))
        assert reader.wait_for(lambda r: r.frames_seen >= 1, timeout=5)
        after = time.time()
    finally:
        tx.shutdown()
        reader.stop()
    update = reader.value("speed")
    assert update.value == pytest.approx(5.0)
    assert before - 0.01 <= update.t <= after + 0.01
    assert reader.field_is_fresh("speed", now=update.t + 0.1)


def test_a_frame_processed_late_counts_as_old_from_its_receive_time(dbw):
    """A reader running behind a loaded bus must not call seconds-old frames fresh."""
    import time as _time

    reader = VehicleReader(dbw)  # the wall clock, as on a live bus
    encoder = FrameEncoder(dbw.codec())
    stamp = _time.time() - 8.0
    reader.on_message_received(encoder.frame("SteerReport1", _report(angle_deg=1.0),
                                             timestamp=stamp))
    age = reader.field_age("angle")
    # 8 s old when processed, plus however long this (loaded) process took since: measured
    assert 8.0 - 1e-3 <= age <= _time.time() - stamp + 1e-3, age
    assert not reader.field_is_fresh("angle")
