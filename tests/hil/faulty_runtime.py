"""The real runtime with two faults it can be switched into (run by test_faults.py).

    python tests/hil/faulty_runtime.py BUS CAMERA CHECKPOINT RUN_DIR EVENTS.jsonl SECONDS

The same stages as ``invehicle run --engage auto --realtime`` (built by ``open_runtime``),
with some of them wrapped for fault injection:

* the bus: while receive errors are on (SIGUSR2 toggles), ``recv`` raises
  ``CanOperationError`` as python-can does when an interface goes down;
* the model: while NaN is on (SIGUSR1 toggles), every ready prediction's angle is NaN, the
  rest of the prediction unchanged;
* the camera: while ``future_frames`` is on (SIGRTMIN toggles) every frame is stamped an hour
  ahead; ``future_one`` (SIGRTMIN+1) stamps only the next frame so;
* the commander's encoder: while ``encode_error`` is on (SIGRTMIN+2) every ENABLE=1 frame
  fails to encode, as a cantools range error would;
* the bus again: while ``speed_x4`` is on (SIGRTMIN+3) every received VehicleVelocity reports
  four times the speed, re-encoded with a valid CRC (the speed cap drops under the command).

Every toggle and the first faulty output after it (Unix-epoch seconds) are appended to
EVENTS.jsonl. SIGINT/SIGTERM stop the runtime cleanly; it also stops after SECONDS.
"""

from __future__ import annotations

import dataclasses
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
from invehicle.vehicle.profile import load_profile


class Events:
    def __init__(self, path: str) -> None:
        self._fh = open(path, "a")  # noqa: SIM115 - closed at exit
        self._lock = threading.Lock()
        self.on = {"nan": False, "recv_error": False, "future_frames": False,
                   "future_one": False, "encode_error": False, "speed_x4": False}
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
        msg = self.inner.recv(timeout)
        if msg is not None and self.events.on["speed_x4"] and msg.arbitration_id == VELOCITY_ID:
            msg = _faster(msg)
            self.events.faulty("speed_x4")
        return msg, False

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


PROFILE = load_profile("dbw")
CODEC = PROFILE.codec()
VELOCITY_ID = CODEC.spec("VehicleVelocity").message.frame_id


def _faster(msg: can.Message) -> can.Message:
    """The same VehicleVelocity frame (same counter, valid CRC) at four times the speed."""
    spec = CODEC.spec("VehicleVelocity")
    signals = spec.message.decode(bytes(msg.data), decode_choices=False)
    signals["VEH_VEL_BRK"] = min(4 * signals["VEH_VEL_BRK"], 320.0)
    data = CODEC.encode("VehicleVelocity", signals, counter=int(signals["RC"]))
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, data=data, channel=msg.channel)


class FutureCamera:
    """The real camera source; frames stamped an hour ahead while a fault says so."""

    HOUR_NS = 3600 * 10**9

    def __init__(self, inner, events: Events) -> None:
        self.inner, self.events = inner, events

    def read(self, timeout=None):
        frame = self.inner.read(timeout)
        if frame is None:
            return None
        if self.events.on["future_one"]:
            self.events.on["future_one"] = False
            self.events.faulty("future_one")
            return dataclasses.replace(frame, capture_ns=frame.capture_ns + self.HOUR_NS)
        if self.events.on["future_frames"]:
            self.events.faulty("future_frames")
            return dataclasses.replace(frame, capture_ns=frame.capture_ns + self.HOUR_NS)
        return frame

    def __getattr__(self, name):
        return getattr(self.inner, name)


def failing_encoder(encoder, enable_signal: str, events: Events):
    """``encoder.frame`` that raises for ENABLE=1 frames while ``encode_error`` is on."""
    original = encoder.frame

    def frame(name, signals, timestamp=0.0):
        if events.on["encode_error"] and signals.get(enable_signal) == 1:
            events.faulty("encode_error")
            raise ValueError("injected: CMD_ANGLE out of range")
        return original(name, signals, timestamp)

    return frame


def main(argv: list[str]) -> int:
    bus_spec, camera, checkpoint, run_dir, events_path, seconds = argv[:6]
    events = Events(events_path)
    cfg = RuntimeConfig(bus=bus_spec, camera=camera, checkpoint=checkpoint, engage="auto",
                        out=run_dir, realtime=True, command=tuple(sys.argv))
    bus = FaultyBus(open_bus(bus_spec), events)
    runtime = open_runtime(cfg, bus=bus, predictor=NaNModel(load_predictor(checkpoint), events))
    runtime.camera = FutureCamera(runtime.camera, events)
    commander = runtime.commander
    commander.encoder.frame = failing_encoder(commander.encoder, commander.spec.enable_signal,
                                              events)
    signal.signal(signal.SIGUSR1, lambda *_: events.toggle("nan"))
    signal.signal(signal.SIGUSR2, lambda *_: events.toggle("recv_error"))
    for k, name in enumerate(("future_frames", "future_one", "encode_error", "speed_x4")):
        signal.signal(signal.SIGRTMIN + k, lambda *_, name=name: events.toggle(name))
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
