"""A recorded drive played as a live car: CAN log onto a bus, frames onto the camera stream.

Both streams run on one time base, re-timed to now. With ``T0`` the drive's first instant on
the CAN clock (its first CAN frame or first camera frame, whichever is earlier) and ``W0`` the
wall-clock start (now + ``lead_s``), an event recorded at CAN-clock time ``t`` is due at

    due(t) = W0 + (t - T0) / speed

* CAN frame k goes out at ``due(ts_k)`` through :class:`~invehicle.bus.replay.LogPlayer`
  (absolute deadlines, started at ``due(ts_0)``). The receiver stamps it with its own receive
  time (socketcan, udp_multicast), so to the runtime it is fresh, just like a live car's.
* Frame j (capture ``c_j`` on the camera clock, ``t_j = c_j + offset`` on the CAN clock) is
  published at ``due(t_j)`` with capture time ``due(t_j)``: on the CAN clock, the drive's
  ``camera_to_can_offset_s`` already applied. The runtime should use offset 0 (the default
  calib/camera.toml's); the JPEG file is sent as it is, not re-encoded.

So frame/state timing, the freshness checks (100 ms state, 150 ms camera) and the recorded
lead/lag between CAN and camera are what they were in the car. The commands the runtime sends
meanwhile go to the bus and nothing acts on them (open loop).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import can

from ..bus.logio import LogReader
from ..bus.replay import LogPlayer, ReplayStats
from ..camera.folder import decode_jpeg
from ..camera.stream import FramePublisher
from ..data.drive import Drive
from ..errors import DataError

__all__ = ["DriveReplayStats", "DriveReplayer"]

log = logging.getLogger(__name__)


@dataclass
class DriveReplayStats:
    can: ReplayStats = field(default_factory=ReplayStats)
    frames_sent: int = 0
    frames_unreadable: int = 0
    frame_max_late_s: float = 0.0
    shift_s: float = 0.0  # due(t) - t at speed 1: how far the drive was moved in time

    def as_dict(self) -> dict:
        return {"can": self.can.as_dict(), "frames_sent": self.frames_sent,
                "frames_unreadable": self.frames_unreadable,
                "frame_max_late_s": self.frame_max_late_s, "shift_s": self.shift_s}


class DriveReplayer:
    """Plays ``drive`` on ``bus`` and ``camera``; see the module docstring."""

    def __init__(self, drive: Drive, bus: can.BusABC, camera: FramePublisher, *,
                 speed: float = 1.0, lead_s: float = 0.5,
                 refuse: Iterable[tuple[int, bool]] = (),
                 clock: Callable[[], float] = time.time) -> None:
        if not speed > 0:
            raise DataError(f"replay speed must be positive, got {speed!r}")
        self.drive, self.bus, self.camera = drive, bus, camera
        self.speed, self.lead_s, self.clock = float(speed), lead_s, clock
        self.frames = drive.frame_times_ns()
        if not self.frames:
            raise DataError(f"{drive.root}: no frames/<capture_ns>.jpg to replay"
                            + (" (video.mp4 drives are not replayed; extract the frames)"
                               if drive.video else ""))
        self.first_can = _first_timestamp(drive.can_log)
        self.size = _frame_size(drive, self.frames[0])
        self.stats = DriveReplayStats()
        self._stop = threading.Event()
        self.player = LogPlayer(lambda: LogReader(drive.can_log), bus=bus, speed=self.speed,
                                refuse=refuse, clock=clock)

    def stop(self) -> None:
        self._stop.set()
        self.player.stop()

    def due(self, t: float, t0: float, w0: float) -> float:
        return w0 + (t - t0) / self.speed

    def run(self) -> DriveReplayStats:
        offset = self.drive.clock_offset_s
        first_frame = self.frames[0] / 1e9 + offset
        t0 = min(first_frame, self.first_can) if self.first_can is not None else first_frame
        w0 = self.clock() + self.lead_s
        self.stats.shift_s = w0 - t0
        camera = threading.Thread(target=self._frames, args=(t0, w0, offset), name="frames",
                                  daemon=True)
        camera.start()
        try:
            if self.first_can is not None:
                self.stats.can = self.player.run(start=self.due(self.first_can, t0, w0))
        finally:
            camera.join()
        return self.stats

    def _frames(self, t0: float, w0: float, offset: float) -> None:
        width, height = self.size
        for seq, capture_ns in enumerate(self.frames):
            due = self.due(capture_ns / 1e9 + offset, t0, w0)
            try:
                payload = self.drive.frame_path(capture_ns).read_bytes()
            except OSError as exc:
                self.stats.frames_unreadable += 1
                log.warning("%s: frame %d unreadable: %s", self.drive.root, capture_ns, exc)
                continue
            if self._stop.wait(max(0.0, due - self.clock())):
                return
            self.camera.publish_payload(int(round(due * 1e9)), seq, width, height, payload)
            self.stats.frames_sent += 1
            self.stats.frame_max_late_s = max(self.stats.frame_max_late_s, self.clock() - due)


def _first_timestamp(path: Path) -> float | None:
    for msg in LogReader(path):
        return float(msg.timestamp)
    return None


def _frame_size(drive: Drive, capture_ns: int) -> tuple[int, int]:
    """The frames' real size (the stream's header must match what the JPEG decodes to)."""
    image = decode_jpeg(drive.frame_path(capture_ns).read_bytes())
    if image is None:
        raise DataError(f"{drive.frame_path(capture_ns)}: first frame is not a readable JPEG")
    height, width = image.shape[:2]
    return width, height
