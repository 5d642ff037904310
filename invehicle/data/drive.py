"""The drive folder: what a recording (or a generated drive) is on disk.

    DRIVE/
      drive.toml   vehicle profile name, camera calibration, clock offset, provenance
      can.log      candump -L (what ``candump -L`` or ``invehicle record`` writes)
      frames/      <capture_ns>.jpg   (or video.mp4 + frames.csv with capture times)
      pose.csv     ground truth of a generated drive (optional)

Capture times are Unix-epoch nanoseconds on the camera clock; adding the drive's
``camera_to_can_offset_s`` puts them on the CAN clock.
"""

from __future__ import annotations

import datetime as _dt
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from .. import __version__
from ..camera.calib import CameraCalib, load_camera_calib
from ..errors import ConfigError, DataError

__all__ = ["DRIVE_FORMAT", "MAX_CAPTURE_NS", "Drive", "open_drive", "write_drive_toml",
           "frame_times_ns", "is_frame_name"]

DRIVE_FORMAT = 1


@dataclass(frozen=True)
class Drive:
    root: Path
    vehicle: str
    calib: CameraCalib
    source: str
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def can_log(self) -> Path:
        return self.root / "can.log"

    @property
    def frames_dir(self) -> Path:
        return self.root / "frames"

    @property
    def video(self) -> Path | None:
        path = self.root / "video.mp4"
        return path if path.is_file() else None

    @property
    def pose_csv(self) -> Path | None:
        path = self.root / "pose.csv"
        return path if path.is_file() else None

    @property
    def clock_offset_s(self) -> float:
        return self.calib.camera_to_can_offset_s

    def frame_times_ns(self) -> list[int]:
        return frame_times_ns(self.frames_dir)

    def frame_path(self, capture_ns: int) -> Path:
        return self.frames_dir / f"{capture_ns}.jpg"


MAX_CAPTURE_NS = 2**63 - 1  # int64 nanoseconds: the year 2262


def is_frame_name(path: Path) -> bool:
    """True for ``<capture_ns>.jpg`` with a time that fits int64 ns (numpy's, and the CSVs')."""
    stem = path.stem
    return stem.isascii() and stem.isdigit() and len(stem) <= 19 and int(stem) <= MAX_CAPTURE_NS


def frame_times_ns(folder: Path) -> list[int]:
    """Capture times of ``folder``'s ``<capture_ns>.jpg`` files, sorted; other files ignored."""
    times = [int(path.stem) for path in Path(folder).glob("*.jpg") if is_frame_name(path)]
    times.sort()
    return times


def open_drive(path: str | Path) -> Drive:
    root = Path(path)
    toml_path = root / "drive.toml"
    if not toml_path.is_file():
        raise DataError(f"{root}: not a drive (no drive.toml)")
    try:
        table = tomllib.loads(toml_path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{toml_path}: invalid TOML: {exc}") from exc
    drive = table.get("drive")
    if not isinstance(drive, dict):
        raise DataError(f"{toml_path}: drive: missing table")
    if drive.get("format") != DRIVE_FORMAT:
        raise DataError(f"{toml_path}: drive.format: expected {DRIVE_FORMAT}, got "
                        f"{drive.get('format')!r}")
    vehicle = drive.get("vehicle")
    if not isinstance(vehicle, str):
        raise DataError(f"{toml_path}: drive.vehicle: expected a profile name")
    try:
        calib = load_camera_calib(toml_path, table=table)
    except ConfigError as exc:
        raise DataError(str(exc)) from exc
    if not (root / "can.log").is_file():
        raise DataError(f"{root}: drive has no can.log")
    if not (root / "frames").is_dir() and not (root / "video.mp4").is_file():
        raise DataError(f"{root}: drive has neither frames/ nor video.mp4")
    return Drive(root, vehicle, calib, str(drive.get("source", "unknown")), table)


def write_drive_toml(root: str | Path, *, vehicle: str, calib: CameraCalib, source: str,
                     provenance: dict[str, Any] | None = None,
                     extra: dict[str, Any] | None = None) -> Path:
    """Write ``root/drive.toml``; ``extra`` adds tables of the writer's own (e.g. [sim])."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    table: dict[str, Any] = {
        "drive": {
            "format": DRIVE_FORMAT, "vehicle": vehicle, "source": source,
            "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        },
        "provenance": {"generator": f"invehicle {__version__}", **(provenance or {})},
        **calib.to_dict(),
        **(extra or {}),
    }
    path = root / "drive.toml"
    path.write_text(tomli_w.dumps(table), encoding="utf-8")
    return path
