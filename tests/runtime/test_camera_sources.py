"""Camera sources with real JPEGs (HMB_3 frames) and videos written by OpenCV."""

from __future__ import annotations

import logging
import shutil
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from invehicle.camera import SOURCES, open_camera, parse_camera_spec
from invehicle.camera import pacing as camera_pacing
from invehicle.camera import registry as camera_registry
from invehicle.camera.folder import FolderSink, FolderSource
from invehicle.camera.frame import CameraSource, Frame
from invehicle.camera.video import VideoSource
from invehicle.errors import ConfigError, DataError


def mean_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.mean(np.abs(a.astype(int) - b.astype(int))))


def hmb3_names(hmb3_dir: Path, n: int) -> list[Path]:
    return sorted((hmb3_dir / "frames").glob("*.jpg"))[:n]


@pytest.fixture
def few_frames(tmp_path: Path, hmb3_dir: Path) -> Path:
    """Ten real HMB_3 frames (20 FPS) copied into their own folder."""
    folder = tmp_path / "frames"
    folder.mkdir()
    for path in hmb3_names(hmb3_dir, 10):
        shutil.copy(path, folder / path.name)
    return folder


def synthetic_frames(n: int, start_ns: int = 1_700_000_000_000_000_000,
                     period_ns: int = 50_000_000) -> list[Frame]:
    """Smooth images (gradients and a moving block: JPEG-friendly, each frame different)."""
    y, x = np.mgrid[0:48, 0:64]
    frames = []
    for i in range(n):
        image = np.stack([x * 4, y * 5, np.full_like(x, 40 + 20 * i)], axis=-1).astype(np.uint8)
        image[10:26, 4 * i:4 * i + 16] = 255
        frames.append(Frame(start_ns + i * period_ns, image))
    return frames


@pytest.mark.data
def test_folder_reads_real_frames_in_capture_order(hmb3_dir: Path) -> None:
    source = open_camera(f"folder:{hmb3_dir / 'frames'}")
    assert isinstance(source, CameraSource) and len(source) == 3930
    names = [int(p.stem) for p in hmb3_names(hmb3_dir, 20)]
    frames = [source.read() for _ in range(20)]
    assert [f.capture_ns for f in frames] == names
    assert [f.seq for f in frames] == list(range(20))
    assert all(f.image.shape == (240, 320, 3) and f.image.dtype == np.uint8 for f in frames)
    assert np.diff([f.t for f in frames]) == pytest.approx([0.05] * 19, abs=0.005)
    source.close()
    assert source.read() is None and source.exhausted


