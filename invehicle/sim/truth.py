"""Ground truth over ZeroMQ, for the reference controller only (never for a model).

The plant publishes one small JSON message per tick (100 Hz) on a PUB socket: its pose, speed,
arc length, lateral offset, steering angle, whether the kit is engaged, and the seed, drive
duration and road digest so a subscriber can rebuild the same road from the seed and check
that it did. The subscriber keeps only the newest message (conflate).
"""

from __future__ import annotations

import json
import time

from ..camera.stream import StreamSpec, bind_local, parse_stream_spec
from ..errors import ConfigError

__all__ = ["TruthPublisher", "TruthSubscriber", "FIELDS"]

FIELDS = ("t", "x", "y", "yaw", "speed", "s", "offset", "wheel_deg", "seed", "duration_s")


class TruthPublisher:
    def __init__(self, spec: str | StreamSpec) -> None:
        import zmq

        self.spec = spec if isinstance(spec, StreamSpec) else parse_stream_spec(spec)
        self._socket = zmq.Context.instance().socket(zmq.PUB)
        self._socket.setsockopt(zmq.SNDHWM, 4)
        self._socket.setsockopt(zmq.LINGER, 0)
        try:
            bind_local(self._socket, self.spec, "truth stream")
        except ConfigError:
            self._socket.close()
            raise

    def publish(self, record: dict) -> None:
        import zmq

        try:
            self._socket.send(json.dumps(record, separators=(",", ":")).encode(), zmq.NOBLOCK)
        except zmq.Again:
            pass  # nobody keeping up: ground truth is only ever wanted fresh

    def close(self) -> None:
        self._socket.close(0)


class TruthSubscriber:
    """Newest ground-truth record, or None; malformed messages are counted and skipped."""

    def __init__(self, spec: str | StreamSpec) -> None:
        import zmq

        self.spec = spec if isinstance(spec, StreamSpec) else parse_stream_spec(spec)
        self._socket = zmq.Context.instance().socket(zmq.SUB)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.CONFLATE, 1)
        self._socket.setsockopt(zmq.SUBSCRIBE, b"")
        try:
            self._socket.connect(self.spec.endpoint)
        except zmq.ZMQError as exc:
            self._socket.close()
            raise ConfigError(f"truth stream {self.spec}: cannot connect: {exc}") from exc
        self._poller = zmq.Poller()
        self._poller.register(self._socket, zmq.POLLIN)
        self.malformed = 0
        self.last_arrival = 0.0

    def read(self, timeout: float = 0.0) -> dict | None:
        if not self._poller.poll(int(timeout * 1000)):
            return None
        try:
            record = json.loads(self._socket.recv())
        except ValueError:
            self.malformed += 1
            return None
        if not isinstance(record, dict) or not all(
                isinstance(record.get(k), (int, float)) and not isinstance(record.get(k), bool)
                for k in FIELDS):
            self.malformed += 1
            return None
        self.last_arrival = time.monotonic()
        return record

    def close(self) -> None:
        self._socket.close(0)
