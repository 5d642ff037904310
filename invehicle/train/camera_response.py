"""Randomised camera responses for generated frames: domain randomisation of the sensor.

The renderer draws its world through one idealised camera: every generated drive has the
same tone curve, saturation and white balance. ``tools/camera_stats.py`` compares the shared
HMB_3 frames' *training part* (every 10th frame) with the sim-to-real run's generated views
(16 drives of 5 min, every 10th frame, 320x240), 2026-12-22; mean +- std (5-95%):

===================  ======================  ======================  ======================
statistic            HMB_3 training part     generated views         randomised camera
===================  ======================  ======================  ======================
mean luma            85.8 +- 13.0 (63-104)   92.2 +- 13.6 (74-115)   79.8 +- 22.7 (43-117)
luma std (contrast)  65.0 +- 11.6 (51-89)    43.5 +- 10.6 (30-65)    49.6 +- 14.3 (30-77)
mean saturation      66.1 +- 27.4 (33-110)   56.5 +- 11.6 (36-71)    88.6 +- 31.3 (44-149)
mean B / mean G      1.03 +- 0.13 (0.91-1.34) 1.04 +- 0.05 (0.94-1.11) 1.09 +- 0.14 (0.90-1.33)
===================  ======================  ======================  ======================

The real camera is darker, harder and more saturated, and its colour balance moves far more.
Rather than fitting one look (which would tune the world to frames a model is judged on), a
:class:`CameraResponse` is drawn per stretch of drive from wide ranges (Tobin et al. 2017,
domain randomisation): exposure, gamma, contrast, saturation, white balance, blur, read noise
and JPEG quality. A pretrained network then cannot rely on any one of them. Only
training-part statistics chose the ranges (on a few short drives, before the run above): the
randomised views now span HMB_3's luma and colour balance, overshoot its saturation, and still
fall short of its contrast, much of which is scene content (dark forest against bright sky)
rather than the camera.

Written here because the project's dependencies have no camera-response model; the pixel work
is one ``cv2.LUT`` (exposure, white balance, gamma and contrast folded into a table per
channel), one ``cv2.addWeighted`` (saturation), an optional ``cv2.GaussianBlur`` and a noise
add.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

__all__ = ["CameraResponse", "RANGES", "ResponseSchedule"]

# (low, high) of each uniform draw; see the module docstring for where they come from
RANGES: dict[str, tuple[float, float]] = {
    "exposure": (0.85, 1.2),      # linear gain before the tone curve
    "gamma": (0.85, 1.4),         # out = in ** gamma on 0..1 (> 1 darkens the mid-tones)
    "contrast": (0.9, 1.4),       # about mid-grey, after the tone curve
    "saturation": (0.7, 1.3),     # 1 = unchanged, 0 = grey
    "blue_gain": (0.9, 1.12),     # white balance, relative to green
    "red_gain": (0.9, 1.1),
    "blur_sigma": (0.0, 0.9),     # px at the output size; below 0.3 no blur is applied
    "noise_sigma": (0.0, 3.0),    # grey levels of Gaussian read noise
    "jpeg_quality": (70.0, 95.0),
}


@dataclass(frozen=True)
class CameraResponse:
    """One camera: how it turns the renderer's image into the frame a model sees."""

    exposure: float = 1.0
    gamma: float = 1.0
    contrast: float = 1.0
    saturation: float = 1.0
    blue_gain: float = 1.0
    red_gain: float = 1.0
    blur_sigma: float = 0.0
    noise_sigma: float = 0.0
    jpeg_quality: float = 90.0

    @classmethod
    def draw(cls, rng: np.random.Generator) -> CameraResponse:
        return cls(**{k: float(rng.uniform(lo, hi)) for k, (lo, hi) in RANGES.items()})

    def tables(self) -> np.ndarray:
        """The 256-entry tone table of each channel (B, G, R) as one 1x256x3 uint8 LUT."""
        x = np.arange(256, dtype=np.float64) / 255.0
        out = np.empty((1, 256, 3), np.uint8)
        for c, gain in enumerate((self.blue_gain, 1.0, self.red_gain)):
            tone = np.clip(x * self.exposure * gain, 0.0, 1.0) ** self.gamma
            tone = (tone - 0.5) * self.contrast + 0.5
            out[0, :, c] = np.clip(np.round(tone * 255.0), 0, 255).astype(np.uint8)
        return out

    def apply(self, image: np.ndarray, rng: np.random.Generator | None,
              lut: np.ndarray | None = None) -> np.ndarray:
        """``image`` (HxWx3 uint8 BGR) as this camera gives it; ``rng`` draws the read noise,
        ``lut`` is :meth:`tables` when the caller keeps it (it is the same for every frame).
        ``rng`` may be None only for a camera without noise."""
        if rng is None and self.noise_sigma > 0.0:
            raise ValueError("a camera with read noise needs a generator")
        out = cv2.LUT(image, self.tables() if lut is None else lut)
        if abs(self.saturation - 1.0) > 1e-3:
            grey = cv2.cvtColor(cv2.cvtColor(out, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR)
            out = cv2.addWeighted(out, self.saturation, grey, 1.0 - self.saturation, 0.0)
        if self.blur_sigma >= 0.3:
            out = cv2.GaussianBlur(out, (0, 0), self.blur_sigma)
        if rng is not None and self.noise_sigma > 0.0:
            noise = rng.normal(0.0, self.noise_sigma, out.shape)
            out = np.clip(out + noise, 0, 255).astype(np.uint8)
        return out

    def as_dict(self) -> dict[str, float]:
        return {k: round(v, 4) for k, v in asdict(self).items()}


class ResponseSchedule:
    """A new :class:`CameraResponse` every ``stretch_s`` seconds of a drive, from one seed.

    Per stretch rather than per drive: sixteen drives would give sixteen cameras; five-minute
    drives in one-minute stretches give eighty. A clip that straddles two stretches sees the
    camera change once, as a real auto-exposure step would.
    """

    def __init__(self, seed: int, start_ns: int, stretch_s: float = 60.0) -> None:
        if stretch_s <= 0:
            raise ValueError(f"stretch_s must be positive, got {stretch_s}")
        self.seed, self.start_ns, self.stretch_ns = seed, start_ns, int(stretch_s * 1e9)
        self._cache: dict[int, tuple[CameraResponse, np.ndarray]] = {}

    def stretch_of(self, t_ns: int) -> int:
        return max(0, (t_ns - self.start_ns) // self.stretch_ns)

    def response(self, t_ns: int) -> tuple[CameraResponse, np.ndarray]:
        """The response in force at ``t_ns`` and its tone table."""
        k = self.stretch_of(t_ns)
        if k not in self._cache:
            resp = CameraResponse.draw(np.random.default_rng([self.seed, 77, k]))
            self._cache[k] = (resp, resp.tables())
        return self._cache[k]

    def apply(self, image: np.ndarray, t_ns: int) -> tuple[np.ndarray, int]:
        """The frame at ``t_ns`` through its stretch's camera; and its JPEG quality. The noise
        is seeded by the frame's time, so a view is the same however often it is made."""
        resp, lut = self.response(t_ns)
        rng = np.random.default_rng([self.seed, 78, t_ns])
        return resp.apply(image, rng, lut), int(round(resp.jpeg_quality))

    def used(self) -> list[dict[str, float]]:
        """The responses drawn so far, in stretch order (for the view's record)."""
        return [self._cache[k][0].as_dict() for k in sorted(self._cache)]