@pytest.mark.data
def test_corrupt_truncated_and_misnamed_files_are_counted_not_fatal(
        few_frames: Path, caplog: pytest.LogCaptureFixture) -> None:
    names = sorted(few_frames.glob("*.jpg"))
    data = names[2].read_bytes()
    names[2].write_bytes(data[: len(data) // 2])  # truncated: OpenCV alone would accept it
    names[5].write_bytes(b"not a jpeg at all")
    names[7].write_bytes(b"")
    (few_frames / "cover.jpg").write_bytes(data)  # not a <capture_ns>.jpg name
    caplog.set_level(logging.WARNING)
    with FolderSource(few_frames) as source:
        frames = []
        while (frame := source.read()) is not None:
            frames.append(frame)
        assert source.stats() == {"frames": 10, "delivered": 7, "corrupt": 3, "ignored_files": 1}
    assert [f.capture_ns for f in frames] == [int(p.stem) for i, p in enumerate(names)
                                              if i not in (2, 5, 7)]
    lines = [r.getMessage() for r in caplog.records]
    assert sum("skipped" in m for m in lines) == 3 and all("\n" not in m for m in lines)
    assert any("not named <capture_ns>.jpg" in m for m in lines)


class FakeTime:
    """A clock the pacer sleeps on: ``sleep`` advances it, plus ``oversleep`` (a loaded
    machine waking late), so pacing is checked exactly, whatever this machine's load."""

    def __init__(self, oversleep: float = 0.0) -> None:
        self.now, self.oversleep, self.sleeps = 1000.0, oversleep, []

    def monotonic(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += max(seconds, 0.0) + self.oversleep


def test_folder_realtime_pacing_follows_capture_times(tmp_path: Path, monkeypatch) -> None:
    sink = FolderSink(tmp_path / "f")
    for frame in synthetic_frames(6):  # 50 ms apart: 250 ms of video
        sink.write(frame)
    fake = FakeTime(oversleep=0.02)  # every sleep ends 20 ms late
    monkeypatch.setattr(camera_pacing, "time", fake)
    fast = FolderSource(tmp_path / "f")
    assert len([fast.read() for _ in range(6)]) == 6
    assert fake.sleeps == []  # not realtime: never waits
    for speed, expected in ((1.0, 0.25), (2.0, 0.125)):
        source = open_camera(f"folder:{tmp_path / 'f'},realtime=true,speed={speed}")
        t0, stamps = fake.now, []
        while source.read() is not None:
            stamps.append(fake.now - t0)
        assert len(stamps) == 6
        # absolute deadlines: each frame at its capture offset / speed, late by one oversleep,
        # never by the sum of them (relative sleeps would end 5 x 20 ms late)
        assert stamps == pytest.approx([0.0] + [k * 0.05 / speed + 0.02 for k in range(1, 6)])
        assert stamps[-1] == pytest.approx(expected + 0.02)
    source = FolderSource(tmp_path / "f", realtime=True)
    assert source.read(timeout=0.0) is not None  # the first frame anchors the clock
    assert source.read(timeout=0.005) is None  # the next is due in 50 ms
    assert source.read(timeout=1.0).seq == 1
    monkeypatch.undo()
    # and on the real clock: never early (a lower bound holds at any load), the time reported
    source = open_camera(f"folder:{tmp_path / 'f'},realtime=true,speed=2.0")
    t0, stamps = time.monotonic(), []
    while source.read() is not None:
        stamps.append(time.monotonic() - t0)
    print(f"real clock, speed 2: frames at {[round(x, 3) for x in stamps]} s")
    assert len(stamps) == 6
    assert all(stamp >= k * 0.025 - 1e-3 for k, stamp in enumerate(stamps)), stamps


def test_sink_round_trip_is_atomic_and_lossy_within_jpeg_error(tmp_path: Path) -> None:
    frames = synthetic_frames(3)
    with FolderSink(tmp_path / "out", quality=95) as sink:
        paths = [sink.write(f) for f in frames]
    assert [p.name for p in paths] == [f"{f.capture_ns}.jpg" for f in frames]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(p.name for p in paths)
    back = FolderSource(tmp_path / "out")
    for i, original in enumerate(frames):
        frame = back.read()
        assert frame.capture_ns == original.capture_ns
        errors = [mean_abs_diff(frame.image, other.image) for other in frames]
        assert errors[i] < 3 and errors[i] == min(errors)  # JPEG error, and the right image
    with pytest.raises(DataError, match="quality"):
        FolderSink(tmp_path / "x", quality=0)


def test_folder_errors_are_one_line(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="not a directory"):
        open_camera(f"folder:{tmp_path / 'missing'}")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no <capture_ns>.jpg frames"):
        open_camera(f"folder:{tmp_path / 'empty'}")


def write_video(folder: Path, frames: list[Frame], csv_rows: list[str] | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].image.shape[:2]
    path = folder / "video.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 20.0, (w, h))
    assert writer.isOpened()
    for frame in frames:
        writer.write(frame.image)
    writer.release()
    rows = csv_rows if csv_rows is not None else [str(f.capture_ns) for f in frames]
    (folder / "frames.csv").write_text("capture_ns\n" + "".join(r + "\n" for r in rows))
    return path


@pytest.mark.data
def test_video_with_frames_csv_carries_capture_times(tmp_path: Path, hmb3_dir: Path) -> None:
    frames = [Frame(int(p.stem), cv2.imread(str(p))) for p in hmb3_names(hmb3_dir, 12)]
    path = write_video(tmp_path / "drive", frames)
    with open_camera(f"video:{path}") as source:
        assert isinstance(source, VideoSource) and len(source) == 12
        got = [source.read() for _ in range(12)]
        assert source.read() is None
    assert [f.capture_ns for f in got] == [f.capture_ns for f in frames]
    assert got[0].image.shape == (240, 320, 3)
    for i in (0, 5, 11):  # mp4v is lossy, but each image is closest to its own original
        errors = [mean_abs_diff(got[i].image, f.image) for f in frames]
        assert errors[i] == min(errors) and errors[i] < 10
    assert source.stats() == {"frames": 12, "delivered": 12, "unreadable": 0}


def test_video_refuses_mismatched_or_bad_capture_times(tmp_path: Path) -> None:
    frames = synthetic_frames(8)
    path = write_video(tmp_path / "a", frames, [str(f.capture_ns) for f in frames[:7]])
    with pytest.raises(DataError, match="8 frames but frames.csv has 7 capture times"):
        open_camera(f"video:{path}")
    path = write_video(tmp_path / "b", frames, ["12", "x13"] + ["14"] * 6)
    with pytest.raises(DataError, match=r"frames.csv:3: capture_ns 'x13'"):
        VideoSource(path)
    other = tmp_path / "times.csv"
    other.write_text("index,capture_ns\n" + "".join(f"{i},{f.capture_ns}\n"
                                                    for i, f in enumerate(frames)))
    (tmp_path / "b" / "frames.csv").unlink()
    with pytest.raises(DataError, match="no capture times"):
        VideoSource(path)
    source = open_camera(f"video:{path},frames_csv={other}")
    assert source.read().capture_ns == frames[0].capture_ns
    with pytest.raises(DataError, match="no such file"):
        open_camera(f"video:{tmp_path / 'nope.mp4'}")


def test_missing_device_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match=r"device:63: no camera device 63 \(OpenCV"):
        open_camera("device:63")
    with pytest.raises(ConfigError, match="expected a camera number"):
        open_camera("device:front")


def test_zmq_scheme_opens_the_stream_subscriber(tmp_path: Path) -> None:
    stream = pytest.importorskip("invehicle.camera.stream")  # written beside this work
    endpoint = f"ipc://{tmp_path / 'cam.sock'}"
    publisher = stream.FramePublisher(f"zmq:{endpoint}")
    source = open_camera(f"zmq:{endpoint},conflate=false")
    try:
        assert isinstance(source, CameraSource)
        sent = synthetic_frames(1)[0]
        got = None
        deadline = time.monotonic() + 5.0
        while got is None and time.monotonic() < deadline:  # subscribers join asynchronously
            publisher.publish(sent)
            got = source.read(timeout=0.05)
        assert got is not None and got.capture_ns == sent.capture_ns
        assert mean_abs_diff(got.image, sent.image) < 3
    finally:
        source.close()
        publisher.close()
    with pytest.raises(ConfigError, match="endpoint must be"):
        open_camera("zmq:localhost:5560")


def test_spec_parsing_and_registry_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    spec = parse_camera_spec("zmq:tcp://127.0.0.1:5560,hwm=4,conflate=true,speed=1.5")
    assert (spec.scheme, spec.target) == ("zmq", "tcp://127.0.0.1:5560")
    assert spec.options == {"hwm": 4, "conflate": True, "speed": 1.5}
    assert str(spec) == "zmq:tcp://127.0.0.1:5560,hwm=4,conflate=True,speed=1.5"
    assert SOURCES["zmq"] == "invehicle.camera.stream:FrameSubscriber"
    for bad, why in (("webcam:0", "scheme of"), ("folder", "scheme of"), ("folder:", "nothing"),
                     ("folder:x,realtime", "not key=value")):
        with pytest.raises(ConfigError, match=why):
            parse_camera_spec(bad)
    with pytest.raises(ConfigError, match="unexpected keyword argument 'fps'"):
        open_camera("folder:/tmp,fps=3")
    monkeypatch.setitem(camera_registry.SOURCES, "zmq", "invehicle.camera.no_such:Thing")
    with pytest.raises(ConfigError, match=r"the zmq source \(invehicle.camera.no_such\) cannot"):
        open_camera("zmq:tcp://127.0.0.1:1")
    monkeypatch.setitem(camera_registry.SOURCES, "zmq", "invehicle.camera.folder:NoClass")
    with pytest.raises(ConfigError, match="has no NoClass"):
        open_camera("zmq:tcp://127.0.0.1:1")
