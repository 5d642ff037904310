"""Procedural roads: a centre line of piecewise-linear curvature, sampled every 0.5 m.

The centre line is the double yellow line; lateral offsets ``d`` are in metres, positive to
the left (right-hand traffic: our lanes have ``d < 0``). A road is built from segments:
straights, single curves (radius 30 m .. 1 km) and S-bends, joined by clothoid transitions
(curvature ramps linearly), so heading and curvature are continuous as on a real alignment.
Everything comes from one ``numpy.random.Generator``: same seed, same road.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["RoadLayout", "RoadParams", "Road", "generate_road", "random_layout"]

SAMPLE_M = 0.5  # centre-line sample spacing


@dataclass(frozen=True)
class RoadLayout:
    """The cross-section: lanes each side of the centre line, shoulders, which lane is ours."""

    lane_width_m: float = 3.7
    lanes_ours: int = 1  # lanes in our direction (right of the centre line)
    lanes_oncoming: int = 1
    shoulder_m: float = 1.0  # paved, beyond the solid edge line
    verge_m: float = 2.0  # gravel or dirt beyond the shoulder
    ego_lane: int = 0  # 0 = the rightmost of our lanes

    @property
    def right_edge(self) -> float:
        """d of the right edge of the travelled way (the solid white line's outer side)."""
        return -self.lanes_ours * self.lane_width_m

    @property
    def left_edge(self) -> float:
        return self.lanes_oncoming * self.lane_width_m

    def lane_centre(self, lane_from_right: int) -> float:
        """d of the centre of one of our lanes, counted from the right (0 = rightmost)."""
        return self.right_edge + (lane_from_right + 0.5) * self.lane_width_m

    def oncoming_centre(self, lane_from_centre: int) -> float:
        return (lane_from_centre + 0.5) * self.lane_width_m

    @property
    def ego_offset(self) -> float:
        """d of the lane centre the driver keeps to (the lateral-offset reference)."""
        return self.lane_centre(self.ego_lane)


@dataclass(frozen=True)
class RoadParams:
    """What the generator may draw from (radii in metres, angles in degrees)."""

    min_radius_m: float = 30.0
    max_radius_m: float = 1000.0
    straight_m: tuple[float, float] = (40.0, 350.0)
    turn_deg: tuple[float, float] = (12.0, 120.0)
    transition_m: tuple[float, float] = (12.0, 45.0)
    p_straight: float = 0.35
    p_curve: float = 0.40  # the rest are S-bends


def random_layout(rng: np.random.Generator) -> RoadLayout:
    """A cross-section drawn from the seed: 1-2 lanes each way, lane width about 3.7 m."""
    ours = int(rng.choice([1, 1, 2]))
    return RoadLayout(
        lane_width_m=float(rng.uniform(3.4, 3.9)),
        lanes_ours=ours,
        lanes_oncoming=int(rng.choice([1, 1, 2])) if ours == 2 else 1,
        shoulder_m=float(rng.uniform(0.3, 2.5)),
        verge_m=float(rng.uniform(0.5, 3.0)),
        ego_lane=int(rng.integers(0, ours)),
    )


class Road:
    """A sampled centre line with Frenet conversions (s along, d left of the centre line)."""

    def __init__(self, curvature: np.ndarray, layout: RoadLayout, x0: float = 0.0,
                 y0: float = 0.0, heading0: float = 0.0) -> None:
        self.layout = layout
        self.kappa = np.asarray(curvature, dtype=np.float64)
        n = len(self.kappa)
        self.s = np.arange(n) * SAMPLE_M
        dpsi = np.concatenate([[0.0], 0.5 * (self.kappa[1:] + self.kappa[:-1]) * SAMPLE_M])
        self.heading = heading0 + np.cumsum(dpsi)
        mid = np.concatenate([[heading0], 0.5 * (self.heading[1:] + self.heading[:-1])])
        self.x = x0 + np.cumsum(np.concatenate([[0.0], np.cos(mid[1:]) * SAMPLE_M]))
        self.y = y0 + np.cumsum(np.concatenate([[0.0], np.sin(mid[1:]) * SAMPLE_M]))

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def digest(self) -> str:
        """A short fingerprint of the geometry: two processes agree they built the same road."""
        import hashlib

        return hashlib.sha1(np.round(self.kappa, 9).tobytes()).hexdigest()[:12]

    def sample(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre-line x, y and heading at arc lengths ``s`` (clamped to the road)."""
        s = np.clip(s, 0.0, self.s[-1])
        return (np.interp(s, self.s, self.x), np.interp(s, self.s, self.y),
                np.interp(s, self.s, self.heading))

    def curvature_at(self, s: np.ndarray | float) -> np.ndarray:
        return np.interp(np.clip(s, 0.0, self.s[-1]), self.s, self.kappa)

    def to_world(self, s: np.ndarray | float, d: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """World x, y of Frenet points (s, d)."""
        x, y, h = self.sample(s)
        return x - np.sin(h) * d, y + np.cos(h) * d

    def to_frenet(self, x: float, y: float, s_hint: float) -> tuple[float, float]:
        """(s, d) of a world point near arc length ``s_hint`` (searched -30 m .. +120 m)."""
        i0 = max(0, int(s_hint / SAMPLE_M) - 60)
        i1 = min(len(self.s), int(s_hint / SAMPLE_M) + 240)
        dx = self.x[i0:i1] - x
        dy = self.y[i0:i1] - y
        i = i0 + int((dx * dx + dy * dy).argmin())
        h = self.heading[i]
        ex, ey = x - self.x[i], y - self.y[i]
        along = ex * math.cos(h) + ey * math.sin(h)
        d = -ex * math.sin(h) + ey * math.cos(h)
        # np.clip's answer (max, then min, the first kept on ties), without its overhead
        return float(min(max(self.s[i] + along, 0.0), self.s[-1])), float(d)


def generate_road(rng: np.random.Generator, length_m: float, layout: RoadLayout,
                  params: RoadParams | None = None, lead_in_m: float = 150.0) -> Road:
    """A road at least ``length_m`` long; it starts with a straight of ``lead_in_m``."""
    params = params or RoadParams()
    pieces: list[np.ndarray] = [np.zeros(int(lead_in_m / SAMPLE_M))]
    total = lead_in_m
    while total < length_m:
        piece = _segment(rng, params)
        pieces.append(piece)
        total += len(piece) * SAMPLE_M
    pieces.append(np.zeros(int(200.0 / SAMPLE_M)))  # run-out beyond the last frame's view
    return Road(np.concatenate(pieces), layout)


def _segment(rng: np.random.Generator, p: RoadParams) -> np.ndarray:
    u = rng.random()
    if u < p.p_straight:
        length = rng.uniform(*p.straight_m) * (2.0 if rng.random() < 0.3 else 1.0)
        return np.zeros(int(length / SAMPLE_M))
    if u < p.p_straight + p.p_curve:
        return _curve(rng, p, sign=float(rng.choice([-1.0, 1.0])))
    sign = float(rng.choice([-1.0, 1.0]))
    return np.concatenate([_curve(rng, p, sign), _curve(rng, p, -sign, max_turn=70.0)])


def _curve(rng: np.random.Generator, p: RoadParams, sign: float,
           max_turn: float | None = None) -> np.ndarray:
    """Ramp in, hold, ramp out: a curve of radius R (log-uniform, biased to gentle)."""
    lo, hi = math.log(p.min_radius_m), math.log(p.max_radius_m)
    radius = math.exp(lo + (hi - lo) * rng.random() ** 0.7)
    k = sign / radius
    ramp = int(rng.uniform(*p.transition_m) / SAMPLE_M)
    turn_hi = p.turn_deg[1] if max_turn is None else min(max_turn, p.turn_deg[1])
    turn = math.radians(rng.uniform(p.turn_deg[0], turn_hi))
    ramp_turn = abs(k) * ramp * SAMPLE_M  # both ramps together turn this much
    hold = max(0, int((turn - ramp_turn) / abs(k) / SAMPLE_M))
    up = np.linspace(0.0, k, ramp, endpoint=False)
    return np.concatenate([up, np.full(hold, k), up[::-1]])
