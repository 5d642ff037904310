"""A human-like driver: pure pursuit on a preview point, with a reaction delay, steering noise,
a slowly wandering lane position, and a speed chosen for the curves ahead and the car in front.

Each drive draws its own driver (look-ahead time, reaction time, how tidy, how brisk in curves)
so the steering signal a model learns from is not one controller's signature. The driver
always runs (its speed control drives the car in every mode, since the kit only steers); its
steering is applied only while the human has the wheel.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .road import Road, RoadLayout
from .vehicle import Vehicle

__all__ = ["DriverTraits", "HumanDriver", "Wander", "pursuit_deg"]


def pursuit_deg(road: Road, x: float, y: float, yaw: float, s: float, lateral: float,
                lookahead_m: float, wheelbase_m: float, steer_ratio: float) -> float:
    """Pure pursuit: the steering-wheel angle (deg, + left) that arcs a rear axle at (x, y, yaw)
    through the point ``lookahead_m`` ahead of arc length ``s`` on the path ``lateral`` metres
    left of the centre line."""
    tx, ty = road.to_world(s + lookahead_m, lateral)
    dx, dy = float(tx) - x, float(ty) - y
    c, sn = math.cos(yaw), math.sin(yaw)
    ahead, left = dx * c + dy * sn, -dx * sn + dy * c
    curvature = 2.0 * left / max(ahead * ahead + left * left, 1.0)
    return math.degrees(math.atan(curvature * wheelbase_m)) * steer_ratio


@dataclass(frozen=True)
class DriverTraits:
    """One driver's habits (seconds, metres, degrees of steering wheel, m/s^2)."""

    lookahead_s: float = 1.1
    min_lookahead_m: float = 6.0
    reaction_s: float = 0.2
    noise_deg: float = 1.2
    bias_m: float = 0.15
    comfort_lat: float = 2.4
    hands_tau_s: float = 0.15
    hands_rate_dps: float = 360.0
    speed_factor: float = 1.0

    @staticmethod
    def draw(rng: np.random.Generator) -> DriverTraits:
        return DriverTraits(
            lookahead_s=float(rng.uniform(0.85, 1.4)),
            min_lookahead_m=float(rng.uniform(5.0, 8.0)),
            reaction_s=float(rng.uniform(0.12, 0.25)),
            noise_deg=float(rng.uniform(0.4, 1.4)),
            bias_m=float(rng.uniform(0.05, 0.25)),
            comfort_lat=float(rng.uniform(1.8, 3.0)),
            hands_tau_s=float(rng.uniform(0.1, 0.22)),
            hands_rate_dps=float(rng.uniform(250.0, 450.0)),
            speed_factor=float(rng.uniform(0.9, 1.1)),
        )


class Wander:
    """An Ornstein-Uhlenbeck process: noise with a memory of ``tau_s`` and std ``sigma``."""

    def __init__(self, rng: np.random.Generator, sigma: float, tau_s: float) -> None:
        self.rng, self.sigma, self.tau = rng, sigma, tau_s
        self.value = 0.0

    def step(self, dt: float) -> float:
        k = dt / self.tau
        self.value += -self.value * k + self.sigma * math.sqrt(2.0 * k) * self.rng.standard_normal()
        return self.value


class HumanDriver:
    """Steering target (deg) and acceleration (m/s^2) from what the driver sees ahead."""

    def __init__(self, rng: np.random.Generator, road: Road, layout: RoadLayout,
                 dt: float, traits: DriverTraits | None = None) -> None:
        self.road, self.layout, self.dt = road, layout, dt
        self.t = traits or DriverTraits.draw(rng)
        self.rng = rng
        self.noise = Wander(rng, self.t.noise_deg, 0.6)
        self.bias = Wander(rng, self.t.bias_m, 7.0)
        self._delay: deque[float] = deque([0.0] * max(1, round(self.t.reaction_s / dt)))
        self._limits = self._speed_limits()

    def _speed_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(start s, speed m/s) of stretches with one chosen cruising speed (50-105 km/h)."""
        starts, speeds, s = [], [], 0.0
        while s < self.road.length:
            starts.append(s)
            speeds.append(float(self.rng.uniform(14.0, 29.0)) * self.t.speed_factor)
            s += float(self.rng.uniform(400.0, 1500.0))
        return np.array(starts), np.array(speeds)

    def cruise_speed(self, s: float) -> float:
        starts, speeds = self._limits
        return float(speeds[max(0, int(np.searchsorted(starts, s, side="right")) - 1)])

    def pursuit_deg(self, veh: Vehicle, s: float, lateral: float) -> float:
        """The driver's pure pursuit: look-ahead grows with speed."""
        ld = max(self.t.min_lookahead_m, self.t.lookahead_s * veh.speed)
        return pursuit_deg(self.road, veh.x, veh.y, veh.yaw, s, lateral, ld,
                           veh.p.wheelbase_m, veh.p.steer_ratio)

    def steer(self, veh: Vehicle, s: float) -> float:
        """This tick's steering target (deg), as the driver decided ``reaction_s`` ago."""
        lateral = self.layout.ego_offset + self.bias.step(self.dt)
        want = self.pursuit_deg(veh, s, lateral) + self.noise.step(self.dt)
        self._delay.append(want)
        return self._delay.popleft()

    def accel(self, veh: Vehicle, s: float, lead: tuple[float, float] | None) -> float:
        """Acceleration for the cruising speed, the curves ahead and the car in front (IDM)."""
        v = veh.speed
        horizon = np.linspace(0.0, max(50.0, 6.0 * v), 16)
        kappa = np.abs(self.road.curvature_at(s + horizon))
        v_curve = np.sqrt(self.t.comfort_lat / np.maximum(kappa, 1e-4))
        reachable = np.sqrt(v_curve ** 2 + 2.0 * 1.4 * horizon)  # planning to brake gently
        target = min(self.cruise_speed(s), float(reachable.min()))
        a = min(max(1.0 * (target - v), -3.5), 1.4)
        if lead is not None:
            gap, v_lead = lead
            desired = 4.0 + v * 1.6 + v * (v - v_lead) / (2.0 * math.sqrt(1.4 * 2.0))
            idm = 1.4 * (1.0 - (v / max(target, 1.0)) ** 4 - (max(desired, 0.0) / max(gap, 0.5)) ** 2)
            a = min(a, max(idm, -6.0))
        return a

    def hold(self, angle_deg: float) -> None:
        """Take the wheel at ``angle_deg``: what the driver 'decided' so far is the present."""
        self._delay = deque([angle_deg] * len(self._delay))
