"""Basic SocketCAN facts the rest of the vcan group relies on, against a real vcan0."""

from __future__ import annotations

import subprocess
import time

import pytest

from invehicle.bus.codec import FrameEncoder
from invehicle.bus.spec import open_bus
from invehicle.bus.validate import DecodedFrame, FrameValidator
from invehicle.vehicle.profile import load_profile

pytestmark = pytest.mark.vcan


def _report(angle: float) -> dict:
    flags = ("LIMITING_VALUE", "LIMITING_RATE", "EXTERNAL_CONTROL", "OVERRIDE_ACTIVE",
             "OVERRIDE_OTHER", "OVERRIDE_LATCHED", "READY", "ENABLED", "FAULT", "TIMEOUT",
             "BAD_CRC", "BAD_RC")
    return {"ANGLE": angle, "TORQUE": 0.25, "CMD_TYPE": 2, "CMD_ANGLE": 0.0,
            **{flag: 0 for flag in flags}}


def test_frames_encoded_by_us_cross_vcan0_and_validate(vcan_iface):
    profile = load_profile("dbw")
    encoder = FrameEncoder(profile.codec())
    validator = FrameValidator(profile.codec(), channels=None)
    with open_bus(f"socketcan:{vcan_iface}") as rx, open_bus(f"socketcan:{vcan_iface}") as tx:
        sent = []
        for i in range(50):
            msg = encoder.frame("SteerReport1", _report(angle=i * 0.5))
            tx.send(msg)
            sent.append(bytes(msg.data))
        got = []
        deadline = time.monotonic() + 20
        while len(got) < len(sent) and time.monotonic() < deadline:
            msg = rx.recv(timeout=1.0)
            if msg is not None:
                got.append(msg)
    assert [bytes(m.data) for m in got] == sent
    verdicts = [validator.check(m) for m in got]
    assert all(isinstance(v, DecodedFrame) for v in verdicts), validator.health.as_dict()
    assert got[0].channel == vcan_iface


def test_candump_sees_what_python_can_sends(vcan_iface, tmp_path):
    out = tmp_path / "dump.log"
    with open(out, "w") as fh:
        dump = subprocess.Popen(["candump", "-L", vcan_iface], stdout=fh)
        try:
            time.sleep(1.0)
            with open_bus(f"socketcan:{vcan_iface}") as tx:
                encoder = FrameEncoder(load_profile("dbw").codec())
                for i in range(10):
                    tx.send(encoder.frame("VehicleVelocity", {"VEH_VEL_BRK": 10.0 + i,
                                                              "VEH_VEL_PRPL": 10.0, "DIR_SRC": 0}))
            time.sleep(1.0)
        finally:
            dump.terminate()
            dump.wait(timeout=10)
    lines = out.read_text().splitlines()
    assert len(lines) == 10
    assert all(f" {vcan_iface} 107#" in line for line in lines)
