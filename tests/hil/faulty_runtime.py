"""The real runtime with two faults it can be switched into (run by test_faults.py).

    python tests/hil/faulty_runtime.py BUS CAMERA CHECKPOINT RUN_DIR EVENTS.jsonl SECONDS

The same stages as ``invehicle run --engage auto --realtime`` (built by ``open_runtime``),
with two of them wrapped for fault injection:

* the bus: while receive errors are on (SIGUSR2 toggles), ``recv`` raises
  ``CanOperationError`` as python-can does when an interface goes down;
* the model: while NaN is on (SIGUSR1 toggles), every ready prediction's angle is NaN, the
  rest of the prediction unchanged.

Every toggle and the first faulty output after it (Unix-epoch seconds) are appended to
EVENTS.jsonl. SIGINT/SIGTERM stop the runtime cleanly; it also stops after SECONDS.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time

import can

from invehicle.bus.spec import open_bus
from invehicle.model.streaming import Prediction
from invehicle.runtime import RuntimeConfig, load_predictor, open_runtime


class Events:
    def __init__(self, path: str) -> None:
        self._fh = open(path, "a")  # noqa: SIM115 - closed at exit
        self._lock = threading.Lock()
        self.on = {"nan": False, "recv_error": False}
        self._first_pending: set[str] = set()

    def toggle(self, name: str) -> None:
        self.on[name] = not self.on[name]
        if self.on[name]:
            self._first_pending.add(name)
        self.write({"event": "toggle", "fault": name, "on": self.on[name]})

    def faulty(self, name: str) -> None:
        """The fault just produced a faulty output; log the first one of each episode."""
        if name in self._first_pending:
            self._first_pending.discard(name)
            self.write({"event": "first", "fault": name})

    def write(self, record: dict) -> None:
        with self._lock:
            self._fh.write(json.dumps({"t": time.time(), **record}) + "\n")
            self._fh.flush()

    def close(self) -> None:
        self._fh.close()


class FaultyBus(can.BusABC):
    """A real bus whose receive fails while ``events.on["recv_error"]``."""

    def __init__(self, inner: can.BusABC, events: Events) -> None:
        self.inner, self.events = inner, events
        super().__init__(channel=inner.channel_info)
        self.channel_info = f"faulty({inner.channel_info})"

    def _recv_internal(self, timeout):
        if self.events.on["recv_error"]:
            self.events.faulty("recv_error")
            time.sleep(0.002)
            raise can.CanOperationError("injected receive failure (interface down)")
        return self.inner.recv(timeout), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()


class NaNModel:
    """A real predictor whose angle turns NaN while ``events.on["nan"]``."""

    def __init__(self, inner, events: Events) -> None:
        self.inner, self.events = inner, events
        self.receptive_frames = inner.receptive_frames
        self.feedback_mode = inner.feedback_mode
        self.input_size = inner.input_size

    def reset(self) -> None:
        self.inner.reset()

    def step(self, image_bgr, prev_state=None) -> Prediction:
        p = self.inner.step(image_bgr, prev_state)
        if not (self.events.on["nan"] and p.ready):
            return p
        self.events.faulty("nan")
        return Prediction(math.nan, p.speed_mps, p.torque, True)


def main(argv: list[str]) -> int:
    bus_spec, camera, checkpoint, run_dir, events_path, seconds = argv[:6]
    events = Events(events_path)
    cfg = RuntimeConfig(bus=bus_spec, camera=camera, checkpoint=checkpoint, engage="auto",
                        out=run_dir, realtime=True, command=tuple(sys.argv))
    bus = FaultyBus(open_bus(bus_spec), events)
    runtime = open_runtime(cfg, bus=bus, predictor=NaNModel(load_predictor(checkpoint), events))
    signal.signal(signal.SIGUSR1, lambda *_: events.toggle("nan"))
    signal.signal(signal.SIGUSR2, lambda *_: events.toggle("recv_error"))
    signal.signal(signal.SIGINT, lambda *_: runtime.request_stop())
    signal.signal(signal.SIGTERM, lambda *_: runtime.request_stop())
    try:
        runtime.start()
        print("READY", flush=True)
        runtime.wait(float(seconds))
    finally:
        summary = runtime.stop()
        bus.shutdown()
        events.close()
    print(json.dumps({k: summary.get(k) for k in ("latency_p99_ms", "faults", "transitions")}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
