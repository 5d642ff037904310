"""Full bus load on a real vcan0: 7,407 frames/s for 30 s, not one vehicle-state frame lost.

canplayer (can-utils, C) plays a log written on the host (:func:`.assets.build_fullload_log`):
the dbw kit's SteerReport1 (100 Hz) and VehicleVelocity (50 Hz) with CRC, rolling counter and a
sequence number, plus filler IDs to 7,407 frames/s, 100% of a 1 Mbit/s bus. The project's
VehicleReader reads vcan0 through python-can's socketcan interface with ``kernel_filters``:
the kernel hands it only the two watched IDs, which is what an in-vehicle reader on a loaded
bus must do (a Python process in the emulated guest cannot take 7,407 frames/s; on real
hardware the filters save the same work). Checked: every frame reached the bus (the kernel's
tx counter), the bus rate (canplayer's wall time and the kernel's receive timestamps), and the
reader's 3,000 + 1,500 frames: none lost, none out of order, none rejected.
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

pytestmark = pytest.mark.vcan

# Rate the bus must reach, as a share of 7,407 frames/s, measured on the kernel's receive times
# of the first and last SteerReport1 (29.99 s of log apart): what candump's timestamps would
# say, without canplayer's start-up. canplayer sends whatever is due every millisecond, so it
# holds the log's average unless the guest is starved for seconds. Measured in the emulated
# guest with the 2-core host at load 4-6: 98.2-100.0% (canplayer's wall time: 97.1-99.4%).
MIN_RATE_SHARE = 0.95


class SequenceCheck:
    """Counts the sequence numbers of accepted SteerReport1 / VehicleVelocity frames."""

    def __init__(self) -> None:
        self.seen = {"SteerReport1": 0, "VehicleVelocity": 0}
        self.last = {"SteerReport1": -1, "VehicleVelocity": -1}
        self.out_of_order = {"SteerReport1": 0, "VehicleVelocity": 0}
        self.report_times: list[float] = []  # kernel receive times of SteerReport1

    def on_verdict(self, verdict) -> None:
        if not isinstance(verdict, DecodedFrame):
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


def test_reader_with_kernel_filters_loses_nothing_at_full_bus_load(
        vcan_iface, fullload_log, record_property):
    expected = {"SteerReport1": fullload_log["report"], "VehicleVelocity": fullload_log["velocity"]}
    reader = open_vehicle_reader(load_profile("dbw"), f"socketcan:{vcan_iface}",
                                 kernel_filters=True)
    check = SequenceCheck()
    reader.subscribe(check.on_verdict)
    try:
        tx0, cpu0, start = _tx_packets(vcan_iface), _cpu_s(), time.monotonic()
        subprocess.run(["canplayer", "-I", fullload_log["path"], f"{vcan_iface}=can0"],
                       check=True, timeout=300)
        wall = time.monotonic() - start
        sent = _tx_packets(vcan_iface) - tx0
        reader.wait_for(lambda r: r.frames_seen >= sum(expected.values()), timeout=30)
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
    assert lost == {"SteerReport1": 0, "VehicleVelocity": 0}
    assert check.out_of_order == {"SteerReport1": 0, "VehicleVelocity": 0}
    assert health.rejected == {} and health.bus_errors == 0
    assert health.accepted == sum(expected.values())
    assert kernel_rate >= MIN_RATE_SHARE * FULLLOAD_RATE, f"{kernel_rate:.0f} frames/s"
