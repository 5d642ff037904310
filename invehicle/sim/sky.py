"""The far field: a 360-degree panorama of sky, clouds, sun and distant hills.

Anything very far away only turns with the camera, never moves across it, so the far field is a
cylindrical panorama one image-height tall whose columns are world azimuths at ``fx`` pixels per
radian; a frame takes a slice of it at the current yaw. The panorama is rebuilt only when the
light's quantised key changes (every few seconds of drive), which keeps the per-frame cost to
one copy. Clouds and hill outlines are fixed per scene (seeded).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .lighting import Light, lit
from .noise import periodic_noise
from .project import PinholeCamera

__all__ = ["Panorama"]


class Panorama:
    """Sky + hills for one camera and scene; ``slice(yaw, light)`` is the band above ground."""

    def __init__(self, cam: PinholeCamera, seed: int) -> None:
        self.cam = cam
        self.width = int(round(2.0 * math.pi * cam.fx))
        self.rows = cam.ground_row + 4  # a few rows below the horizon: hills sit on it
        self.half = (max(2, self.rows // 2), max(2, self.width // 2))
        rng = np.random.default_rng([seed, 40])
        self._clouds = self._cloud_alpha(rng)
        # the cover repeated per colour channel: the per-light blend then runs over contiguous
        # arrays (numpy broadcasting a (H, W, 1) operand loops three elements at a time)
        self._clouds3 = np.repeat(self._clouds[..., None], 3, axis=2)
        self._hills = [self._hill_profile(rng, amp, rough) for amp, rough in
                       ((rng.uniform(0.03, 0.10), 0.5), (rng.uniform(0.01, 0.04), 1.0))]
        self._tree_line = rng.random() < 0.6
        self._key: tuple | None = None
        self._image: np.ndarray | None = None

    def slice(self, yaw: float, light: Light) -> np.ndarray:
        """The panorama band for a camera looking along ``yaw`` (a view, do not modify)."""
        image = self._image
        if image is None or light.key != self._key:
            image = self._image = self._build(light)
            self._key = light.key
        c0 = int(round(-yaw * self.cam.fx - self.cam.cx)) % self.width
        return image[:, c0:c0 + self.cam.width]

    def sun_pixel(self, yaw: float, light: Light) -> tuple[float, float] | None:
        """Where the sun is in the image, or None if it is behind the camera or below."""
        rel = math.atan2(math.sin(light.sun_az - yaw), math.cos(light.sun_az - yaw))
        if abs(rel) > 1.2 or light.sun_elev < -0.02:
            return None
        u = self.cam.cx - self.cam.fx * math.tan(rel)
        v = self.cam.horizon_v - self.cam.fy * math.tan(light.sun_elev) / math.cos(rel)
        return u, v

    def _cloud_alpha(self, rng: np.random.Generator) -> np.ndarray:
        """Cloud cover (0..0.85 opacity) at half resolution, closing on itself at 360 deg."""
        cover = rng.uniform(0.0, 0.8)
        field = periodic_noise(rng, (self.half[0], self.half[1]), 1.6, aspect=3.0)
        field = 0.5 + 0.22 * field  # roughly 0..1
        alpha = np.clip((field - (1.0 - cover)) * 3.0, 0.0, 0.85)
        rows = np.linspace(0.35, 1.0, self.half[0])[:, None]  # thinner towards the horizon
        return (alpha * rows).astype(np.float32)

    def _hill_profile(self, rng: np.random.Generator, amp: float, rough: float) -> np.ndarray:
        """Height above the horizon (fraction of fy) for every panorama column."""
        n = self.width
        prof = np.zeros(n)
        for k in (2, 3, 5, 8, 13, 21, 34):
            phase = rng.uniform(0, 2 * math.pi)
            prof += rng.uniform(0.3, 1.0) / k ** (1.0 - 0.4 * rough) * np.sin(
                np.arange(n) * 2 * math.pi * k / n + phase)
        prof = (prof - prof.min()) / max(np.ptp(prof), 1e-9)
        return amp * prof

    def _build(self, light: Light) -> np.ndarray:
        """Sky, clouds and sun glow at half resolution (all smooth), scaled up; then the sun
        disc and the hills at full resolution, where their edges are."""
        cam = self.cam
        hr, hw = self.half
        top, hor = light.sky_colours()
        t = np.linspace(0.0, 1.0, hr, dtype=np.float32)[:, None] ** 1.6  # 0 top, 1 horizon
        column = (top[None, :] * (1 - t) + hor[None, :] * t) * light.sky_level
        sky = cv2.resize(column.astype(np.float32)[:, None, :], (hw, hr),
                         interpolation=cv2.INTER_NEAREST)
        cloud = np.array(lit((225, 225, 228), 0.45 + 0.6 * light.ground_level, light),
                         dtype=np.float32)
        # sky += (cloud - sky) * alpha, alpha = cover * (1 - dusk / 2): the same float32
        # operations per element, on contiguous arrays and with one temporary
        blend = np.empty_like(sky)
        for c in range(3):
            blend[..., c] = cloud[c]
        np.subtract(blend, sky, out=blend)
        blend *= self._clouds3 * np.float32(1.0 - 0.5 * light.dusk)
        sky += blend
        self._sun_glow(sky, light)
        np.clip(sky, 0, 255, out=sky)
        # the panorama and, beside it, the copy of its first columns that lets a slice run
        # past 360 degrees: one buffer, drawn in place (no concatenation of the whole image)
        wide = np.empty((self.rows, self.width + cam.width, 3), np.uint8)
        image = wide[:, : self.width]
        drawn = cv2.resize(sky.astype(np.uint8), (self.width, self.rows), dst=image,
                           interpolation=cv2.INTER_LINEAR)
        if drawn is not image:  # an OpenCV that would not write into the view
            image[...] = drawn
        if light.sun_elev > -0.01 and light.sun > 0.3:
            cu = int(round(-light.sun_az * cam.fx)) % self.width
            cv_ = cam.horizon_v - cam.fy * math.tan(light.sun_elev)
            for c in (cu, cu - self.width, cu + self.width):
                cv2.circle(image, (c, int(round(cv_))), max(2, int(0.012 * cam.fx)),
                           (250, 253, 255), -1, cv2.LINE_AA)
        far = lit((150, 130, 110), 0.35 + 0.5 * light.ground_level, light, haze=0.6)
        near = lit((70, 95, 70), 0.3 + 0.6 * light.ground_level, light, haze=0.35)
        for prof, colour in zip(self._hills, (far, near), strict=True):
            self._fill_hill(image, prof, colour)
        if self._tree_line:
            self._fill_hill(image, self._hills[1] * 0.4 + 0.012, lit(
                (45, 70, 45), 0.3 + 0.5 * light.ground_level, light, haze=0.25))
        wide[:, self.width:] = image[:, : cam.width]
        return wide

    def _sun_glow(self, sky: np.ndarray, light: Light) -> None:
        """Add the glow around the sun (or the afterglow at dusk) to the half-size sky."""
        cam = self.cam
        hr, hw = self.half
        fx = cam.fx / 2.0
        cu = (-light.sun_az * fx) % hw
        cv_ = (cam.horizon_v - cam.fy * math.tan(max(light.sun_elev, -0.05))) / 2.0
        half = int(0.9 * fx)
        c0 = (int(cu) - half) % hw  # the glow's columns, wrapping at 360 degrees
        du = np.arange(-half, half, dtype=np.float32)[None, :]
        dv = (np.arange(hr, dtype=np.float32) - cv_)[:, None]
        glow = np.exp(-(du * du + dv * dv) / (0.25 * fx) ** 2) * (0.25 + 0.75 * light.sun)
        colour = np.array([170, 225, 255.0], np.float32) if light.sun_elev > 0.2 else np.array(
            [90, 170, 255.0], np.float32)
        add = np.empty(glow.shape + (3,), np.float32)  # glow * colour * 0.9, per channel
        for c in range(3):
            np.multiply(glow, colour[c], out=add[..., c])
        add *= 0.9
        first = min(2 * half, hw - c0)  # in place, in at most two slices (no duplicate column)
        sky[:, c0:c0 + first] += add[:, :first]
        if first < 2 * half:
            sky[:, :2 * half - first] += add[:, first:]

    def _fill_hill(self, image: np.ndarray, prof: np.ndarray, colour) -> None:
        cam = self.cam
        step = 8
        cols = np.arange(0, self.width + step, step)
        tops = cam.horizon_v - cam.fy * prof[cols % self.width]
        pts = np.concatenate([np.stack([cols, tops], 1),
                              [[cols[-1], self.rows], [0, self.rows]]]).astype(np.int32)
        cv2.fillPoly(image, [pts], colour, cv2.LINE_AA)
