"""Other vehicles: cars ahead in our lanes and oncoming ones, each keeping its lane.

Vehicles move along the road in Frenet coordinates with a speed they want, slowed for curves
(lateral acceleration at most 2.5 m/s^2) and for the vehicle ahead in their lane (a time-gap
rule). They appear ahead of (and, in a neighbouring lane, behind) the ego car and vanish out of
range, from their own seeded generator, so traffic is the same for the same seed and the same
ego motion. The ego driver follows :meth:`Traffic.lead`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .road import Road, RoadLayout

__all__ = ["Car", "CarView", "Traffic"]

_COLOURS = [(235, 235, 235), (30, 30, 32), (170, 170, 172), (105, 105, 108), (35, 35, 170),
            (120, 60, 25), (45, 70, 40), (150, 185, 200), (20, 20, 120), (210, 210, 215)]
# kind: (length, width, height) in metres
_KINDS = {"sedan": (4.6, 1.8, 1.45), "suv": (4.8, 1.9, 1.75), "van": (5.2, 2.0, 2.2),
          "truck": (9.5, 2.5, 3.4)}
_KIND_P = (0.55, 0.27, 0.12, 0.06)


@dataclass
class Car:
    s: float
    d: float
    v: float  # m/s along its direction of travel
    v_want: float
    direction: int  # +1 our direction, -1 oncoming
    kind: str
    colour: tuple[int, int, int]
    braking: bool = False


@dataclass(frozen=True, slots=True)
class CarView:
    """What the renderer needs: world pose and size (heading points the way it drives)."""

    s: float
    x: float
    y: float
    heading: float
    length: float
    width: float
    height: float
    kind: str
    colour: tuple[int, int, int]
    oncoming: bool
    braking: bool


class Traffic:
    """The other vehicles near the ego car; ``density`` scales how many there are."""

    def __init__(self, rng: np.random.Generator, road: Road, layout: RoadLayout,
                 density: float | None = None) -> None:
        self.rng, self.road, self.layout = rng, road, layout
        self.density = float(rng.uniform(0.4, 1.5)) if density is None else density
        self.cars: list[Car] = []
        ours = [layout.lane_centre(i) for i in range(layout.lanes_ours)]
        self.our_lanes = ours
        self.oncoming_lanes = [layout.oncoming_centre(i) for i in range(layout.lanes_oncoming)]

    def populate(self, ego_s: float, ego_v: float) -> None:
        """Cars already on the road when the drive starts."""
        for lane in self.oncoming_lanes:
            for s in np.arange(ego_s + 40.0, ego_s + 420.0, 110.0 / self.density):
                if self.rng.random() < 0.7:
                    self._spawn(float(s + self.rng.uniform(0, 40)), lane, -1, ego_v)
        for lane in self.our_lanes:
            if self.rng.random() < min(0.9, 0.7 * self.density):
                self._spawn(ego_s + float(self.rng.uniform(35.0, 160.0)), lane, 1, ego_v)

    def _spawn(self, s: float, lane: float, direction: int, ego_v: float) -> None:
        kind = str(self.rng.choice(list(_KINDS), p=_KIND_P))
        v_want = float(self.rng.uniform(14.0, 30.0))
        colour = _COLOURS[int(self.rng.integers(len(_COLOURS)))]
        v0 = min(v_want, max(ego_v, 8.0)) if direction > 0 else v_want
        self.cars.append(Car(s, lane + float(self.rng.normal(0, 0.12)), v0, v_want, direction,
                             kind, colour))

    def step(self, dt: float, ego_s: float, ego_v: float) -> None:
        self._spawn_new(dt, ego_s, ego_v)
        order = sorted(range(len(self.cars)), key=lambda i: self.cars[i].s)
        for i in order:
            car = self.cars[i]
            leader = self._leader_of(car)
            limit = self._curve_speed(car)
            want = min(car.v_want, limit)
            if leader is not None:
                gap, v_lead = leader
                want = min(want, v_lead + 0.5 * (gap - 8.0 - 1.5 * car.v))
            accel = min(max((want - car.v) * 0.6, -4.0), 1.2)
            car.braking = accel < -1.0
            car.v = max(0.0, car.v + accel * dt)
            car.s += car.direction * car.v * dt
        self.cars = [c for c in self.cars if ego_s - 80.0 < c.s < ego_s + 520.0
                     and 0.0 < c.s < self.road.length - 5.0]

    def _spawn_new(self, dt: float, ego_s: float, ego_v: float) -> None:
        rate = self.density * dt
        for lane in self.oncoming_lanes:
            if self.rng.random() < rate / 6.0 and self._clear(ego_s + 450.0, lane, 60.0):
                self._spawn(ego_s + 450.0, lane, -1, ego_v)
        for lane in self.our_lanes:
            if self.rng.random() < rate / 25.0 and self._clear(ego_s + 300.0, lane, 90.0):
                self._spawn(ego_s + 300.0, lane, 1, ego_v)
            ego_lane = abs(lane - self.layout.ego_offset) < 0.1
            if (not ego_lane and self.rng.random() < rate / 30.0
                    and self._clear(ego_s - 60.0, lane, 40.0)):
                self._spawn(ego_s - 60.0, lane, 1, ego_v)
                self.cars[-1].v = self.cars[-1].v_want = ego_v + float(self.rng.uniform(3, 8))

    def _clear(self, s: float, lane: float, margin: float) -> bool:
        return not any(abs(c.d - lane) < 1.0 and abs(c.s - s) < margin for c in self.cars)

    def _leader_of(self, car: Car) -> tuple[float, float] | None:
        best = None
        for other in self.cars:
            if other is car or other.direction != car.direction or abs(other.d - car.d) > 1.2:
                continue
            gap = (other.s - car.s) * car.direction
            if gap > 0 and (best is None or gap < best[0]):
                best = (gap, other.v)
        return best

    def _curve_speed(self, car: Car) -> float:
        ahead = car.s + car.direction * np.array([0.0, 15.0, 30.0, 45.0])
        kappa = float(np.abs(self.road.curvature_at(ahead)).max())
        return math.sqrt(2.5 / max(kappa, 1e-4))

    def lead(self, ego_s: float, ego_d: float) -> tuple[float, float] | None:
        """Gap (m, bumper to bumper) and speed of the nearest car ahead in the ego's lane."""
        best = None
        half = 0.5 * self.layout.lane_width_m
        for car in self.cars:
            if car.direction > 0 and abs(car.d - ego_d) < half and car.s > ego_s:
                gap = car.s - ego_s - 0.5 * _KINDS[car.kind][0] - 2.5
                if best is None or gap < best[0]:
                    best = (gap, car.v)
        return best

    def views(self) -> list[CarView]:
        """Every car's world pose for the renderer (reference point: the car's centre)."""
        out = []
        for car in self.cars:
            x, y, h = self.road.sample(car.s)
            px, py = float(x - math.sin(h) * car.d), float(y + math.cos(h) * car.d)
            heading = float(h) + (math.pi if car.direction < 0 else 0.0)
            length, width, height = _KINDS[car.kind]
            out.append(CarView(car.s, px, py, heading, length, width, height, car.kind, car.colour,
                               car.direction < 0, car.braking))
        return out
