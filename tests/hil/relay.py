"""The camera cable, as a process that can be unplugged (run by test_faults.py).

    python tests/hil/relay.py IN_ENDPOINT OUT_ENDPOINT EVENTS.jsonl

Forwards every camera-stream message from the plant (a SUB on IN, newest only) to the runtime
(a PUB bound on OUT) unchanged. SIGUSR1 toggles a pause: while paused nothing is forwarded,
as if the camera stopped; each toggle is logged to EVENTS.jsonl with its time and the
capture time of the last frame forwarded. SIGTERM ends it.
"""

from __future__ import annotations

import json
import signal
import sys
import time

import zmq

from invehicle.camera.stream import HEADER
from invehicle.realtime import request_realtime


def main(argv: list[str]) -> int:
    src, dst, events_path = argv[:3]
    request_realtime()  # part of the plant's camera: the same priority as the plant
    ctx = zmq.Context.instance()
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.CONFLATE, 1)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.setsockopt(zmq.LINGER, 0)
    sub.connect(src)
    pub = ctx.socket(zmq.PUB)
    pub.setsockopt(zmq.SNDHWM, 2)
    pub.setsockopt(zmq.LINGER, 0)
    pub.bind(dst)
    state = {"paused": False, "stop": False, "last_capture_ns": None, "forwarded": 0}
    events = open(events_path, "a")  # noqa: SIM115 - closed at exit

    def toggle(*_):
        state["paused"] = not state["paused"]
        events.write(json.dumps({"t": time.time(), "paused": state["paused"],
                                 "last_capture_ns": state["last_capture_ns"]}) + "\n")
        events.flush()

    signal.signal(signal.SIGUSR1, toggle)
    signal.signal(signal.SIGTERM, lambda *_: state.update(stop=True))
    print("READY", flush=True)
    poller = zmq.Poller()
    poller.register(sub, zmq.POLLIN)
    while not state["stop"]:
        try:
            ready = poller.poll(50)
        except zmq.ZMQError:  # EINTR from a signal
            continue
        if not ready:
            continue
        data = sub.recv()
        if state["paused"]:
            continue
        pub.send(data, zmq.NOBLOCK)
        state["forwarded"] += 1
        if len(data) >= HEADER.size:
            state["last_capture_ns"] = HEADER.unpack_from(data)[6]
    events.close()
    sub.close(0)
    pub.close(0)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
