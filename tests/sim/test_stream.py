"""The ZeroMQ camera stream: publisher and subscriber across processes."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from invehicle.camera.frame import CameraSource, Frame
from invehicle.camera.stream import FramePublisher, FrameSubscriber, parse_stream_spec
from invehicle.errors import ConfigError

BASE_NS = 1_767_225_600_000_000_000

PUBLISHER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from invehicle.camera.frame import Frame
    from invehicle.camera.stream import FramePublisher
    spec, encoding, count, period = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
    pub = FramePublisher(spec, encoding=encoding, quality=95)
    time.sleep(0.3)  # let the subscriber connect
    for seq in range(count):
        image = np.zeros((120, 160, 3), np.uint8)
        image[:, :, 0] = seq % 256
        image[:60, :, 2] = 200
        pub.publish(Frame({base} + seq * 50_000_000, image, seq, "test"))
        time.sleep(period)
    pub.close()
""").replace("{base}", str(BASE_NS))


def _publisher(spec: str, encoding: str, count: int, period: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", PUBLISHER, spec, encoding, str(count),
                             str(period)])


def _finish(proc: subprocess.Popen) -> None:
    try:
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("encoding", ["jpeg", "raw"])
def test_round_trip_across_processes(tmp_path, encoding):
    spec = f"zmq:ipc://{tmp_path}/cam.sock"
    sub = FrameSubscriber(spec, conflate=False)
    assert isinstance(sub, CameraSource)
    proc = _publisher(spec, encoding, 40, 0.02)
    try:
        frames = []
        deadline = time.monotonic() + 15
        while len(frames) < 20 and time.monotonic() < deadline:
            frame = sub.read(timeout=1.0)
            if frame is not None:
                frames.append(frame)
    finally:
        _finish(proc)
        sub.close()
    assert len(frames) >= 20
    for f in frames:
        assert f.image.shape == (120, 160, 3)
        assert f.capture_ns == BASE_NS + f.seq * 50_000_000
        blue = float(f.image[80:, :, 0].mean())
        assert abs(blue - f.seq % 256) < (0.01 if encoding == "raw" else 3.0)
        assert f.image[:60, :, 2].mean() > 190
    seqs = [f.seq for f in frames]
    assert seqs == sorted(seqs)
    assert sub.received == len(frames) and sub.malformed == 0


def test_conflate_keeps_the_newest_and_counts_drops(tmp_path):
    spec = f"zmq:ipc://{tmp_path}/cam.sock"
    sub = FrameSubscriber(spec)  # conflate: newest only
    proc = _publisher(spec, "raw", 60, 0.005)
    try:
        first = sub.read(timeout=10.0)
        assert first is not None
        _finish(proc)  # everything is sent while nobody reads
        last = sub.read(timeout=2.0)
    finally:
        sub.close()
    # how many were dropped depends on how soon this process read the first (its load):
    # what must hold is the accounting, and that there was something to drop
    assert last is not None and last.seq == 59
    assert sub.dropped == 59 - first.seq - 1 >= 1, (first.seq, sub.dropped)


def test_malformed_messages_are_counted_not_raised(tmp_path):
    import zmq

    spec = f"zmq:ipc://{tmp_path}/cam.sock"
    pub = FramePublisher(spec, encoding="raw", hwm=8)  # room for the three bad ones
    sub = FrameSubscriber(spec, conflate=False)
    raw = pub._socket  # the same PUB socket, to send garbage through it
    try:
        time.sleep(0.3)
        raw.send(b"garbage", zmq.NOBLOCK)
        pub.publish_payload(BASE_NS, 1, 160, 120, b"\x00" * 10, encoding=0)  # wrong length
        pub.publish_payload(BASE_NS, 2, 160, 120, b"not a jpeg", encoding=1)
        assert sub.read(timeout=0.5) is None
        pub.publish(Frame(BASE_NS, np.full((120, 160, 3), 7, np.uint8), 3))
        frame = sub.read(timeout=2.0)
        assert frame is not None and frame.seq == 3 and int(frame.image[0, 0, 0]) == 7
        assert sub.malformed == 3  # all three came before the good one, however slowly
    finally:
        sub.close()
        pub.close()


@pytest.mark.parametrize("spec", ["tcp://127.0.0.1:5560", "zmq:", "zmq:udp://x", "zmq:tcp://",
                                  "file:/tmp/x"])
def test_bad_specs_are_one_line_config_errors(spec):
    with pytest.raises(ConfigError, match="camera stream"):
        parse_stream_spec(spec)


def test_timeout_returns_none(tmp_path):
    """read(timeout) waits about that long and no longer: it returns before a timer of five
    times the timeout, started with it in this process, fires (relative, so a loaded machine
    that is slow to run both cannot fail it; a read that waited for ever, or 5x, does)."""
    sub = FrameSubscriber(f"zmq:ipc://{tmp_path}/nobody.sock")
    done = threading.Event()
    result: dict = {}

    def read() -> None:
        t0 = time.monotonic()
        result["frame"] = sub.read(timeout=0.2)
        result["waited"] = time.monotonic() - t0
        done.set()

    reader = threading.Thread(target=read, daemon=True)
    try:
        reader.start()
        assert done.wait(5 * 0.2), "read(timeout=0.2) still waiting after 1 s"
        reader.join()
        assert result["frame"] is None
        assert result["waited"] >= 0.15, result  # it did wait
    finally:
        reader.join(10)
        sub.close()


def test_truth_stream_skips_malformed_records(tmp_path):
    from invehicle.sim.truth import FIELDS, TruthPublisher, TruthSubscriber

    spec = f"zmq:ipc://{tmp_path}/truth.sock"
    pub, sub = TruthPublisher(spec), TruthSubscriber(spec)
    try:
        time.sleep(0.3)
        good = {k: 1.0 for k in FIELDS} | {"road": "abc", "engaged": True}
        for record in ({"x": 1.0}, {**good, "speed": "fast"}):
            pub.publish(record)
            time.sleep(0.05)
            assert sub.read(timeout=0.5) is None
        pub._socket.send(b"{not json")
        time.sleep(0.05)
        assert sub.read(timeout=0.5) is None
        pub.publish(good)
        assert sub.read(timeout=1.0) == good
        assert sub.malformed == 3
    finally:
        sub.close()
        pub.close()
