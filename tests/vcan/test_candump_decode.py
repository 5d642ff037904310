"""A user's own capture: ``candump vcan0`` in its log and console formats, then ``invehicle
decode`` of the file with ``--vehicle dbw`` and no other flag (issue 13).

canplayer plays N dbw frames (SteerReport1 with its CRC and counter) onto the real vcan0 while
``candump -L``, ``candump -ta`` and ``candump -ta -x`` capture them. A capture names its
channel ``vcan0`` and the dbw profile calls its bus ``can0``: the decode reads the capture's one
channel as the vehicle bus, says so in one note, and gives every angle that was sent, with exit
status 0 (it used to give 0 frames and exit 0).
"""

from __future__ import annotations

import json
import math

import pytest

from invehicle.bus.codec import FrameEncoder
from invehicle.vehicle.profile import load_profile

from .helpers import invehicle, one_cpu, patience_s, run, start_listening

pytestmark = pytest.mark.vcan

N = 60


def _log(path) -> list[float]:
    """N SteerReport1 frames as a candump -L file on can0 (canplayer maps it to vcan0)."""
    encoder = FrameEncoder(load_profile("dbw").codec())
    angles = [round(k * 0.7 - 20.0, 1) for k in range(N)]
    with open(path, "w") as fh:
        for k, angle in enumerate(angles):
            msg = encoder.frame("SteerReport1", {
                "ANGLE": angle, "LIMITING_VALUE": 0, "LIMITING_RATE": 0, "CMD_TYPE": 2,
                "CMD_ANGLE": 0.0, "TORQUE": 0.5, "EXTERNAL_CONTROL": 1, "OVERRIDE_ACTIVE": 0,
                "OVERRIDE_OTHER": 0, "OVERRIDE_LATCHED": 0, "READY": 1, "ENABLED": 1,
                "FAULT": 0, "TIMEOUT": 0, "BAD_CRC": 0, "BAD_RC": 0},
                timestamp=1797000000.0 + k * 0.01)
            fh.write(f"({msg.timestamp:.6f}) can0 {msg.arbitration_id:03X}#"
                     f"{bytes(msg.data).hex().upper()}\n")
    return angles


def test_candump_captures_of_vcan0_decode_with_the_dbw_profile(vcan_iface, tmp_path):
    sent = tmp_path / "sent.log"
    angles = _log(sent)
    captures = start_listening([
        ("capture_L.log", ["candump", "-L", "-n", str(N), vcan_iface]),
        ("capture_ta.txt", ["candump", "-ta", "-n", str(N), vcan_iface]),
        ("capture_ta_x.txt", ["candump", "-ta", "-x", "-n", str(N), vcan_iface]),
    ], vcan_iface, tmp_path)
    run(one_cpu(["canplayer", "-I", str(sent), f"{vcan_iface}=can0"]), timeout=patience_s(120))
    for proc in captures:
        assert proc.wait(timeout=patience_s(120)) == 0, proc.err()
    for proc in captures:
        decoded = run(invehicle("decode", str(proc.stdout), "--vehicle", "dbw"),
                      timeout=patience_s(300))
        got = [round(math.degrees(json.loads(line)["value"]), 1)
               for line in decoded.stdout.splitlines() if json.loads(line)["field"] == "angle"]
        assert got == angles, (proc.name, decoded.stderr)
        assert f"its one channel '{vcan_iface}' is read as the vehicle bus" in decoded.stderr
        assert f"accepted {N} frames" in decoded.stderr and "lost" not in decoded.stderr
