"""A live camera through OpenCV (``device:N``).

Capture time is ``time.time_ns()`` taken right after ``grab()`` returns, i.e. when the driver
handed the frame over, not when the sensor exposed it. That is late by the exposure, readout,
USB transfer and any driver buffering - typically 20..100 ms and camera-specific. Measure it
(e.g. film a CAN-timestamped LED) and put it in ``calib/camera.toml``'s
``clock.camera_to_can_offset_s`` (negative: the frame is older than its stamp). The buffer is
set to one frame where the backend allows, so the newest frame is what ``read()`` returns.
"""

from __future__ import annotations

import logging
import time

import cv2

from ..errors import ConfigError
from .frame import Frame

__all__ = ["DeviceSource"]

log = logging.getLogger(__name__)


class DeviceSource:
    """Frames from camera ``index``; ``read()`` blocks until the driver delivers one (the
    ``timeout`` is the driver's, OpenCV offers no per-read timeout)."""

    def __init__(self, index: int | str, width: int | None = None, height: int | None = None,
                 fps: float | None = None) -> None:
        try:
            self.index = int(index)
        except (TypeError, ValueError):
            raise ConfigError(f"device:{index}: expected a camera number (device:0)") from None
        self.name = f"device:{self.index}"
        self.cap = _open(self.index)
        for prop, value in ((cv2.CAP_PROP_FRAME_WIDTH, width), (cv2.CAP_PROP_FRAME_HEIGHT, height),
                            (cv2.CAP_PROP_FPS, fps), (cv2.CAP_PROP_BUFFERSIZE, 1)):
            if value is not None:
                self.cap.set(prop, float(value))
        self.delivered = 0
        self.failed = 0
        self._seq = 0

    def read(self, timeout: float | None = None) -> Frame | None:
        if not self.cap.grab():
            self.failed += 1
            return None
        capture_ns = time.time_ns()
        ok, image = self.cap.retrieve()
        if not ok or image is None:
            self.failed += 1
            return None
        self._seq += 1
        self.delivered += 1
        return Frame(capture_ns, image, seq=self._seq - 1, source=self.name)

    def stats(self) -> dict[str, int]:
        return {"delivered": self.delivered, "failed": self.failed}

    def close(self) -> None:
        self.cap.release()

    def __enter__(self) -> DeviceSource:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def _open(index: int) -> cv2.VideoCapture:
    """Open the device with OpenCV's own console warnings muted: our error says it in one line."""
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        cap = cv2.VideoCapture(index)
    finally:
        cv2.utils.logging.setLogLevel(level)
    if not cap.isOpened():
        cap.release()
        raise ConfigError(f"device:{index}: no camera device {index} (OpenCV could not open "
                          f"it; check /dev/video{index} and its permissions)")
    return cap
