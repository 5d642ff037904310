"""The two processes of the full-load test (run as a script; not collected by pytest).

``send``: the dbw profile's vehicle-state messages at their real rates (SteerReport1 100 Hz,
VehicleVelocity 50 Hz, CRC and rolling counter from FrameEncoder) plus filler frames to a total
of RATE frames/s, paced in 1 ms batches at absolute deadlines; each message carries a sequence
number (SteerReport1 in ANGLE, VehicleVelocity in VEH_VEL_BRK, filler in bytes 0-3). Last, an
end marker (ID 0x7FF) carrying how many of each were sent.

``receive``: the real VehicleReader on the bus under a can.Notifier, plus a listener that
checks the filler sequence; prints READY once listening, then one JSON line with what arrived,
what was lost or out of order, and its CPU use.
"""

from __future__ import annotations

import argparse
import json
import resource
import struct
import sys
import threading
import time

import can

from invehicle.bus.codec import FrameEncoder
from invehicle.bus.spec import open_bus
from invehicle.bus.validate import DecodedFrame
from invehicle.vehicle.live import VehicleReader
from invehicle.vehicle.profile import load_profile

END_ID = 0x7FF
FILLER_IDS = range(0x300, 0x380)  # not in dbc/dbw.dbc: the reader counts them as unknown_id
ANGLE_OFFSET = 8191  # SteerReport1 ANGLE raw = seq - 8191 (raw -8192 is the invalid marker)


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _report_signals(seq: int) -> dict:
    return {"ANGLE": (seq - ANGLE_OFFSET) / 10, "LIMITING_VALUE": 0, "LIMITING_RATE": 0,
            "CMD_TYPE": 2, "CMD_ANGLE": 0, "TORQUE": 0, "EXTERNAL_CONTROL": 0,
            "OVERRIDE_ACTIVE": 0, "OVERRIDE_OTHER": 0, "OVERRIDE_LATCHED": 0, "READY": 1,
            "ENABLED": 0, "FAULT": 0, "TIMEOUT": 0, "BAD_CRC": 0, "BAD_RC": 0}


def send(spec: str, seconds: float, rate: float) -> dict:
    profile = load_profile("dbw")
    encoder = FrameEncoder(profile.codec())
    bus = open_bus(spec)
    counts = {"report": 0, "velocity": 0, "filler": 0}
    batches = int(seconds * 1000)
    max_behind = 0.0
    cpu0, t0 = _cpu_s(), time.perf_counter()
    try:
        for b in range(batches):
            deadline = t0 + b / 1000.0  # absolute: a late batch never delays the next ones
            wait = deadline - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            else:
                max_behind = max(max_behind, -wait)
            for msg in _batch(b, rate, encoder, counts):
                bus.send(msg)
        wall = time.perf_counter() - t0
        bus.send(can.Message(arbitration_id=END_ID, is_extended_id=False,
                             data=struct.pack("<HHI", counts["report"], counts["velocity"],
                                              counts["filler"])))
    finally:
        bus.shutdown()
    total = sum(counts.values())
    return {**counts, "total": total, "wall_s": wall, "rate_fps": total / wall,
            "cpu_s": _cpu_s() - cpu0, "max_behind_s": max_behind}


def _batch(b: int, rate: float, encoder: FrameEncoder, counts: dict) -> list[can.Message]:
    """The frames due in millisecond ``b``: floor(rate * t) frames by time t, in total."""
    n = int(rate * (b + 1) / 1000) - int(rate * b / 1000)
    out = []
    if b % 10 == 0:
        out.append(encoder.frame("SteerReport1", _report_signals(counts["report"])))
        counts["report"] += 1
    if b % 20 == 5:
        out.append(encoder.frame("VehicleVelocity", {"VEH_VEL_BRK": counts["velocity"] / 100,
                                                     "VEH_VEL_PRPL": 0, "DIR_SRC": 0}))
        counts["velocity"] += 1
    while len(out) < n:
        seq = counts["filler"]
        out.append(can.Message(arbitration_id=FILLER_IDS[seq % len(FILLER_IDS)],
                               is_extended_id=False, data=struct.pack("<II", seq, 0xA5A5A5A5)))
        counts["filler"] += 1
    return out


class _Checker(can.Listener):
    """Sequence checks on the reader's verdicts and on the filler frames."""

    def __init__(self) -> None:
        self.last = {"report": -1, "velocity": -1, "filler": -1}
        self.seen = {"report": 0, "velocity": 0, "filler": 0}
        self.out_of_order = {"report": 0, "velocity": 0, "filler": 0}
        self.sent: tuple[int, int, int] | None = None
        self.done = threading.Event()
        self.frames = 0

    def _seq(self, kind: str, seq: int) -> None:
        self.seen[kind] += 1
        if seq <= self.last[kind]:
            self.out_of_order[kind] += 1
        self.last[kind] = seq

    def on_verdict(self, verdict) -> None:
        if not isinstance(verdict, DecodedFrame):
            return
        if verdict.message == "SteerReport1":
            self._seq("report", round(verdict.signals["ANGLE"] * 10) + ANGLE_OFFSET)
        elif verdict.message == "VehicleVelocity":
            self._seq("velocity", round(verdict.signals["VEH_VEL_BRK"] * 100))

    def on_message_received(self, msg: can.Message) -> None:
        self.frames += 1
        if msg.arbitration_id in FILLER_IDS:
            self._seq("filler", struct.unpack_from("<I", msg.data)[0])
        elif msg.arbitration_id == END_ID:
            self.sent = struct.unpack("<HHI", bytes(msg.data))
            self.done.set()


def receive(spec: str, timeout: float) -> dict:
    reader = VehicleReader(load_profile("dbw"))
    checker = _Checker()
    reader.subscribe(checker.on_verdict)
    updates = {"n": 0}
    reader.subscribe_fields(lambda _u: updates.__setitem__("n", updates["n"] + 1))
    notifier = reader.start(open_bus(spec), own=True)
    notifier.add_listener(checker)
    print("READY", flush=True)
    cpu0, t0 = _cpu_s(), time.perf_counter()
    finished = checker.done.wait(timeout)
    cpu, wall = _cpu_s() - cpu0, time.perf_counter() - t0
    reader.stop()
    health = reader.health()
    sent = dict(zip(("report", "velocity", "filler"), checker.sent or (0, 0, 0), strict=True))
    return {"finished": finished, "sent": sent, "seen": checker.seen,
            "lost": {k: sent[k] - checker.seen[k] for k in sent},
            "out_of_order": checker.out_of_order, "field_updates": updates["n"],
            "accepted": health.accepted, "rejected": health.rejected,
            "bus_errors": health.bus_errors, "frames": checker.frames, "cpu_s": cpu,
            "wall_s": wall, "cpu_us_per_frame": 1e6 * cpu / max(checker.frames, 1)}


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("role", choices=("send", "receive"))
    parser.add_argument("--bus", required=True)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--rate", type=float, default=7407.0)
    parser.add_argument("--timeout", type=float, default=120.0)
    args = parser.parse_args()
    if args.role == "send":
        result = send(args.bus, args.seconds, args.rate)
    else:
        result = receive(args.bus, args.timeout)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
