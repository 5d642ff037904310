"""The unit every camera source yields and every sink takes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Frame", "CameraSource"]


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera image with its capture time.

    ``capture_ns`` is Unix-epoch nanoseconds on the camera clock (the file name of a drive's
    ``frames/<capture_ns>.jpg``); the calibrated camera-to-CAN offset turns it into CAN time.
    ``image`` is HxWx3 uint8 in OpenCV's BGR order.
    """

    capture_ns: int
    image: np.ndarray
    seq: int = 0
    source: str = ""

    @property
    def t(self) -> float:
        """Capture time in seconds (camera clock)."""
        return self.capture_ns / 1e9


@runtime_checkable
class CameraSource(Protocol):
    """A source of frames: a folder, a video, a device, a network stream."""

    def read(self, timeout: float | None = None) -> Frame | None:
        """The next frame, or None when none arrived within ``timeout`` (or the source ended)."""

    def close(self) -> None: ...
