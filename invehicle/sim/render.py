"""The camera renderer: one BGR frame of the scene from a vehicle pose, in a few milliseconds.

Layers, far to near: the sky panorama (a slice at the current yaw), the ground (polygons,
texture, shadows, haze), guard rails, then props, vehicles and tunnel structures sorted by
depth (painter's algorithm), then the camera: auto-exposure gain, light glows, sun glare and
lens flare, vignetting and sensor noise. :meth:`Renderer.render` is a pure function of its
:class:`FrameState` (the noise is seeded by the frame index), so frames can be rendered in any
order or in parallel and come out byte-identical.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..camera.calib import CameraCalib
from .ground import GroundPainter
from .lighting import Light
from .project import PinholeCamera
from .props import PropPainter
from .scene import Scene
from .shadows import TUNNEL_LEVEL, ShadowCaster
from .sky import Panorama
from .structures import StructurePainter
from .traffic import CarView
from .vehicles import Glow, VehiclePainter

__all__ = ["FrameState", "Renderer"]


@dataclass(frozen=True)
class FrameState:
    """Everything one frame depends on. Pose is the rear axle's (m, rad); ``s`` its arc length."""

    index: int
    x: float
    y: float
    yaw: float
    s: float
    light: Light
    exposure: float  # camera gain from :class:`~invehicle.sim.lighting.AutoExposure`
    cars: tuple[CarView, ...] = ()


