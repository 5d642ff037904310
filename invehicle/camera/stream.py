"""Camera frames over the network: a ZeroMQ publisher and a subscriber (a CameraSource).

Spec strings name the endpoint: ``zmq:tcp://127.0.0.1:5560`` or ``zmq:ipc:///tmp/cam.sock``
(any ZeroMQ endpoint after ``zmq:``). The publisher *binds* (it is the camera: the simulator's
plant, or ``invehicle replay``), subscribers *connect*; either may start first.

A publisher binds to loopback or ``ipc://`` only, unless its spec ends in ``,lan=true``: a
``tcp://*``, ``tcp://0.0.0.0`` or LAN-address endpoint would let any host on the network
read the camera (and, for the truth stream, the car's pose), so it must be asked for.

Wire format, one ZeroMQ message per frame (single-part, so the subscriber can use
``ZMQ_CONFLATE``): a 32-byte little-endian header ``magic "IVCF", version u8 (1), encoding u8
(0 raw BGR, 1 JPEG), width u16, height u16, reserved u16, capture_ns i64, seq u64, payload
length u32`` followed by the payload (HxWx3 BGR bytes, or a JPEG file).

Real-time semantics: a steering model must see the newest frame, never a backlog. The
subscriber therefore keeps only the latest message (``conflate=True``, the default; ZeroMQ
then discards older unread frames) and the publisher's send queue holds at most ``hwm``
frames per subscriber, dropping beyond that instead of blocking the camera. Drops are counted
on the subscriber from gaps in ``seq`` (:attr:`FrameSubscriber.dropped`). Malformed messages
are counted (:attr:`FrameSubscriber.malformed`) and skipped, never raised.
"""

from __future__ import annotations

import ipaddress
import struct
import time
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .frame import Frame

__all__ = ["StreamSpec", "parse_stream_spec", "bind_local", "FramePublisher", "FrameSubscriber",
           "HEADER", "ENCODINGS"]

HEADER = struct.Struct("<4sBBHHHqQI")  # 32 bytes
MAGIC = b"IVCF"
VERSION = 1
ENCODINGS = {"raw": 0, "jpeg": 1}


@dataclass(frozen=True)
class StreamSpec:
    endpoint: str  # a ZeroMQ endpoint, e.g. tcp://127.0.0.1:5560
    lan: bool = False  # a publisher may bind to a non-loopback address

    def __str__(self) -> str:
        return f"zmq:{self.endpoint}" + (",lan=true" if self.lan else "")

    def is_host_local(self) -> bool:
        """True for ipc://, inproc:// and tcp:// on a loopback address or ``lo``."""
        transport, _, address = self.endpoint.partition("://")
        if transport != "tcp":
            return True
        host = address.rpartition(":")[0].strip("[]")
        if host in ("localhost", "lo"):
            return True
        try:
            return ipaddress.ip_address(host).is_loopback
        except ValueError:  # "*", an interface name, a host name
            return False


def parse_stream_spec(spec: str) -> StreamSpec:
    """``zmq:ENDPOINT[,lan=true]`` -> StreamSpec; a ConfigError names what is wrong."""
    scheme, sep, rest = (spec or "").partition(":")
    if scheme != "zmq" or not sep:
        raise ConfigError(f"camera stream {spec!r}: expected zmq:ENDPOINT, e.g. "
                          "zmq:tcp://127.0.0.1:5560 or zmq:ipc:///tmp/cam.sock")
    endpoint, *pairs = rest.split(",")
    lan = False
    for pair in pairs:
        key, _, value = pair.partition("=")
        if key.strip() != "lan" or value.strip().lower() not in ("true", "false", "1", "0"):
            raise ConfigError(f"camera stream {spec!r}: the only option is lan=true")
        lan = value.strip().lower() in ("true", "1")
    transport, sep, address = endpoint.partition("://")
    if transport not in ("tcp", "ipc", "inproc") or not sep or not address:
        raise ConfigError(f"camera stream {spec!r}: endpoint must be tcp://HOST:PORT, "
                          "ipc://PATH or inproc://NAME")
    return StreamSpec(endpoint, lan)


def bind_local(socket, spec: StreamSpec, what: str) -> None:
    """Bind ``socket`` to ``spec``, refusing a non-loopback address unless ``lan=true``."""
    import zmq

    if not spec.is_host_local() and not spec.lan:
        raise ConfigError(f"{what} {spec}: binding there lets other hosts connect; use "
                          f"tcp://127.0.0.1:PORT or ipc://PATH, or add ,lan=true to publish "
                          f"on the network")
    try:
        socket.bind(spec.endpoint)
    except zmq.ZMQError as exc:
        raise ConfigError(f"{what} {spec}: cannot bind: {exc}") from exc


def _context():
    import zmq

    return zmq.Context.instance()


