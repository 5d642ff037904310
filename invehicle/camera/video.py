"""A video file plus ``frames.csv`` (one capture time per frame) as a frame source.

Video containers keep frame order but not the camera's capture clock, so the capture times
live beside the video in ``frames.csv`` (a header with a ``capture_ns`` column, one row per
frame, Unix-epoch ns). A CSV whose row count differs from the video's frame count is refused at
open: pairing them would silently shift every timestamp.
"""

from __future__ import annotations

import csv
import logging
from pathlib import Path

import cv2

from ..data.drive import MAX_CAPTURE_NS
from ..errors import DataError
from .frame import Frame
from .pacing import Pacer

__all__ = ["VideoSource", "read_frames_csv"]

log = logging.getLogger(__name__)


def read_frames_csv(path: str | Path) -> list[int]:
    """Capture times (ns) from a frames.csv; a DataError names the bad line."""
    path = Path(path)
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
            header = rows[0].keys() if rows else []
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DataError(f"{path}: cannot read frames.csv: {exc}") from exc
    if not rows or "capture_ns" not in header:
        raise DataError(f"{path}: needs a header with a capture_ns column and one row per frame")
    times = []
    for line, row in enumerate(rows, start=2):
        text = (row.get("capture_ns") or "").strip()
        if not (text.isascii() and text.isdigit() and len(text) <= 19
                and int(text) <= MAX_CAPTURE_NS):
            raise DataError(f"{path}:{line}: capture_ns {text[:40]!r} is not a time in int64 "
                            "nanoseconds")
        times.append(int(text))
    return times


class VideoSource:
    """Frames of ``video`` with capture times from ``frames_csv`` (default: beside it)."""

    def __init__(self, video: str | Path, frames_csv: str | Path | None = None,
                 realtime: bool = False, speed: float = 1.0) -> None:
        self.path = Path(video)
        if not self.path.is_file():
            raise DataError(f"video:{self.path}: no such file")
        csv_path = Path(frames_csv) if frames_csv else self.path.with_name("frames.csv")
        if not csv_path.is_file():
            raise DataError(f"video:{self.path}: no capture times ({csv_path} is missing)")
        self.times = read_frames_csv(csv_path)
        self.cap = cv2.VideoCapture(str(self.path))
        if not self.cap.isOpened():
            raise DataError(f"video:{self.path}: OpenCV cannot open it")
        count = int(self.cap.get(cv2.CAP_PROP_FRAME_COUNT))
        if count != len(self.times):
            self.cap.release()
            raise DataError(f"video:{self.path}: {count} frames but {csv_path.name} has "
                            f"{len(self.times)} capture times")
        self.pacer = Pacer(realtime, speed)
        self.name = f"video:{self.path}"
        self.delivered = 0
        self.unreadable = 0
        self._next = 0

    def __len__(self) -> int:
        return len(self.times)

    @property
    def exhausted(self) -> bool:
        return self._next >= len(self.times)

    def read(self, timeout: float | None = None) -> Frame | None:
        """The next frame; None at the end, or if the next is not due within ``timeout``."""
        if self.exhausted or not self.pacer.wait(self.times[self._next], timeout):
            return None
        ok, image = self.cap.read()
        index = self._next
        self._next += 1
        if not ok or image is None:
            # The container said it has this frame; the decoder disagrees. Nothing later can be
            # paired with its timestamp reliably, so the rest is dropped and counted.
            self.unreadable = len(self.times) - index
            log.warning("%s: frame %d cannot be decoded; %d frames dropped", self.name, index,
                        self.unreadable)
            self._next = len(self.times)
            return None
        self.delivered += 1
        return Frame(self.times[index], image, seq=index, source=self.name)

    def stats(self) -> dict[str, int]:
        return {"frames": len(self.times), "delivered": self.delivered,
                "unreadable": self.unreadable}

    def close(self) -> None:
        self.cap.release()
        self._next = len(self.times)

    def __enter__(self) -> VideoSource:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
