"""Camera calibration from calib/camera.toml: pinhole intrinsics, mount pose, clock offset."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

from ..errors import ConfigError
from ..paths import calib_dir
from ..timecheck import check_clock_offset

__all__ = ["CameraCalib", "load_camera_calib"]


@dataclass(frozen=True)
class CameraCalib:
    width: int
    height: int
    fps: float
    fx: float
    fy: float
    cx: float
    cy: float
    mount_height_m: float
    mount_forward_m: float
    pitch_rad: float
    jpeg_quality: int = 90
    camera_to_can_offset_s: float = 0.0

    def scaled(self, width: int, height: int) -> CameraCalib:
        """The same camera at another resolution (intrinsics scale with the image)."""
        sx, sy = width / self.width, height / self.height
        return replace(self, width=width, height=height, fx=self.fx * sx, fy=self.fy * sy,
                       cx=self.cx * sx, cy=self.cy * sy)

    def to_dict(self) -> dict:
        return {
            "camera": {"width": self.width, "height": self.height, "fps": self.fps,
                       "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                       "mount_height_m": self.mount_height_m,
                       "mount_forward_m": self.mount_forward_m,
                       "pitch_deg": math.degrees(self.pitch_rad),
                       "jpeg_quality": self.jpeg_quality},
            "clock": {"camera_to_can_offset_s": self.camera_to_can_offset_s},
        }


_REQUIRED = ("width", "height", "fps", "fx", "fy", "cx", "cy", "mount_height_m", "pitch_deg")
# Physical ranges: a camera image of up to 16k px a side, a mount on a road vehicle.
_RANGES = {"width": (1, 16384), "height": (1, 16384), "fps": (0.1, 1000.0),
           "fx": (1.0, 1e5), "fy": (1.0, 1e5), "cx": (-1e5, 1e5), "cy": (-1e5, 1e5),
           "mount_height_m": (0.1, 10.0), "mount_forward_m": (-20.0, 20.0),
           "pitch_deg": (-90.0, 90.0)}


def load_camera_calib(path: str | Path | None = None, table: dict | None = None) -> CameraCalib:
    """Load calib/camera.toml (or ``path``, or an already-parsed ``table``, e.g. drive.toml's)."""
    where = str(path or calib_dir() / "camera.toml")
    if table is None:
        file = Path(where)
        try:
            table = tomllib.loads(file.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ConfigError(f"{where}: camera calibration not found") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{where}: invalid TOML: {exc}") from exc
    cam = table.get("camera")
    if not isinstance(cam, dict):
        raise ConfigError(f"{where}: camera: missing table")
    for key in _REQUIRED:
        value = cam.get(key)
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ConfigError(f"{where}: camera.{key}: expected a number, got {value!r}")
    for key, (low, high) in _RANGES.items():
        value = cam.get(key, low)
        if (not isinstance(value, (int, float)) or isinstance(value, bool)
                or not math.isfinite(value) or not low <= value <= high):
            raise ConfigError(f"{where}: camera.{key}: {value!r} is outside {low:g}..{high:g}")
    if cam["width"] < 1 or cam["height"] < 1 or cam["fps"] <= 0 or cam["fx"] <= 0 \
            or cam["fy"] <= 0:
        raise ConfigError(f"{where}: camera.width/height/fps/fx/fy must be positive")
    quality = cam.get("jpeg_quality", 90)
    if not isinstance(quality, int) or isinstance(quality, bool) or not 1 <= quality <= 100:
        raise ConfigError(f"{where}: camera.jpeg_quality: expected a whole number 1..100, "
                          f"got {quality!r}")
    clock = table.get("clock", {})
    if not isinstance(clock, dict):
        raise ConfigError(f"{where}: clock: expected a table")
    offset = check_clock_offset(clock.get("camera_to_can_offset_s", 0.0),
                                f"{where}: clock.camera_to_can_offset_s")
    return CameraCalib(
        width=int(cam["width"]), height=int(cam["height"]), fps=float(cam["fps"]),
        fx=float(cam["fx"]), fy=float(cam["fy"]), cx=float(cam["cx"]), cy=float(cam["cy"]),
        mount_height_m=float(cam["mount_height_m"]),
        mount_forward_m=float(cam.get("mount_forward_m", 0.0)),
        pitch_rad=math.radians(float(cam["pitch_deg"])),
        jpeg_quality=quality, camera_to_can_offset_s=offset,
    )
