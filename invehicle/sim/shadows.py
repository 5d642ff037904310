"""Shadows on the road plane: trees, poles, houses, vehicles, bridges and tunnels.

Each caster's shadow is a ground polygon in world coordinates, cast away from the sun by its
height times cot(sun elevation) (capped, so a setting sun does not throw a tree's shadow across
the whole county); the ground painter projects them into its light mask. Under an overcast sky
or at dusk the sun is too weak for crisp shadows and only the contact shadow under vehicles and
the darkness of tunnels remain.
"""

from __future__ import annotations

import math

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
        win = t.window(s_cam - 20.0, s_cam + 75.0)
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
        win = h.window(s_cam - 30.0, s_cam + 100.0)
        if win.start == win.stop:
            return
        s, d = h["s"][win], h["d"][win]
        hw, hd = h["width"][win][:, None] / 2, h["depth"][win][:, None] / 2
        side = np.where(d > 0, 1.0, -1.0)[:, None]
        ss = s[:, None] + hw * np.array([-1.0, 1.0, 1.0, -1.0])
        dd = d[:, None] + side * hd * np.array([-1.0, -1.0, 1.0, 1.0])
        x, y = self.scene.road.to_world(ss, dd)  # footprints, all houses at once
        shift = np.minimum(h["height"][win] * reach, _MAX_REACH_M)
        sx, sy = _prism_shadow(x, y, away[0] * shift, away[1] * shift)
        for poly in self.cam.polygons(pose, sx, sy, 0.0):
            out.append((poly, level))

    def _cars(self, out, pose, cars: list[CarView], light: Light, level: int,
              crisp: bool) -> None:
        if not cars:
            return
        heading = np.array([c.heading for c in cars])[:, None]
        cx, cy = np.array([c.x for c in cars])[:, None], np.array([c.y for c in cars])[:, None]
        hl = np.array([c.length / 2 + 0.1 for c in cars])[:, None]
        hw = np.array([c.width / 2 + 0.05 for c in cars])[:, None]
        fx, fy = hl * np.array([1.0, -1.0, -1.0, 1.0]), hw * np.array([1.0, 1.0, -1.0, -1.0])
        x = cx + fx * np.cos(heading) - fy * np.sin(heading)
        y = cy + fx * np.sin(heading) + fy * np.cos(heading)
        if crisp:
            near = (cx[:, 0] - pose.x) ** 2 + (cy[:, 0] - pose.y) ** 2 < 90.0 ** 2
            if near.any():
                height = np.array([c.height for c in cars])[near]
                reach = np.minimum(height * 0.6 / math.tan(light.sun_elev), 12.0)
                sx, sy = _prism_shadow(x[near], y[near], -math.cos(light.sun_az) * reach,
                                       -math.sin(light.sun_az) * reach)
                for poly in self.cam.polygons(pose, sx, sy, 0.0):
                    out.append((poly, level))
        contact = int(LIT * 0.35)
        for poly in self.cam.polygons(pose, x, y, 0.0):  # contact shadows, in one step
            out.append((poly, contact))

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


def _prism_shadow(x: np.ndarray, y: np.ndarray, tx: np.ndarray,
                  ty: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ground shadow of upright prisms with footprints (n, 4), cast by (tx, ty) each: the
    footprint and the parallelogram each edge sweeps (their union is the shadow; overlaps do
    not matter in a light mask). Returns (5n, 4) polygon corners."""
    tx, ty = np.asarray(tx, float).reshape(-1, 1), np.asarray(ty, float).reshape(-1, 1)
    nx, ny = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
    px = np.stack([x, nx, nx + tx, x + tx], axis=2).reshape(-1, 4)
    py = np.stack([y, ny, ny + ty, y + ty], axis=2).reshape(-1, 4)
    return np.concatenate([x, px]), np.concatenate([y, py])
