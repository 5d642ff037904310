"""Tunnels and underpasses: the lit interior (walls, ceiling, lamps) and the portal.

The interior is drawn as strips along the road from the camera (or the entrance) to the exit,
so from outside the opening shows dark walls converging on a bright exit, and from inside the
walls frame the exit; the same code serves both. The portal (a hillside with a concrete face,
or a bridge deck on abutments) is a separate draw call at the entrance's depth, so vehicles in
the tunnel sit between the two in the painter's order.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .lighting import Light, lit
from .project import CameraPose, PinholeCamera
from .props import Drawable
from .scene import Scene, Tunnel
from .shadows import TUNNEL_LEVEL

__all__ = ["StructurePainter"]

_S = PinholeCamera.SHIFT
_REACH_M = 320.0
_RAMPS: dict[int, np.ndarray] = {}  # station spacing along a tunnel, per station count


def _ramp(n: int) -> np.ndarray:
    """``np.linspace(0, 1, n) ** 1.6``, kept per ``n`` (2..40): stations closer together
    near the camera. Read only."""
    ramp = _RAMPS.get(n)
    if ramp is None:
        ramp = _RAMPS[n] = np.linspace(0.0, 1.0, n) ** 1.6
    return ramp


class StructurePainter:
    def __init__(self, cam: PinholeCamera, scene: Scene) -> None:
        self.cam, self.scene = cam, scene
        lay = scene.layout
        self.wall_r = lay.right_edge - lay.shoulder_m - 1.0
        self.wall_l = lay.left_edge + lay.shoulder_m + 1.0

    def collect(self, pose: CameraPose, s_cam: float, light: Light,
                haze_m: float) -> list[Drawable]:
        out: list[Drawable] = []
        for tunnel in self.scene.tunnels:
            if tunnel.s1 < s_cam or tunnel.s0 > s_cam + _REACH_M:
                continue
            exit_z = self._depth(pose, tunnel.s1)
            out.append((exit_z, self._interior_fn(pose, s_cam, tunnel, light)))
            if s_cam < tunnel.s0:
                entry_z = self._depth(pose, tunnel.s0)
                out.append((entry_z, self._portal_fn(pose, tunnel, light, entry_z, haze_m)))
        return out

    def _depth(self, pose: CameraPose, s: float) -> float:
        x, y, _ = self.scene.geometry.sample(s)
        _, _, zc = self.cam.to_camera(pose, np.atleast_1d(x), np.atleast_1d(y), 0.0)
        return float(zc[0])

    # --- interior --------------------------------------------------------------------------
    def _interior_fn(self, pose: CameraPose, s_cam: float, tunnel: Tunnel, light: Light):
        a = max(tunnel.s0, s_cam + 1.0)
        b = min(tunnel.s1, s_cam + _REACH_M)
        n = max(2, min(40, int((b - a) / 6.0) + 2))
        ss = a + (b - a) * _ramp(n)
        h = tunnel.height_m
        wr, wl = self.wall_r, self.wall_l
        # cross-section from the right floor edge over the ceiling to the left floor edge
        profile = [(wr, 0.0), (wr, h - 1.2), (wr + 1.4, h), (wl - 1.4, h), (wl, h - 1.2),
                   (wl, 0.0)]
        # lamp light on a tunnel's walls (a little more than on its road); daylight bouncing
        # in from both ends under a bridge
        level = TUNNEL_LEVEL * 1.3 if tunnel.kind == "tunnel" else 0.55 * light.ambient
        wall = lit((165, 168, 165), level, light)
        tiles = lit((200, 210, 210), level * 1.15, light)
        ceiling = lit((100, 100, 100), level * 0.55, light)
        colours = [wall, ceiling, ceiling, ceiling, wall]
        lamp = (120, 215, 255) if tunnel.kind == "tunnel" else None
        cap = b < tunnel.s1  # the exit is beyond view: close the tube

        strips = [(profile[k], profile[k + 1], colours[k]) for k in range(len(profile) - 1)]
        strips += [((wr + 0.02, 0.4), (wr + 0.02, 2.6), tiles),
                   ((wl - 0.02, 0.4), (wl - 0.02, 2.6), tiles)]

        def draw(img: np.ndarray) -> None:
            self._strips(img, pose, ss, strips)
            if cap:
                self._cap(img, pose, b, profile, ceiling)
            if lamp is not None:
                self._lamps(img, pose, a, b, h, lamp)
        return draw

    def _strips(self, img, pose, ss: np.ndarray, strips) -> None:
        """:meth:`_strip` for several strips along the same stations, projected together
        (each strip's polygon and drawing order as one call each would give)."""
        road, n = self.scene.geometry, len(ss)
        rev = ss[::-1]
        s_all = np.concatenate([np.concatenate([ss, rev]) for _ in strips])
        d_all = np.concatenate([np.concatenate([np.full(n, p0[0]), np.full(n, p1[0])])
                                for p0, p1, _ in strips])
        z_all = np.concatenate([np.concatenate([np.full(n, p0[1]), np.full(n, p1[1])])
                                for p0, p1, _ in strips])
        x, y = road.to_world(s_all, d_all)
        k = len(strips)
        polys = self.cam.polygons(pose, x.reshape(k, 2 * n), y.reshape(k, 2 * n),
                                  z_all.reshape(k, 2 * n), ordered=True)
        if len(polys) == k:
            for poly, (_, _, colour) in zip(polys, strips, strict=True):
                cv2.fillPoly(img, [poly], colour, cv2.LINE_AA, _S)
            return
        for p0, p1, colour in strips:  # one is wholly behind the camera: one by one
            self._strip(img, pose, ss, p0, p1, colour)

    def _strip(self, img, pose, ss: np.ndarray, p0: tuple[float, float],
               p1: tuple[float, float], colour) -> None:
        road = self.scene.geometry
        x0, y0 = road.to_world(ss, np.full_like(ss, p0[0]))
        x1, y1 = road.to_world(ss[::-1], np.full_like(ss, p1[0]))
        poly = self.cam.polygon(pose, np.concatenate([x0, x1]), np.concatenate([y0, y1]),
                                np.concatenate([np.full(len(ss), p0[1]), np.full(len(ss), p1[1])]))
        if poly is not None:
            cv2.fillPoly(img, [poly], colour, cv2.LINE_AA, _S)

    def _cap(self, img, pose, s: float, profile, colour) -> None:
        d = np.array([p[0] for p in profile])
        z = np.array([p[1] for p in profile])
        x, y = self.scene.geometry.to_world(np.full(len(d), s), d)
        poly = self.cam.polygon(pose, x, y, z)
        if poly is not None:
            cv2.fillPoly(img, [poly], colour, cv2.LINE_AA, _S)

    def _lamps(self, img, pose, a: float, b: float, h: float, colour) -> None:
        road, cam = self.scene.geometry, self.cam
        first = math.ceil(a / 12.0) * 12.0
        stations = np.arange(first, b, 12.0)
        if not len(stations):
            return
        # every lamp (station, then right and left wall) projected in one step, in order
        ss = np.repeat(stations, 2)[:, None] + np.array([-0.8, 0.8, 0.8, -0.8])
        sides = np.tile(np.array([self.wall_r + 1.9, self.wall_l - 1.9]), len(stations))
        dd = sides[:, None] + np.array([-0.15, -0.15, 0.15, 0.15])
        x, y = road.to_world(ss, dd)
        for poly in cam.polygons(pose, x, y, h - 0.05, ordered=True):
            cv2.fillConvexPoly(img, poly, colour, cv2.LINE_AA, _S)

    # --- portal ----------------------------------------------------------------------------
    def _portal_fn(self, pose: CameraPose, tunnel: Tunnel, light: Light, z: float,
                   haze_m: float):
        haze = 1.0 - math.exp(-max(z, 0.0) / haze_m)
        face = lit(tunnel.face, light.ambient + light.sun * 0.45, light, haze)
        s, h = tunnel.s0, tunnel.height_m
        wr, wl = self.wall_r, self.wall_l
        opening = [(wr, 0.0), (wr, h - 1.2), (wr + 1.4, h), (wl - 1.4, h), (wl, h - 1.2),
                   (wl, 0.0)]
        if tunnel.kind == "tunnel":
            hill = [(wr - 60.0, 0.0), (wr - 40.0, 9.0), (wr - 12.0, 17.0), (0.0, 21.0),
                    (wl + 15.0, 18.0), (wl + 45.0, 10.0), (wl + 60.0, 0.0)]
            face_outline = [(wr - 3.0, 0.0), (wr - 3.0, h + 2.0), (wl + 3.0, h + 2.0),
                            (wl + 3.0, 0.0)]
            earth = lit((60, 95, 80), light.ambient + light.sun * 0.35, light, haze)
            parts = [(hill, earth), (face_outline, face)]
        else:
            deck = [(wr - 45.0, h), (wr - 45.0, h + 1.5), (wl + 45.0, h + 1.5), (wl + 45.0, h)]
            abut_r = [(wr - 12.0, 0.0), (wr - 12.0, h), (wr, h), (wr, 0.0)]
            abut_l = [(wl, 0.0), (wl, h), (wl + 12.0, h), (wl + 12.0, 0.0)]
            rail = lit((150, 150, 150), light.ambient + light.sun * 0.4, light, haze)
            parts = [(abut_r, face), (abut_l, face), (deck, face),
                     ([(wr - 45.0, h + 1.5), (wr - 45.0, h + 2.3), (wl + 45.0, h + 2.3),
                       (wl + 45.0, h + 1.5)], rail)]
            opening = []

        def draw(img: np.ndarray) -> None:
            hole = self._outline(pose, s, opening) if opening else None
            for outline, colour in parts:
                poly = self._outline(pose, s, outline)
                if poly is None:
                    continue
                contours = [poly] if hole is None else [poly, hole]
                cv2.fillPoly(img, contours, colour, cv2.LINE_AA, _S)
        return draw

    def _outline(self, pose: CameraPose, s: float, pts: list[tuple[float, float]]):
        d = np.array([p[0] for p in pts])
        z = np.array([p[1] for p in pts])
        x, y = self.scene.geometry.to_world(np.full(len(d), s), d)
        return self.cam.polygon(pose, x, y, z)
