"""Full bus load on a real vcan0: 7,407 frames/s for 30 s, not one vehicle-state frame lost.

canplayer (can-utils, C) plays a log written on the host (:func:`.assets.build_fullload_log`):
the dbw kit's SteerReport1 (100 Hz) and VehicleVelocity (50 Hz) with CRC, rolling counter and a
sequence number, plus filler IDs to 7,407 frames/s, 100% of a 1 Mbit/s bus. The project's
VehicleReader reads vcan0 through python-can's socketcan interface with ``kernel_filters``:
the kernel hands it only the two watched IDs, which is what an in-vehicle reader on a loaded
bus must do (a Python process in the emulated guest cannot take 7,407 frames/s; on real
hardware the filters save the same work). Checked: every frame reached the bus (the kernel's
tx counter), the reader's 3,000 + 1,500 frames: none lost, none out of order, none rejected,
and that the reader kept up with what canplayer achieved in this run: the kernel receive times
it reports all lie within canplayer's run, so the rate they show is at least canplayer's own
(however slowly the guest ran; a reader stamping frames with its own, later, processing time
would fail). The absolute rates are reported (docs/vcan.md; a benchmark's business, not this
test's).
"""

from __future__ import annotations

import resource
import subprocess
import time
from pathlib import Path

import pytest

from invehicle.bus.validate import DecodedFrame
from invehicle.vehicle.live import open_vehicle_reader
from invehicle.vehicle.profile import load_profile

from .assets import ANGLE_OFFSET, FULLLOAD_RATE
from .helpers import CLOCK_EPS_S, one_cpu, patience_s

pytestmark = pytest.mark.vcan

# A reader that has stopped: no new frame for this long (a starved one with its large receive
# buffer catches up after the playback, however long that takes; only a stuck one waits this).
STUCK_S = 30.0


class SequenceCheck:
    """Counts the sequence numbers of accepted SteerReport1 / VehicleVelocity frames."""

    def __init__(self) -> None:
        self.seen = {"SteerReport1": 0, "VehicleVelocity": 0}
        self.last = {"SteerReport1": -1, "VehicleVelocity": -1}
        self.out_of_order = {"SteerReport1": 0, "VehicleVelocity": 0}
        self.report_times: list[float] = []  # kernel receive times of SteerReport1
        self.rejections: list[str] = []  # what the reader refused, for the failure message

    def on_verdict(self, verdict) -> None:
        if not isinstance(verdict, DecodedFrame):
            if len(self.rejections) < 5:
                self.rejections.append(f"{verdict.message or hex(verdict.frame_id)} "
                                       f"{verdict.reason.value} {verdict.detail}".strip())
            return
        if verdict.message == "SteerReport1":
            seq = round(verdict.signals["ANGLE"] * 10) + ANGLE_OFFSET
            self.report_times.append(verdict.t)
        else:
            seq = round(verdict.signals["VEH_VEL_BRK"] * 100)
        name = verdict.message
        self.seen[name] += 1
        if seq <= self.last[name]:
            self.out_of_order[name] += 1
        self.last[name] = seq


def _tx_packets(iface: str) -> int:
    return int(Path(f"/sys/class/net/{iface}/statistics/tx_packets").read_text())


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _catch_up(reader, target: int) -> None:
    """Wait until ``reader`` has seen ``target`` frames, for as long as it makes progress."""
    seen = -1
    while seen < reader.frames_seen < target:
        seen = reader.frames_seen
        reader.wait_for(lambda r: r.frames_seen >= target, timeout=STUCK_S)


def test_reader_with_kernel_filters_loses_nothing_at_full_bus_load(
        vcan_iface, fullload_log, record_property):
    expected = {"SteerReport1": fullload_log["report"], "VehicleVelocity": fullload_log["velocity"]}
    # an 8 MiB receive buffer, as docs/vcan.md tells a user on a slow or loaded machine: the
    # loaded host stalls the emulated guest for seconds, and the kernel's default (~200 KiB,
    # about 2 s of the 150 filtered frames/s) then overflows; with it a stall is caught up
    reader = open_vehicle_reader(load_profile("dbw"), f"socketcan:{vcan_iface},rcvbuf={8 << 20}",
                                 kernel_filters=True)
    check = SequenceCheck()
    reader.subscribe(check.on_verdict)
    try:
        tx0, cpu0, start = _tx_packets(vcan_iface), _cpu_s(), time.monotonic()
        began = time.time()  # the clock of the kernel's receive times
        subprocess.run(one_cpu(["canplayer", "-I", fullload_log["path"], f"{vcan_iface}=can0"]),
                       check=True, timeout=patience_s(300))
        ended = time.time()
        wall = time.monotonic() - start
        sent = _tx_packets(vcan_iface) - tx0
        _catch_up(reader, sum(expected.values()))
        cpu = _cpu_s() - cpu0
    finally:
        reader.stop()
    health = reader.health()
    lost = {k: expected[k] - check.seen[k] for k in expected}
    rate = sent / wall
    # the kernel's receive times of the first and last SteerReport1 span this many log frames
    between = fullload_log["last_report_line"] - fullload_log["first_report_line"]
    span = check.report_times[-1] - check.report_times[0] if len(check.report_times) > 1 else 0
    kernel_rate = between / span if span > 0 else 0.0
    record_property("vcan", (
        f"full load: canplayer put {sent} frames on {vcan_iface} in {wall:.1f} s = {rate:.0f} "
        f"frames/s ({rate / FULLLOAD_RATE:.1%} of {FULLLOAD_RATE}); kernel receive times: "
        f"{kernel_rate:.0f} frames/s; VehicleReader with kernel filters: {check.seen} frames, "
        f"lost {lost}, out of order {check.out_of_order}, rejected {health.rejected}, "
        f"{cpu:.1f} s CPU for the whole process"))
    assert sent == fullload_log["frames"]
    assert lost == {"SteerReport1": 0, "VehicleVelocity": 0}, (
        f"lost {lost}; the reader rejected {health.rejected}, first: {check.rejections}")
    assert check.out_of_order == {"SteerReport1": 0, "VehicleVelocity": 0}
    assert health.rejected == {} and health.bus_errors == 0
    assert health.accepted == sum(expected.values())
    # kept up with the sender: every frame it reports was on the bus while canplayer ran (the
    # kernel's receive times, not the reader's own), so between / span >= between / wall
    first, last = check.report_times[0], check.report_times[-1]
    assert began - CLOCK_EPS_S <= first <= last <= ended + CLOCK_EPS_S, (
        f"SteerReport1 receive times {first:.3f}-{last:.3f} outside canplayer's run "
        f"{began:.3f}-{ended:.3f}")
    assert kernel_rate >= between / (ended - began + CLOCK_EPS_S), (
        f"{kernel_rate:.0f} frames/s on the reader's times, canplayer's run "
        f"{between / (ended - began):.0f}")