class Renderer:
    """Renders frames of ``scene`` through the camera ``calib`` (any resolution)."""

    def __init__(self, scene: Scene, calib: CameraCalib) -> None:
        cv2.setNumThreads(1)  # deterministic, and one core per renderer
        self.scene, self.calib = scene, calib
        self.cam = PinholeCamera(calib)
        self.panorama = Panorama(self.cam, scene.seed)
        self.ground = GroundPainter(self.cam, scene)
        self.shadows = ShadowCaster(self.cam, scene)
        self.props = PropPainter(self.cam, scene)
        self.vehicles = VehiclePainter(self.cam)
        self.structures = StructurePainter(self.cam, scene)
        rng = np.random.default_rng([scene.seed, 42])
        h, w = calib.height, calib.width
        self._lens = self._make_lens(rng)
        dark = rng.normal(0.0, 2.5, (h + 16, w + 16, 3))  # read noise, visible in the dark
        self._noise_pos = np.clip(dark, 0, 255).astype(np.uint8)
        self._noise_neg = np.clip(-dark, 0, 255).astype(np.uint8)
        self._sprites: dict[int, np.ndarray] = {}
        self._noise_bounds = (len(self._lens), 16, 16)  # lens variant, row, column
        self._light: Light | None = None  # the light of the last frame (see _same_light)

    _LENS_ONE = 200.0  # lens-image value of a factor 1.0 (headroom for noise above it)

    def _make_lens(self, rng: np.random.Generator, count: int = 6) -> list[np.ndarray]:
        """Vignetting times per-pixel photo-response noise (1.5%), in ``count`` variants: one
        multiply per frame gives exposure, vignette and sensor grain together."""
        h, w = self.calib.height + 16, self.calib.width + 16
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
        fall = np.clip(1.0 - 0.14 * r2, 0.0, 1.0)[..., None]
        out = []
        for _ in range(count):
            grain = 1.0 + rng.normal(0.0, 0.015, (h, w, 3))
            out.append(np.clip(fall * grain * self._LENS_ONE, 0, 255).astype(np.uint8))
        return out

    def render(self, state: FrameState) -> np.ndarray:
        """The frame for ``state``: HxWx3 uint8 BGR at the calibrated size."""
        cam, light = self.cam, self._same_light(state.light)
        pose = cam.pose_of(state.x, state.y, state.yaw)
        s_cam, _ = self.scene.road.to_frenet(pose.x, pose.y, state.s + self.calib.mount_forward_m)
        inside = self.scene.tunnel_at(s_cam) is not None
        img = np.empty((cam.height, cam.width, 3), np.uint8)
        img[: cam.ground_row] = self.panorama.slice(pose.yaw, light)[: cam.ground_row]
        headlights = max(light.dusk, 0.5 if inside else 0.0)
        shadows = self.shadows.by_level(pose, s_cam, light, list(state.cars),
                                        shift_v=cam.ground_row * PinholeCamera.ONE)
        self.ground.draw(img, pose, s_cam, light, shadows, headlights)
        haze_m = light.haze_reach_m
        self.props.draw_guardrails(img, pose, s_cam, light, haze_m)
        drawables = self.props.collect(pose, s_cam, light, haze_m)
        drawables += self.vehicles.collect(pose, list(state.cars), light, haze_m,
                                           max(light.dusk, 1.0 if inside else 0.0),
                                           self._car_shade(light))
        drawables += self.structures.collect(pose, s_cam, light, haze_m)
        drawables.sort(key=lambda item: -item[0])
        for _, draw in drawables:
            draw(img)
        self._expose(img, state.index, state.exposure)
        self._glows(img, self.vehicles.glows)
        self._glare(img, pose.yaw, light, inside)
        return img

    def _same_light(self, light: Light) -> Light:
        """The last frame's Light object if ``light`` equals it, else ``light``.

        A drive makes a new Light per frame, but the light changes only every few seconds;
        reusing the equal object keeps its cached properties (tint, haze colour, key, ...)
        and the caches keyed on its identity. Safe: a Light is frozen and everything derived
        from it is a function of its fields, which equality compares.
        """
        last = self._light
        if last is not None and (last is light or last == light):
            return last
        self._light = light
        return light

    def _car_shade(self, light: Light):
        scene = self.scene
        dark = min(1.0, TUNNEL_LEVEL * 1.8 / max(light.ground_level, 1e-3))

        def shade(car: CarView) -> float:
            return dark if scene.tunnel_at(car.s) is not None else 1.0
        return shade

    # --- camera effects --------------------------------------------------------------------
    def _sprite(self, radius: int) -> np.ndarray:
        sprite = self._sprites.get(radius)
        if sprite is None:
            k = np.arange(-2 * radius, 2 * radius + 1, dtype=np.float32)
            g = np.exp(-(k[:, None] ** 2 + k[None, :] ** 2) / (2.0 * (radius / 1.5) ** 2))
            sprite = self._sprites[radius] = g.astype(np.float32)
        return sprite

    def _add_glow(self, img: np.ndarray, u: float, v: float, radius: float,
                  colour: tuple[float, float, float], strength: float = 1.0) -> None:
        r = int(min(max(radius, 1.0), 0.6 * self.cam.width))
        sprite = self._sprite(r)
        h, w = img.shape[:2]
        cu, cv = int(round(u)), int(round(v))
        u0, v0, u1, v1 = cu - 2 * r, cv - 2 * r, cu + 2 * r + 1, cv + 2 * r + 1
        a0, b0 = max(u0, 0), max(v0, 0)
        a1, b1 = min(u1, w), min(v1, h)
        if a1 <= a0 or b1 <= b0:
            return
        patch = sprite[b0 - v0:b1 - v0, a0 - u0:a1 - u0, None] * (
            np.asarray(colour, np.float32) * strength)
        roi = img[b0:b1, a0:a1]
        cv2.add(roi, np.clip(patch, 0, 255).astype(np.uint8), dst=roi)

    def _glows(self, img: np.ndarray, glows: list[Glow]) -> None:
        for u, v, radius, colour in glows:
            self._add_glow(img, u, v, radius, colour, 0.8)

    def _glare(self, img: np.ndarray, yaw: float, light: Light, inside: bool) -> None:
        if inside or light.sun < 0.3:
            return
        at = self.panorama.sun_pixel(yaw, light)
        if at is None:
            return
        u, v = at
        w, h = self.cam.width, self.cam.height
        low = max(0.0, 1.0 - math.degrees(light.sun_elev) / 25.0)
        off = max(0.0, (abs(u - w / 2) - w / 2) / w) + max(0.0, -v / h)
        strength = light.sun * (0.35 + 0.65 * low) * max(0.0, 1.0 - 2.0 * off)
        if strength <= 0.02:
            return
        self._add_glow(img, u, v, 0.2 * w, (150.0, 215.0, 255.0), 0.75 * strength)
        veil = 18.0 * strength
        cv2.add(img, (veil * 0.9, veil, veil), dst=img)
        cx, cy = w / 2, h / 2
        for k, size in ((0.5, 0.025), (0.9, 0.05), (1.35, 0.035), (1.8, 0.08)):
            gu, gv = cx + (cx - u) * k, cy + (cy - v) * k
            self._add_glow(img, gu, gv, size * w, (120.0, 200.0, 140.0), 0.35 * strength)

    def _noise_seed(self, index: int) -> np.random.SeedSequence:
        """The seed sequence ``default_rng([seed, 43, index])`` builds, a third as dear.

        A SeedSequence reads a list of ints as their 32-bit words (one each, for values
        below 2**32) and a uint32 array as those very words, so the pool, the stream and the
        noise are the same; the array skips the list's per-int conversion, and building
        the generator from parts skips default_rng's argument dispatch (together about
        15 us of a 320x240 frame's 2 ms). Larger values take the list.
        """
        words = (self.scene.seed, 43, index)
        if 0 <= words[0] < 1 << 32 and 0 <= index < 1 << 32:
            return np.random.SeedSequence(np.array(words, np.uint32))
        return np.random.SeedSequence(list(words))

    def _expose(self, img: np.ndarray, index: int, gain: float) -> None:
        """Exposure gain, vignetting and sensor noise; the noise pattern is seeded by the
        frame index (frames stay a pure function of their state)."""
        rng = np.random.Generator(np.random.PCG64(self._noise_seed(index)))
        # lens variant, row and column: three scalar draws are the draws of one call with
        # the bounds as an array (each element is one bounded draw from the same stream, in
        # order), without the broadcasting
        k, oy, ox = int(rng.integers(self._noise_bounds[0])), int(rng.integers(16)), int(
            rng.integers(16))
        h, w = img.shape[:2]
        cv2.multiply(img, self._lens[k][oy:oy + h, ox:ox + w], dst=img,
                     scale=gain / self._LENS_ONE)
        if gain > 1.6:  # high gain in the dark: read noise shows
            cv2.add(img, self._noise_pos[oy:oy + h, ox:ox + w], dst=img)
            cv2.subtract(img, self._noise_neg[oy:oy + h, ox:ox + w], dst=img)
