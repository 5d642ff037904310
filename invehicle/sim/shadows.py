"""Shadows on the road plane: trees, poles, houses, vehicles, bridges and tunnels.

Each caster's shadow is a ground polygon in world coordinates, cast away from the sun by its
height times cot(sun elevation) (capped, so a setting sun does not throw a tree's shadow across
the whole county); the ground painter projects them into its light mask. Under an overcast sky
or at dusk the sun is too weak for crisp shadows and only the contact shadow under vehicles and
the darkness of tunnels remain.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .ground import LIT
from .lighting import Light
from .project import CameraPose, PinholeCamera
from .scene import Scene
from .traffic import CarView

__all__ = ["ShadowCaster", "TUNNEL_LEVEL"]

TUNNEL_LEVEL = 0.16  # artificial light in a tunnel, fraction of full daylight
_MAX_REACH_M = 40.0
_CIRCLE = np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False)


class ShadowCaster:
    """Builds the (projected polygon, mask value) list for one frame."""

    def __init__(self, cam: PinholeCamera, scene: Scene) -> None:
        self.cam, self.scene = cam, scene

    def polygons(self, pose: CameraPose, s_cam: float, light: Light,
                 cars: list[CarView]) -> list[tuple[np.ndarray, int]]:
        out: list[tuple[np.ndarray, int]] = []
        crisp = light.sun > 0.15 and light.sun_elev > 0.03
        level = int(LIT * light.shadow_ratio) if crisp else LIT
        if crisp:
            reach = min(1.0 / math.tan(light.sun_elev), _MAX_REACH_M / 6.0)
            away = (-math.cos(light.sun_az), -math.sin(light.sun_az))
            self._trees(out, pose, s_cam, reach, away, light, level)
            self._poles(out, pose, s_cam, reach, away, level)
            self._houses(out, pose, s_cam, reach, away, level)
        self._cars(out, pose, cars, light, level, crisp)
        self._tunnels(out, pose, s_cam, light)
        return out

    def _add(self, out, pose: CameraPose, x: np.ndarray, y: np.ndarray, value: int) -> None:
        poly = self.cam.polygon(pose, x, y, 0.0)
        if poly is not None:
            out.append((poly, value))

    def _trees(self, out, pose, s_cam, reach, away, light: Light, level: int) -> None:
        t = self.scene.trees
        win = t.window(s_cam - 20.0, s_cam + 90.0)
        if win.start == win.stop:
            return
        stretch = min(1.0 / max(math.sin(light.sun_elev), 0.1), 4.0)
        ax, ay = away
        r, z = t["crown_r"][win], t["crown_z"][win]
        shift = np.minimum(z * reach, _MAX_REACH_M)
        # only shadows that can reach the road or its verges are worth drawing
        h = self.scene.road.sample(t["s"][win])[2]
        across = shift * (-np.sin(h) * ax + np.cos(h) * ay)  # towards +d
        d_shadow = t["d"][win] + across
        near_road = (d_shadow - r * stretch < self.scene.outer_left + 4.0) & (
            d_shadow + r * stretch > self.scene.outer_right - 4.0)
        if not near_road.any():
            return
        keep = np.nonzero(near_road)[0] + win.start
        r, z, shift = r[near_road][:, None], z[near_road][:, None], shift[near_road][:, None]
        fx, fy = t["x"][keep][:, None], t["y"][keep][:, None]
        cx, cy = fx + ax * shift, fy + ay * shift
        # a crown's shadow is three overlapping blobs (seeded by the tree's shade value),
        # projected together: rows are (tree, blob)
        jitter = t["shade"][keep][:, None]
        xs, ys = [], []
        for k, (da, db, scale) in enumerate(((0.0, 0.0, 1.0), (0.45, 0.35, 0.7),
                                              (-0.4, -0.4, 0.65))):
            sa = da * r * stretch * (0.5 + jitter)
            sb = db * r * (1.5 - jitter) * (1 if k % 2 else -1)
            a = np.cos(_CIRCLE)[None, :] * r * stretch * scale + sa  # along the sun direction
            b = np.sin(_CIRCLE)[None, :] * r * scale + sb
            xs.append(cx + a * ax - b * ay)
            ys.append(cy + a * ay + b * ax)
        for poly in self.cam.polygons(pose, np.concatenate(xs), np.concatenate(ys), 0.0):
            out.append((poly, level))
        w = 0.15  # the trunk's thin shadow from its foot to the crown's
        qx = np.concatenate([fx - ay * w, cx - ay * w, cx + ay * w, fx + ay * w], axis=1)
        qy = np.concatenate([fy + ax * w, cy + ax * w, cy - ax * w, fy - ax * w], axis=1)
        for poly in self.cam.polygons(pose, qx, qy, 0.0):
            out.append((poly, level))

    def _poles(self, out, pose, s_cam, reach, away, level: int) -> None:
        p = self.scene.poles
        win = p.window(s_cam - 20.0, s_cam + 90.0)
        ax, ay = away
        for i in range(win.start, win.stop):
            x, y = p["x"][i], p["y"][i]
            length = min(p["height"][i] * reach, _MAX_REACH_M)
            ex, ey = x + ax * length, y + ay * length
            w = 0.13
            self._add(out, pose, np.array([x - ay * w, ex - ay * w, ex + ay * w, x + ay * w]),
                      np.array([y + ax * w, ey + ax * w, ey - ax * w, y - ax * w]), level)

    def _houses(self, out, pose, s_cam, reach, away, level: int) -> None:
        h = self.scene.houses
        win = h.window(s_cam - 30.0, s_cam + 120.0)
        road = self.scene.road
        ax, ay = away
        for i in range(win.start, win.stop):
            s, d = h["s"][i], h["d"][i]
            hw, hd = h["width"][i] / 2, h["depth"][i] / 2
            side = 1.0 if d > 0 else -1.0
            ss = np.array([s - hw, s + hw, s + hw, s - hw])
            dd = d + side * np.array([-hd, -hd, hd, hd])
            x, y = road.to_world(ss, dd)
            shift = min(h["height"][i] * reach, _MAX_REACH_M)
            self._add(out, pose, *_hull(np.concatenate([x, x + ax * shift]),
                                        np.concatenate([y, y + ay * shift])), level)

    def _cars(self, out, pose, cars: list[CarView], light: Light, level: int,
              crisp: bool) -> None:
        contact = int(LIT * 0.35)
        for car in cars:
            c, s = math.cos(car.heading), math.sin(car.heading)
            hl, hw = car.length / 2 + 0.1, car.width / 2 + 0.05
            fx = np.array([hl, -hl, -hl, hl])
            fy = np.array([hw, hw, -hw, -hw])
            x = car.x + fx * c - fy * s
            y = car.y + fx * s + fy * c
            if crisp and (car.x - pose.x) ** 2 + (car.y - pose.y) ** 2 < 90.0 ** 2:
                reach = min(car.height * 0.6 / math.tan(light.sun_elev), 12.0)
                ax, ay = -math.cos(light.sun_az) * reach, -math.sin(light.sun_az) * reach
                self._add(out, pose, *_hull(np.concatenate([x, x + ax]),
                                            np.concatenate([y, y + ay])), level)
            self._add(out, pose, x, y, contact)

    def _tunnels(self, out, pose, s_cam: float, light: Light) -> None:
        scene = self.scene
        lamp = int(min(LIT, LIT * TUNNEL_LEVEL / max(light.ground_level, 1e-3)))
        # under a bridge the sky still lights the road from both sides: a deep shadow
        bridge = int(LIT * min(1.0, 0.6 * light.shadow_ratio + 0.05))
        for tunnel in scene.tunnels:
            value = lamp if tunnel.kind == "tunnel" else bridge
            if tunnel.s1 < s_cam - 5.0 or tunnel.s0 > s_cam + 320.0:
                continue
            s0, s1 = max(tunnel.s0, s_cam + 1.0), tunnel.s1
            if s1 <= s0:
                continue
            ss = np.linspace(s0, s1, max(2, int((s1 - s0) / 10.0) + 1))
            right = scene.outer_right - 3.0
            left = scene.outer_left + 3.0
            xr, yr = scene.road.to_world(ss, np.full_like(ss, right))
            xl, yl = scene.road.to_world(ss[::-1], np.full_like(ss, left))
            self._add(out, pose, np.concatenate([xr, xl]), np.concatenate([yr, yl]), value)


def _hull(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of a few ground points in metres (cv2.convexHull takes float32 points)."""
    ox, oy = float(x.mean()), float(y.mean())  # keep float32 precise far from the origin
    pts = np.stack([x - ox, y - oy], 1).astype(np.float32)
    hull = cv2.convexHull(pts)[:, 0, :].astype(np.float64)
    return hull[:, 0] + ox, hull[:, 1] + oy
