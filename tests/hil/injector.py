"""Bus faults from outside, as their own process (run by test_faults.py; not collected).

    python tests/hil/injector.py BUS MODE SECONDS OUT.json [--on-sigusr1]

* ``bad_crc``: after every genuine SteerReport1 (the plant's, recognised by its valid CRC and
  new payload), six copies with the payload changed and the CRC left as it was;
* ``replay_rc``: after every genuine SteerReport1, the same frame six more times: a valid CRC
  but a repeated rolling counter (a replay);
* ``four_bad``: after every genuine SteerReport1, four CRC-corrupted copies: four bad, one
  good, repeated, which never makes the five consecutive failures of the run limit;
* ``flood``: frames of IDs 0x300-0x37F (not in dbc/dbw.dbc) at 7,407 - 150 frames/s in 1 ms
  batches at absolute deadlines, so that with the plant's 150 frames/s the bus carries
  7,407 frames/s, 100% of a 1 Mbit/s bus.

Prints READY once the bus is open; with ``--on-sigusr1`` it then waits for SIGUSR1 before it
starts (so the test picks the moment, however long a loaded machine took to start python);
writes what it did (counts, first/last injection times, Unix-epoch seconds) to OUT.json.
"""

from __future__ import annotations

import json
import signal
import sys
import time

import can

from invehicle.bus.codec import checksum_of
from invehicle.bus.spec import open_bus
from invehicle.realtime import request_realtime
from invehicle.vehicle.profile import load_profile

BURST = 6  # > the 5 consecutive failures that fault the safety layer
FULL_LOAD = 7407
PLANT_RATE = 150  # SteerReport1 100 Hz + VehicleVelocity 50 Hz
FLOOD_IDS = range(0x300, 0x380)


def main(argv: list[str]) -> int:
    bus_spec, mode, seconds, out = argv[0], argv[1], float(argv[2]), argv[3]
    go = "--on-sigusr1" in argv[4:]
    if go:  # blocked before READY: a signal sent at once is kept for sigwait, not fatal
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGUSR1})
    request_realtime()
    bus = open_bus(bus_spec)
    print("READY", flush=True)
    try:
        if go:
            signal.sigwait({signal.SIGUSR1})
        stats = flood(bus, seconds) if mode == "flood" else burst(bus, mode, seconds)
    finally:
        bus.shutdown()
    with open(out, "w") as fh:
        json.dump({"mode": mode, **stats}, fh)
    return 0


def burst(bus: can.BusABC, mode: str, seconds: float) -> dict:
    spec = load_profile("dbw").codec().spec("SteerReport1")
    last = None
    stats = {"genuine": 0, "injected": 0, "first": None, "last": None}
    end = time.time() + seconds
    while time.time() < end:
        msg = bus.recv(timeout=0.05)
        if msg is None or msg.arbitration_id != spec.message.frame_id:
            continue
        data = bytes(msg.data)
        if data == last or data[spec.checksum_byte] != checksum_of(spec, data):
            continue  # our own copies coming back, or someone else's broken frame
        last = data
        stats["genuine"] += 1
        bad = bytes([data[0] ^ 0x5A]) + data[1:] if mode in ("bad_crc", "four_bad") else data
        copies = 4 if mode == "four_bad" else BURST
        for _ in range(copies):
            bus.send(can.Message(arbitration_id=msg.arbitration_id, data=bad,
                                 is_extended_id=False))
        stats["injected"] += copies
        now = time.time()
        stats["first"] = stats["first"] or now
        stats["last"] = now
    return stats


def flood(bus: can.BusABC, seconds: float) -> dict:
    rate = FULL_LOAD - PLANT_RATE
    t0 = time.perf_counter()
    sent = errors = 0
    behind = 0.0
    first = time.time()
    for b in range(int(seconds * 1000)):
        deadline = t0 + b / 1000.0
        wait = deadline - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        behind = max(behind, -wait)
        for _ in range(rate * (b + 1) // 1000 - rate * b // 1000):
            frame_id = FLOOD_IDS[sent % len(FLOOD_IDS)]
            try:
                bus.send(can.Message(arbitration_id=frame_id, data=sent.to_bytes(8, "little"),
                                     is_extended_id=False))
                sent += 1
            except can.CanError:
                errors += 1
    return {"sent": sent, "errors": errors, "rate": rate, "first": first, "last": time.time(),
            "max_behind_s": behind}


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
