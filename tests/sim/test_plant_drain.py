"""A plant stopped while commands wait in its socket still judges them (``Plant.run``'s exit).

A starved plant reads its SteerCmd frames in bursts (the vcan guest's closed loop, where it runs
niced below the runtime); whatever is queued when it stops was on the bus and must be in the
kit's counts and the plant's bus log, or its report says fewer commands arrived than were sent.
"""

from __future__ import annotations

import can

from invehicle.bus.codec import FrameEncoder
from invehicle.bus.logio import LogReader
from invehicle.camera.calib import load_camera_calib
from invehicle.sim.plant import Plant, PlantConfig
from invehicle.vehicle.profile import load_profile


def test_commands_queued_at_stop_are_received_judged_and_logged(tmp_path) -> None:
    profile = load_profile("dbw")
    plant_bus = can.Bus(interface="virtual", channel="plant-drain")
    runtime_bus = can.Bus(interface="virtual", channel="plant-drain")
    try:
        log = tmp_path / "plant.can.log"
        plant = Plant(PlantConfig(seed=1, duration_s=5.0, calib=load_camera_calib(),
                                  bus_log=log), plant_bus)
        encoder = FrameEncoder(profile.codec(), channel="can0")
        command = {**profile.command.fixed, "CMD_ANGLE": 12.5, "ENABLE": 0}
        for k in range(40):
            runtime_bus.send(encoder.frame("SteerCmd", command, 1000.0 + 0.02 * k))
        plant.stop()  # asked to stop before its first tick: only the exit reads the socket
        report = plant.run()
    finally:
        plant_bus.shutdown()
        runtime_bus.shutdown()
    assert report["plant"]["rx_frames"] == 40 and report["kit"]["valid"] == 40, report["kit"]
    logged = [m for m in LogReader(log) if m.arbitration_id == 0x210]
    assert len(logged) == 40 and all(m.is_rx for m in logged)
