"""The simulated world over time: scene, ego vehicle, human driver, traffic and the camera's
exposure, stepped at 100 Hz. Shared by drive generation (the human drives) and the plant on the
bus (the kit may steer); the only difference is who moves the steering column.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .driver import HumanDriver, Wander
from .lighting import AutoExposure, Light
from .render import FrameState
from .scene import Scene, build_scene
from .shadows import TUNNEL_LEVEL
from .traffic import Traffic
from .vehicle import Vehicle, VehicleParams, driver_torque

__all__ = ["SIM_DT", "KitCommand", "Truth", "World", "road_length_for"]

SIM_DT = 0.01  # 100 Hz: the SteerReport1 rate
_MAX_SPEED = 31.0  # m/s: the road is made long enough for this over the duration


def road_length_for(duration_s: float) -> float:
    """Road length (m) a drive of ``duration_s`` gets: enough at the highest cruising speed."""
    return _MAX_SPEED * max(duration_s, 10.0) + 600.0


@dataclass(frozen=True)
class KitCommand:
    """What the kit's actuator is asked to do this tick (deg, deg/s, deg/s^2)."""

    angle_deg: float
    rate_dps: float
    accel_dps2: float


@dataclass(frozen=True)
class Truth:
    """Ground truth at one instant (what pose.csv and the truth stream carry)."""

    t: float
    x: float
    y: float
    yaw: float
    speed: float
    wheel_deg: float
    s: float
    offset: float  # vehicle centre from the ego lane centre, m, positive left
    curvature: float  # road curvature at s, 1/m, positive left
    torque: float


class World:
    """Everything that moves; ``step`` advances 10 ms."""

    def __init__(self, seed: int, duration_s: float, dt: float = SIM_DT) -> None:
        self.seed, self.dt, self.t = seed, dt, 0.0
        self.duration_s = duration_s
        self.scene: Scene = build_scene(seed, road_length_for(duration_s), duration_s)
        road, lay = self.scene.road, self.scene.layout
        rng = np.random.default_rng([seed, 20])
        self.driver = HumanDriver(rng, road, lay, dt)
        s0 = 40.0
        x, y = road.to_world(s0, lay.ego_offset)
        v0 = 0.8 * self.driver.cruise_speed(s0)
        self.vehicle = Vehicle(VehicleParams(), float(x), float(y), float(road.sample(s0)[2]), v0)
        self.s = s0
        self.traffic = Traffic(np.random.default_rng([seed, 21]), road, lay)
        self.traffic.populate(s0, v0)
        self.exposure = AutoExposure()
        self._torque_noise = Wander(np.random.default_rng([seed, 22]), 0.12, 0.08)
        self._grab_until, self._grab_nm = -1.0, 0.0
        self._last_frame_t: float | None = None
        self.torque = 0.0
        self.hands_on = True

    # --- stepping ------------------------------------------------------------------------
    def step(self, kit: KitCommand | None = None) -> None:
        """One tick. ``kit`` None: the human steers; else the kit's actuator does."""
        veh, p = self.vehicle, self.vehicle.p
        centre = self._centre_s()
        lead = self.traffic.lead(self.s, self.scene.layout.ego_offset)
        accel = self.driver.accel(veh, self.s, lead)
        human = self.driver.steer(veh, self.s)
        self.hands_on = kit is None
        if kit is None:
            veh.column.step(human, self.dt, self.driver.t.hands_tau_s,
                            self.driver.t.hands_rate_dps, 3000.0, p.max_wheel_deg)
        else:
            veh.column.step(kit.angle_deg, self.dt, p.actuator_tau_s, kit.rate_dps,
                            kit.accel_dps2, p.max_wheel_deg)
        veh.step(self.dt, accel)
        self.t += self.dt
        self.s = centre
        self.traffic.step(self.dt, self.s, veh.speed)
        grab = self._grab_nm if self.t < self._grab_until else 0.0
        self.torque = driver_torque(veh, self.hands_on, grab, self._torque_noise.step(self.dt))

    def take_over(self, direction: float, torque_nm: float = 3.2,
                  duration_s: float = 0.6) -> None:
        """The human grabs the wheel: a sharp ``torque_nm`` (plus up to 0.6) for ``duration_s``
        towards ``direction`` (+ left), then steers themselves."""
        self._grab_nm = math.copysign(torque_nm + 0.6 * abs(math.sin(self.t)), direction or 1.0)
        self._grab_until = self.t + duration_s
        self.driver.hold(self.vehicle.wheel_deg)

    def _centre_s(self) -> float:
        s, _ = self.scene.road.to_frenet(self.vehicle.x, self.vehicle.y, self.s)
        return s

    # --- observations --------------------------------------------------------------------
    def truth(self) -> Truth:
        veh, road = self.vehicle, self.scene.road
        half = 0.5 * veh.p.wheelbase_m
        cx, cy = veh.x + half * math.cos(veh.yaw), veh.y + half * math.sin(veh.yaw)
        s_mid, d = road.to_frenet(cx, cy, self.s)
        return Truth(
            t=self.t, x=veh.x, y=veh.y, yaw=veh.yaw, speed=veh.speed, wheel_deg=veh.wheel_deg,
            s=self.s, offset=d - self.scene.layout.ego_offset,
            curvature=float(road.curvature_at(s_mid)), torque=self.torque,
        )

    def light(self) -> Light:
        return self.scene.light.at(self.t)

    def frame_state(self, index: int, with_traffic: bool = True) -> FrameState:
        """The renderer's input for the camera frame taken now (updates the auto-exposure)."""
        light = self.light()
        dt = 0.05 if self._last_frame_t is None else self.t - self._last_frame_t
        self._last_frame_t = self.t
        gain = self.exposure.update(self.brightness(light), max(dt, 0.0))
        veh = self.vehicle
        cars = tuple(self.traffic.views()) if with_traffic else ()
        return FrameState(index, veh.x, veh.y, veh.yaw, self.s, light, gain, cars)

    def brightness(self, light: Light) -> float:
        """What the exposure meter would read, from the light and nearby tunnels."""
        outside = 0.55 * light.ground_level + 0.45 * light.sky_level
        s = self.s + self.vehicle.p.wheelbase_m  # about the camera
        for tunnel in self.scene.tunnels:
            if tunnel.s0 - 150.0 < s < tunnel.s0:
                big = 0.75 if tunnel.kind == "tunnel" else 0.3
                dark = min(big, 12.0 / max(tunnel.s0 - s, 1.0))
                return (1.0 - dark) * outside + dark * TUNNEL_LEVEL
            if tunnel.covers(s):
                exit_share = min(0.7, 10.0 / max(tunnel.s1 - s, 1.0))
                inside = TUNNEL_LEVEL * 1.6
                return (1.0 - exit_share) * inside + exit_share * outside
        return outside
