"""A folder of ``<capture_ns>.jpg`` as a frame source, and the sink that writes one.

This is a drive's ``frames/`` layout: the file name is the capture time (Unix-epoch ns, camera
clock), so the folder alone is a complete, timestamped recording. A file that cannot be decoded
(or a JPEG cut short, which OpenCV would decode to a half-grey image without complaint) is
skipped, counted in :attr:`FolderSource.corrupt` and reported in one warning line each.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import cv2
import numpy as np

from ..data.drive import frame_times_ns, is_frame_name
from ..errors import DataError
from .frame import Frame
from .pacing import Pacer

__all__ = ["FolderSource", "FolderSink", "decode_jpeg"]

log = logging.getLogger(__name__)
_JPEG_END = b"\xff\xd9"


def decode_jpeg(data: bytes) -> np.ndarray | None:
    """BGR image of a complete JPEG, or None if it is not one (empty, corrupt, truncated)."""
    if len(data) < 4 or data[:2] != b"\xff\xd8" or _JPEG_END not in data[-64:]:
        return None
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    return image if image is not None and image.ndim == 3 else None


class FolderSource:
    """Frames of ``folder`` in capture order; see the module docstring.

    ``realtime=True`` paces frames on their original timing (``speed`` times faster), as a
    camera would deliver them; otherwise they come as fast as they can be read.
    """

    def __init__(self, folder: str | Path, realtime: bool = False, speed: float = 1.0) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise DataError(f"folder:{self.folder}: not a directory")
        self.times = frame_times_ns(self.folder)
        self.ignored = sum(1 for p in self.folder.glob("*.jpg") if not is_frame_name(p))
        if self.ignored:
            log.warning("folder:%s: %d .jpg files not named <capture_ns>.jpg are ignored",
                        self.folder, self.ignored)
        if not self.times:
            raise DataError(f"folder:{self.folder}: no <capture_ns>.jpg frames")
        self.pacer = Pacer(realtime, speed)
        self.name = f"folder:{self.folder}"
        self.corrupt = 0
        self.delivered = 0
        self._next = 0

    def __len__(self) -> int:
        return len(self.times)

    @property
    def exhausted(self) -> bool:
        """True once every frame has been read (read() then returns None at once)."""
        return self._next >= len(self.times)

    def read(self, timeout: float | None = None) -> Frame | None:
        """The next readable frame; None at the end, or if the next is not due in ``timeout``."""
        while not self.exhausted:
            capture_ns = self.times[self._next]
            if not self.pacer.wait(capture_ns, timeout):
                return None
            self._next += 1
            image = self._load(capture_ns)
            if image is not None:
                self.delivered += 1
                return Frame(capture_ns, image, seq=self._next - 1, source=self.name)
        return None

    def _load(self, capture_ns: int) -> np.ndarray | None:
        path = self.folder / f"{capture_ns}.jpg"
        try:
            image = decode_jpeg(path.read_bytes())
        except OSError as exc:
            image, why = None, exc.strerror or type(exc).__name__
        else:
            why = "not a complete JPEG"
        if image is None:
            self.corrupt += 1
            log.warning("%s: skipped %s: %s (%d skipped so far)", self.name, path.name, why,
                        self.corrupt)
        return image

    def stats(self) -> dict[str, int]:
        return {"frames": len(self.times), "delivered": self.delivered, "corrupt": self.corrupt,
                "ignored_files": self.ignored}

    def close(self) -> None:
        self._next = len(self.times)

    def __enter__(self) -> FolderSource:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class FolderSink:
    """Writes frames as ``folder/<capture_ns>.jpg``; each file appears whole or not at all.

    The JPEG is written under a temporary name and renamed, so a reader of the folder (or a
    recording cut by SIGKILL) never sees half a frame.
    """

    def __init__(self, folder: str | Path, quality: int = 90) -> None:
        if not 1 <= int(quality) <= 100:
            raise DataError(f"frame sink: JPEG quality must be 1..100, got {quality!r}")
        self.folder = Path(folder)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DataError(f"frame sink {self.folder}: cannot create it: {exc}") from exc
        self.params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
        self.written = 0

    def write(self, frame: Frame) -> Path:
        """Write one frame; returns its path. A second frame with the same capture_ns replaces
        the first (the file name is the timestamp)."""
        ok, buf = cv2.imencode(".jpg", frame.image, self.params)
        if not ok:
            raise DataError(f"frame sink {self.folder}: cannot encode frame {frame.capture_ns}")
        path = self.folder / f"{frame.capture_ns}.jpg"
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_bytes(buf.tobytes())
        os.replace(tmp, path)
        self.written += 1
        return path

    def close(self) -> None:
        """Nothing is buffered; kept for symmetry with sources."""

    def __enter__(self) -> FolderSink:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
