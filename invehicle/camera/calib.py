"""Camera calibration from calib/camera.toml: pinhole intrinsics, mount pose, clock offset."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

from ..errors import ConfigError
from ..paths import calib_dir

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
    if cam["width"] <= 0 or cam["height"] <= 0 or cam["fps"] <= 0:
        raise ConfigError(f"{where}: camera.width/height/fps must be positive")
    clock = table.get("clock", {})
    offset = clock.get("camera_to_can_offset_s", 0.0) if isinstance(clock, dict) else None
    if not isinstance(offset, (int, float)) or isinstance(offset, bool):
        raise ConfigError(f"{where}: clock.camera_to_can_offset_s: expected a number")
    return CameraCalib(
        width=int(cam["width"]), height=int(cam["height"]), fps=float(cam["fps"]),
        fx=float(cam["fx"]), fy=float(cam["fy"]), cx=float(cam["cx"]), cy=float(cam["cy"]),
        mount_height_m=float(cam["mount_height_m"]),
        mount_forward_m=float(cam.get("mount_forward_m", 0.0)),
        pitch_rad=math.radians(float(cam["pitch_deg"])),
        jpeg_quality=int(cam.get("jpeg_quality", 90)), camera_to_can_offset_s=float(offset),
    )
