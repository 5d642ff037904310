"""A faulty controller, run as its own process by test_loop.py.

Steers like the reference controller (pure pursuit from the plant's ground truth) but, by
phase, sends SteerCmd frames with a broken CRC, nothing, or the same frame again and again
(a stuck rolling counter); meanwhile it records which SteerReport1 flags the plant reports.

    python tests/sim/injector.py BUS TRUTH SEED SECONDS OUT.json [--realtime]
"""

from __future__ import annotations

import json
import sys
import time

import can

from invehicle.bus.codec import FrameEncoder
from invehicle.bus.spec import open_bus
from invehicle.realtime import request_realtime
from invehicle.sim.controller import Controller, ControllerConfig
from invehicle.sim.truth import TruthSubscriber
from invehicle.vehicle.profile import load_profile

PHASES = ((0.0, "valid"), (4.0, "bad_crc"), (6.0, "quiet"), (11.0, "valid"),
          (15.0, "stuck_rc"), (17.0, "quiet"))
FLAGS = ("BAD_CRC", "BAD_RC", "TIMEOUT", "ENABLED", "OVERRIDE_ACTIVE")


def main(argv: list[str]) -> int:
    bus_spec, truth_spec, seed, seconds, out = argv[:5]
    if "--realtime" in argv:
        request_realtime()
    profile = load_profile("dbw")
    bus = open_bus(bus_spec)
    truth = TruthSubscriber(truth_spec)
    steer = Controller(ControllerConfig(seed=int(seed)), bus, truth)
    enc = FrameEncoder(profile.codec())
    report = profile.db.get_message_by_name("SteerReport1")
    seen = {name: 0 for name in FLAGS} | {"override_torque": 0, "sent": 0,
                                          "sent_by_phase": {p: 0 for _, p in PHASES}}
    record = stuck = None
    try:
        while record is None:  # wait for the plant
            record = truth.read(timeout=0.5)
        steer.prepare(record)
        t0 = time.time()
        while time.time() - t0 < float(seconds):
            phase = [p for at, p in PHASES if time.time() - t0 >= at][-1]
            record = truth.read(timeout=0.0) or record
            signals = {**profile.command.fixed, "ENABLE": 1,
                       "CMD_ANGLE": round(steer.angle(record, 0.0), 1)}
            msg = enc.frame("SteerCmd", signals, time.time())
            if phase == "bad_crc":
                msg.data = bytearray(msg.data[:7]) + bytes([msg.data[7] ^ 0xFF])
            elif phase == "stuck_rc":
                stuck = stuck or msg
                msg = can.Message(arbitration_id=stuck.arbitration_id, data=stuck.data,
                                  is_extended_id=False)
            if phase != "quiet":
                bus.send(msg)
                seen["sent"] += 1
                seen["sent_by_phase"][phase] += 1
            _listen(bus, report, profile.override_torque or 2.0, seen, time.time() + 0.02)
    finally:
        truth.close()
        bus.shutdown()
    with open(out, "w") as fh:
        json.dump(seen, fh)
    return 0


def _listen(bus, report, threshold: float, seen: dict, until: float) -> None:
    while (left := until - time.time()) > 0:
        msg = bus.recv(timeout=left)
        if msg is None or msg.arbitration_id != report.frame_id:
            continue
        sig = report.decode(msg.data, decode_choices=False)
        for name in FLAGS:
            seen[name] += int(sig[name])
        if sig["OVERRIDE_ACTIVE"] and abs(sig["TORQUE"]) > threshold:
            seen["override_torque"] += 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
