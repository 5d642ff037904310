"""Lighting over a drive: sun angle, overcast, low sun, dusk; and the camera's auto-exposure.

A schedule of keyframes (one every 1-3 minutes, drawn from the seed) is interpolated in time, so
the light changes during a drive as it does over an evening. :class:`Light` is what the
renderer needs at one instant; its ``key`` is quantised so that caches (the sky panorama) are
rebuilt only when the light has changed visibly. Colours are BGR, light levels are fractions
of full daylight on a horizontal surface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .arrays import scalar

__all__ = ["Light", "LightSchedule", "AutoExposure", "KINDS", "lit", "lit_many"]

KINDS = ("day", "low_sun", "overcast", "dusk")


@dataclass(frozen=True)
class Light:
    """Sun (elevation/azimuth in radians, world frame), direct and ambient strength, dusk 0..1.

    The derived values are cached properties: pure functions of the (frozen) fields, read
    many times per frame by the renderer.
    """

    sun_elev: float
    sun_az: float
    sun: float  # direct sunlight strength 0..1
    ambient: float  # sky light 0..1
    dusk: float  # 0 day .. 1 twilight (tints the sky, switches vehicle lights on)
    haze: float  # 0 clear .. 1 hazy (distance fog)

    @cached_property
    def ground_level(self) -> float:
        """Light on a horizontal sunlit surface (0..~1.1)."""
        return self.ambient + self.sun * max(0.0, math.sin(self.sun_elev))

    @cached_property
    def shadow_ratio(self) -> float:
        """Brightness of shadowed ground relative to sunlit ground."""
        return self.ambient / max(self.ground_level, 1e-3)

    @cached_property
    def tint(self) -> np.ndarray:
        """BGR multipliers: warm at low sun and dusk, slightly blue when overcast."""
        warm = max(self.dusk, 0.6 * max(0.0, 1.0 - math.degrees(self.sun_elev) / 15.0) * self.sun)
        cool = max(0.0, 0.6 - self.sun) * 0.15
        return np.array([1.0 - 0.28 * warm + cool, 1.0 - 0.1 * warm, 1.0 + 0.06 * warm - cool])

    def sky_colours(self) -> tuple[np.ndarray, np.ndarray]:
        """BGR of the zenith and of the horizon (before the light level is applied)."""
        day_top, day_hor = np.array([200, 140, 85.0]), np.array([235, 215, 195.0])
        dusk_top, dusk_hor = np.array([95, 55, 40.0]), np.array([90, 150, 235.0])
        grey = np.array([200, 198, 195.0])
        overcast = min(1.0, max(0.0, 0.5 - self.sun) * 1.6)
        top = (1 - self.dusk) * day_top + self.dusk * dusk_top
        hor = (1 - self.dusk) * day_hor + self.dusk * dusk_hor
        return ((1 - overcast) * top + overcast * grey * 0.92,
                (1 - overcast) * hor + overcast * grey)

    @cached_property
    def sky_level(self) -> float:
        return min(1.0, 0.35 + 0.75 * self.ground_level)

    @cached_property
    def haze_reach_m(self) -> float:
        """Distance over which haze takes 63% of the contrast (exponential fog)."""
        return 3000.0 * (1.0 - self.haze) + 350.0

    @cached_property
    def haze_colour(self) -> np.ndarray:
        """What distance fades towards: the horizon sky at its brightness."""
        return self.sky_colours()[1] * self.sky_level

    @cached_property
    def tint_tuple(self) -> tuple[float, float, float]:
        b, g, r = (float(v) for v in self.tint)
        return b, g, r

    @cached_property
    def haze_tuple(self) -> tuple[float, float, float]:
        b, g, r = (float(v) for v in self.haze_colour)
        return b, g, r

    @cached_property
    def key(self) -> tuple:
        """Quantised identity for caches keyed on the light (sky panorama, haze layers)."""
        return (round(self.sun_elev, 2), round(self.sun_az, 2), round(self.sun, 2),
                round(self.ambient, 2), round(self.dusk, 2), round(self.haze, 2))


def lit(base, level: float, light: Light, haze: float = 0.0) -> tuple[float, float, float]:
    """The BGR colour of a surface of albedo ``base`` lit by ``level`` (fraction of daylight),
    tinted by the light and faded by ``haze`` (0..1) towards the horizon sky.

    Plain floats, not numpy: this runs a few dozen times per frame on 3-vectors, where
    numpy's per-call overhead would dominate. The clamp is written out: ``min(max(x, 0.0),
    255.0)``'s answer for every float (NaN and -0.0 pass through both), at a seventh of the
    cost of the two builtin calls.
    """
    tb, tg, tr = light.tint_tuple
    hb, hg, hr = light.haze_tuple
    keep = 1.0 - haze
    b = float(base[0]) * level * tb * keep + hb * haze
    g = float(base[1]) * level * tg * keep + hg * haze
    r = float(base[2]) * level * tr * keep + hr * haze
    return (0.0 if b < 0.0 else 255.0 if b > 255.0 else b,
            0.0 if g < 0.0 else 255.0 if g > 255.0 else g,
            0.0 if r < 0.0 else 255.0 if r > 255.0 else r)


_UNIT, _BLACK, _WHITE = (scalar(v) for v in (1.0, 0.0, 255.0))


def lit_many(base: np.ndarray, level, light: Light, haze: np.ndarray) -> list[tuple]:
    """:func:`lit` for n colours at once: ``base`` (n, 3) float64, ``level`` a number or
    (n,), ``haze`` (n,); returns n BGR tuples (what OpenCV's drawing functions take).

    ((base level) tint) (1 - haze) + haze colour haze, element by element, with the rows
    broadcast against the tint and haze colour rather than indexed into shape, and 0-d
    constants: the per-call overhead is most of the cost on a frame's few colours."""
    if type(level) is np.ndarray:
        level = level.reshape(-1, 1)
    haze = np.asarray(haze, dtype=np.float64).reshape(-1, 1)
    c = base * level
    c *= light.tint
    c *= _UNIT - haze
    c += light.haze_colour * haze
    # np.clip's dispatch costs more than the arithmetic on a frame's few colours; for finite
    # values np.maximum/np.minimum clamp identically, and in place
    np.maximum(c, _BLACK, out=c)
    np.minimum(c, _WHITE, out=c)
    return list(map(tuple, c.tolist()))


def _keyframe(rng: np.random.Generator, kind: str, azimuth: float) -> dict[str, float]:
    if kind == "day":
        return dict(sun_elev=rng.uniform(20, 65), sun=rng.uniform(0.7, 0.95),
                    ambient=rng.uniform(0.38, 0.5), dusk=0.0, haze=rng.uniform(0.0, 0.4),
                    sun_az=azimuth)
    if kind == "low_sun":
        return dict(sun_elev=rng.uniform(3, 14), sun=rng.uniform(0.75, 1.0),
                    ambient=rng.uniform(0.3, 0.42), dusk=rng.uniform(0.0, 0.3),
                    haze=rng.uniform(0.2, 0.6), sun_az=azimuth)
    if kind == "overcast":
        return dict(sun_elev=rng.uniform(15, 50), sun=rng.uniform(0.05, 0.2),
                    ambient=rng.uniform(0.65, 0.8), dusk=0.0, haze=rng.uniform(0.4, 0.9),
                    sun_az=azimuth)
    return dict(sun_elev=rng.uniform(-6, 1), sun=rng.uniform(0.0, 0.1),
                ambient=rng.uniform(0.12, 0.26), dusk=rng.uniform(0.7, 1.0),
                haze=rng.uniform(0.3, 0.7), sun_az=azimuth)


class LightSchedule:
    """Keyframes every 60-180 s, linearly interpolated (the azimuth along the shorter way)."""

    def __init__(self, rng: np.random.Generator, duration_s: float,
                 weights: tuple[float, ...] = (0.4, 0.25, 0.2, 0.15)) -> None:
        self.times: list[float] = []
        self.frames: list[dict[str, float]] = []
        t, azimuth = 0.0, float(rng.uniform(-math.pi, math.pi))
        p = np.asarray(weights) / sum(weights)
        while True:
            kind = str(rng.choice(KINDS, p=p))
            azimuth += float(rng.normal(0.0, 0.6))
            self.times.append(t)
            self.frames.append(_keyframe(rng, kind, azimuth))
            if t > duration_s:
                break
            t += float(rng.uniform(60.0, 180.0))

    def at(self, t: float) -> Light:
        """The light ``t`` seconds into the drive, quantised to 1/16 of a keyframe interval."""
        i = int(np.searchsorted(self.times, t, side="right")) - 1
        i = min(max(i, 0), len(self.times) - 2) if len(self.times) > 1 else 0
        if len(self.times) == 1:
            a, b, w = self.frames[0], self.frames[0], 0.0
        else:
            span = self.times[i + 1] - self.times[i]
            w = min(max((t - self.times[i]) / span, 0.0), 1.0)
            w = round(w * 16) / 16  # light changes in small steps: caches stay warm
            a, b = self.frames[i], self.frames[i + 1]
        mix = {k: a[k] + (b[k] - a[k]) * w for k in a}
        return Light(sun_elev=math.radians(mix["sun_elev"]), sun_az=mix["sun_az"],
                     sun=mix["sun"], ambient=mix["ambient"], dusk=mix["dusk"], haze=mix["haze"])


class AutoExposure:
    """A camera's exposure control: gain follows the scene brightness with a lag.

    The lag is what makes tunnel entries dark and exits blinding for a moment, as on a real
    camera. In dim light the camera runs out of exposure time and gain before it can make the
    picture as bright as by day, so dusk and tunnels stay darker than noon (the aimed-for
    level falls off below a brightness of 0.55). ``update`` takes the estimated scene
    brightness (fraction of daylight) and the time step; ``gain`` multiplies the image.
    """

    def __init__(self, target: float = 0.9, tau_s: float = 0.6,
                 limits: tuple[float, float] = (0.7, 3.5)) -> None:
        self.target, self.tau_s, self.limits = target, tau_s, limits
        self.gain: float | None = None

    def update(self, brightness: float, dt: float) -> float:
        b = max(brightness, 1e-3)
        aim = self.target * min(1.0, b / 0.55) ** 0.8
        want = min(max(aim / b, self.limits[0]), self.limits[1])
        if self.gain is None:
            self.gain = want
        else:
            # exposure adapts in log space, faster towards darker (cameras protect highlights)
            rate = dt / (self.tau_s * (0.6 if want < self.gain else 1.0))
            self.gain = math.exp(math.log(self.gain) + (math.log(want) - math.log(self.gain))
                                 * min(rate, 1.0))
        return self.gain