class FramePublisher:
    """Publishes frames on a bound ZeroMQ PUB socket.

    ``encoding`` "jpeg" (default, quality ``quality``) or "raw"; ``hwm``: frames queued per
    subscriber before ZeroMQ drops (2: a slow consumer loses old frames, the camera never
    waits). :meth:`publish` returns the number of payload bytes sent.
    """

    def __init__(self, spec: str | StreamSpec, *, encoding: str = "jpeg", quality: int = 90,
                 hwm: int = 2) -> None:
        import zmq

        self.spec = spec if isinstance(spec, StreamSpec) else parse_stream_spec(spec)
        if encoding not in ENCODINGS:
            raise ConfigError(f"camera stream encoding must be one of {sorted(ENCODINGS)}")
        self.encoding, self.quality = encoding, int(quality)
        self._socket = _context().socket(zmq.PUB)
        self._socket.setsockopt(zmq.SNDHWM, max(1, int(hwm)))
        self._socket.setsockopt(zmq.LINGER, 0)
        try:
            bind_local(self._socket, self.spec, "camera stream")
        except ConfigError:
            self._socket.close()
            raise
        self.sent = 0

    def publish(self, frame: Frame) -> int:
        """Send one frame (non-blocking); returns the payload size in bytes."""
        import zmq

        image = np.ascontiguousarray(frame.image)
        h, w = image.shape[:2]
        if self.encoding == "jpeg":
            import cv2

            ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
            if not ok:
                raise ConfigError("camera stream: JPEG encoding failed")
            payload = buf.tobytes()
        else:
            payload = image.tobytes()
        return self.publish_payload(frame.capture_ns, frame.seq, w, h, payload,
                                    ENCODINGS[self.encoding], zmq.NOBLOCK)

    def publish_payload(self, capture_ns: int, seq: int, width: int, height: int,
                        payload: bytes, encoding: int = ENCODINGS["jpeg"],
                        flags: int | None = None) -> int:
        """Send an already-encoded payload (e.g. a recorded drive's JPEG file as it is)."""
        import zmq

        header = HEADER.pack(MAGIC, VERSION, encoding, width, height, 0, int(capture_ns),
                             int(seq), len(payload))
        try:
            self._socket.send(header + payload, zmq.NOBLOCK if flags is None else flags)
        except zmq.Again:
            return 0  # no room (a PUB socket normally drops silently instead)
        self.sent += 1
        return len(payload)

    def close(self) -> None:
        self._socket.close(0)


class FrameSubscriber:
    """A :class:`~invehicle.camera.frame.CameraSource` reading a :class:`FramePublisher`.

    ``conflate`` (default True) keeps only the newest frame: what a real-time consumer wants.
    Counters: ``received`` frames, ``dropped`` (seq gaps: frames the publisher sent that never
    reached :meth:`read`), ``malformed`` messages skipped.
    """

    def __init__(self, spec: str | StreamSpec, *, conflate: bool = True) -> None:
        import zmq

        self.spec = spec if isinstance(spec, StreamSpec) else parse_stream_spec(spec)
        self._socket = _context().socket(zmq.SUB)
        self._socket.setsockopt(zmq.LINGER, 0)
        if conflate:
            self._socket.setsockopt(zmq.CONFLATE, 1)
        else:
            self._socket.setsockopt(zmq.RCVHWM, 4)
        self._socket.setsockopt(zmq.SUBSCRIBE, b"")
        try:
            self._socket.connect(self.spec.endpoint)
        except zmq.ZMQError as exc:
            self._socket.close()
            raise ConfigError(f"camera stream {self.spec}: cannot connect: {exc}") from exc
        self._poller = zmq.Poller()
        self._poller.register(self._socket, zmq.POLLIN)
        self.received = self.dropped = self.malformed = 0
        self._last_seq: int | None = None

    def read(self, timeout: float | None = None) -> Frame | None:
        """The newest frame, or None if none arrived within ``timeout`` seconds (None: wait)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not self._poller.poll(None if left is None else int(left * 1000)):
                return None
            frame = self._decode(self._socket.recv())
            if frame is not None:
                return frame
            if deadline is not None and time.monotonic() >= deadline:
                return None

    def _decode(self, data: bytes) -> Frame | None:
        if len(data) < HEADER.size:
            self.malformed += 1
            return None
        magic, version, enc, w, h, _, capture_ns, seq, n = HEADER.unpack_from(data)
        payload = memoryview(data)[HEADER.size:]
        if magic != MAGIC or version != VERSION or n != len(payload) or w == 0 or h == 0:
            self.malformed += 1
            return None
        image = self._image(enc, w, h, payload)
        if image is None:
            self.malformed += 1
            return None
        if self._last_seq is not None and seq > self._last_seq + 1:
            self.dropped += seq - self._last_seq - 1
        self._last_seq = seq
        self.received += 1
        return Frame(capture_ns=capture_ns, image=image, seq=seq, source=str(self.spec))

    @staticmethod
    def _image(enc: int, w: int, h: int, payload: memoryview) -> np.ndarray | None:
        if enc == ENCODINGS["raw"]:
            if len(payload) != w * h * 3:
                return None
            return np.frombuffer(payload, np.uint8).reshape(h, w, 3).copy()
        if enc == ENCODINGS["jpeg"]:
            import cv2

            image = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_COLOR)
            if image is None or image.shape[:2] != (h, w):
                return None
            return image
        return None

    def close(self) -> None:
        self._socket.close(0)
