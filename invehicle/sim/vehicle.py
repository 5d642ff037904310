"""The ego vehicle: a kinematic bicycle with the Lincoln MKZ's geometry, a steering column
driven either by the human's hands or by the kit's actuator, and the driver torque sensor.

Angles follow the product's conventions: steering-wheel angle in degrees, positive = left
(as HMB_3's labels); road-wheel angle = steering-wheel angle / steering ratio. The bicycle's
reference point is the rear axle, so yaw rate = v * tan(road-wheel angle) / wheelbase exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["VehicleParams", "SteeringColumn", "Vehicle", "driver_torque"]


@dataclass(frozen=True)
class VehicleParams:
    """Lincoln MKZ: wheelbase 2.85 m, steering ratio 14.8, about +-500 deg lock to lock / 2."""

    wheelbase_m: float = 2.85
    steer_ratio: float = 14.8
    max_wheel_deg: float = 500.0
    actuator_rate_dps: float = 500.0  # the kit's default rate limit ("0" in SteerCmd)
    actuator_accel_dps2: float = 4000.0  # the kit's default acceleration limit
    actuator_tau_s: float = 0.06  # lag of the steering motor's position loop
    max_accel: float = 2.0  # m/s^2
    max_brake: float = 6.0


class SteeringColumn:
    """Steering-wheel angle (deg) that follows a target with first-order lag, a rate limit and
    an acceleration limit (a motor or a pair of hands both behave like this)."""

    def __init__(self, angle_deg: float = 0.0) -> None:
        self.angle = angle_deg
        self.rate = 0.0  # deg/s
        self.limiting_rate = False
        self.limiting_value = False

    def step(self, target_deg: float, dt: float, tau_s: float, rate_dps: float,
             accel_dps2: float, max_deg: float) -> float:
        self.limiting_value = abs(target_deg) > max_deg
        target = min(max(target_deg, -max_deg), max_deg)
        want = (target - self.angle) / max(tau_s, dt)
        self.limiting_rate = abs(want) > rate_dps
        want = min(max(want, -rate_dps), rate_dps)
        dv = min(max(want - self.rate, -accel_dps2 * dt), accel_dps2 * dt)
        self.rate += dv
        self.angle += self.rate * dt
        return self.angle


class Vehicle:
    """Pose (rear axle, m), yaw (rad), speed (m/s) and the column; ``step`` integrates dt."""

    def __init__(self, params: VehicleParams, x: float, y: float, yaw: float,
                 speed: float) -> None:
        self.p = params
        self.x, self.y, self.yaw, self.speed = x, y, yaw, speed
        self.column = SteeringColumn()
        self.distance = 0.0

    @property
    def wheel_deg(self) -> float:
        """Steering-wheel angle, degrees, positive left."""
        return self.column.angle

    @property
    def road_wheel_rad(self) -> float:
        return math.radians(self.column.angle / self.p.steer_ratio)

    @property
    def curvature(self) -> float:
        """Path curvature (1/m) the current steering gives."""
        return math.tan(self.road_wheel_rad) / self.p.wheelbase_m

    @property
    def lateral_accel(self) -> float:
        return self.speed * self.speed * self.curvature

    def step(self, dt: float, accel: float) -> None:
        """Advance by ``dt`` along the arc the current steering gives (exact for the step)."""
        accel = min(max(accel, -self.p.max_brake), self.p.max_accel)
        v0 = self.speed
        self.speed = max(0.0, v0 + accel * dt)
        ds = 0.5 * (v0 + self.speed) * dt
        dpsi = ds * self.curvature
        mid = self.yaw + 0.5 * dpsi
        self.x += ds * math.cos(mid)
        self.y += ds * math.sin(mid)
        self.yaw += dpsi
        self.distance += ds


def driver_torque(vehicle: Vehicle, hands_on: bool, grab: float, noise: float) -> float:
    """Torque (Nm, positive = left) the driver puts on the column, as the sensor reads it.

    Hands on: the driver holds the wheel against the tyres' self-aligning torque, which grows
    with lateral acceleration (about 0.75 Nm per m/s^2) and with angle at parking speeds, and
    works against the column's damping when turning it. ``grab`` (Nm) adds the sharp torque of
    a takeover. Hands off (the kit steering): only sensor noise and the column's inertia.
    """
    col = vehicle.column
    if not hands_on:
        value = 0.0015 * col.rate + noise * 0.4
    else:
        parking = 0.02 * col.angle * max(0.0, 1.0 - vehicle.speed / 5.0)
        value = 0.75 * vehicle.lateral_accel + 0.012 * col.rate + parking + grab + noise
    return min(max(value, -7.9), 7.9)
