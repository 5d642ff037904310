"""Which frames each transmitting path may send: replay never sends the steering command
unless told to; the plant and the reference controller send only their own messages.

The replay test runs ``invehicle replay`` as a process onto a host-local udp_multicast bus
and listens with a real bus in this process, as a kit would.
"""

from __future__ import annotations

import subprocess
import sys
import time

import can
import pytest

from invehicle.bus.codec import FrameEncoder
from invehicle.bus.logio import log_writer
from invehicle.bus.replay import LogPlayer
from invehicle.bus.spec import open_bus, private_udp_spec
from invehicle.vehicle.profile import load_profile

DBW = load_profile("dbw")
CMD_KEY = DBW.frame_key("SteerCmd")
REPORT = {"ANGLE": 1.0, "LIMITING_VALUE": 0, "LIMITING_RATE": 0, "CMD_TYPE": 2,
          "CMD_ANGLE": 0, "TORQUE": 0, "EXTERNAL_CONTROL": 0, "OVERRIDE_ACTIVE": 0,
          "OVERRIDE_OTHER": 0, "OVERRIDE_LATCHED": 0, "READY": 1, "ENABLED": 0, "FAULT": 0,
          "TIMEOUT": 0, "BAD_CRC": 0, "BAD_RC": 0}


def _log_with_commands(path, n: int = 20) -> None:
    """A candump log like a run folder's bus.log: SteerReport1 and ENABLE=1 SteerCmd frames
    (300 deg, valid CRC and counter)."""
    encoder = FrameEncoder(DBW.codec(), channel="can0")
    writer = log_writer(path)
    t0 = 1_700_000_000.0
    for k in range(n):
        writer.on_message_received(encoder.frame("SteerReport1", REPORT, t0 + 0.02 * k))
        command = {**DBW.command.fixed, "CMD_ANGLE": 300.0, "ENABLE": 1}
        writer.on_message_received(encoder.frame("SteerCmd", command, t0 + 0.02 * k + 0.01))
    writer.stop()


def _replay(log, *extra: str) -> tuple[list[can.Message], str]:
    spec = private_udp_spec()
    received = []
    with open_bus(spec) as rx:
        proc = subprocess.run([sys.executable, "-m", "invehicle.cli", "replay", str(log),
                               "--bus", spec, "--speed", "5", "-q", *extra],
                              capture_output=True, text=True, timeout=120)
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            msg = rx.recv(timeout=0.1)
            if msg is not None:
                received.append(msg)
                deadline = time.monotonic() + 0.5
    assert proc.returncode == 0, proc.stderr
    return received, proc.stderr


@pytest.mark.hil
def test_replay_sends_no_steering_command_without_allow_commands(tmp_path):
    log = tmp_path / "bus.log"
    _log_with_commands(log)
    received, stderr = _replay(log)
    ids = [m.arbitration_id for m in received]
    assert ids.count(DBW.frame_key("SteerReport1")[0]) == 20  # everything else goes out
    assert CMD_KEY[0] not in ids
    assert "20 steering commands not sent" in stderr


@pytest.mark.hil
def test_replay_with_allow_commands_sends_them(tmp_path):
    log = tmp_path / "bus.log"
    _log_with_commands(log)
    received, stderr = _replay(log, "--allow-commands")
    assert [m.arbitration_id for m in received].count(CMD_KEY[0]) == 20
    assert "0 steering commands not sent" in stderr


class ListBus(can.BusABC):
    def __init__(self) -> None:
        super().__init__(channel="list")
        self.sent: list[can.Message] = []

    def send(self, msg, timeout=None) -> None:
        self.sent.append(msg)

    def _recv_internal(self, timeout):
        return None, False


def test_the_log_player_counts_refused_frames_and_sends_the_rest():
    frames = [can.Message(timestamp=k * 0.001, arbitration_id=0x210 if k % 2 else 0x100,
                          data=bytes(8), is_extended_id=False) for k in range(10)]
    frames.append(can.Message(timestamp=0.02, arbitration_id=0x210, data=bytes(8),
                              is_extended_id=True))  # another ID space: not the command
    bus = ListBus()
    stats = LogPlayer(lambda: list(frames), bus=bus, refuse=[CMD_KEY], speed=1000).run()
    assert stats.refused == 5 and stats.sent == 6
    assert [m.arbitration_id for m in bus.sent].count(0x210) == 1
    assert stats.as_dict()["refused"] == 5
    bus.shutdown()


def test_the_plant_and_the_controller_may_send_only_their_own_messages():
    from invehicle.camera.calib import load_camera_calib
    from invehicle.sim.controller import Controller, ControllerConfig
    from invehicle.sim.plant import Plant, PlantConfig

    bus = ListBus()
    plant = Plant(PlantConfig(seed=1, duration_s=10.0, calib=load_camera_calib()), bus)
    assert plant.bus.allowed == {DBW.frame_key("SteerReport1"),
                                 DBW.frame_key("VehicleVelocity")}
    with pytest.raises(can.CanOperationError, match="invehicle sim run may not transmit 0x210"):
        plant.bus.send(can.Message(arbitration_id=0x210, data=bytes(8), is_extended_id=False))
    controller = Controller(ControllerConfig(seed=1), bus, None)
    assert controller.bus.allowed == {CMD_KEY}
    assert bus.sent == []
    bus.shutdown()
