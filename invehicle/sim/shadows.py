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

from .arrays import linspace
from .ground import LIT
from .lighting import Light
from .project import CameraPose, PinholeCamera
from .scene import Scene
from .traffic import CarView

__all__ = ["ShadowCaster", "TUNNEL_LEVEL"]

TUNNEL_LEVEL = 0.16  # artificial light in a tunnel, fraction of full daylight
_MAX_REACH_M = 40.0
_CIRCLE = np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False)
_FWD_SIGNS = np.array([1.0, -1.0, -1.0, 1.0])  # a car's footprint corners, forward and left
_LEFT_SIGNS = np.array([1.0, 1.0, -1.0, -1.0])
_NEXT = np.array([1, 2, 3, 0])  # a footprint's next corner
_TREE_CHUNK = 64  # tree shadows are built under a new light by chunks of this many trees


class ShadowCaster:
    """Builds the projected shadow polygons of one frame, grouped by light-mask value.

    Trees, poles and houses do not move, so their ground shadows depend only on the light:
    their world polygons are built once per light (:class:`_StaticShadows`) and each frame
    only projects those in its window. The values computed are the very ones a per-frame
    build would give (the same element-wise arithmetic), so the frames stay byte-identical.
    """

    def __init__(self, cam: PinholeCamera, scene: Scene) -> None:
        self.cam, self.scene = cam, scene
        self._static: _StaticShadows | None = None

    def polygons(self, pose: CameraPose, s_cam: float, light: Light,
                 cars: list[CarView]) -> list[tuple[np.ndarray, int]]:
        """(projected polygon, mask value) pairs in image coordinates."""
        return [(poly, value) for value, polys in
                self.by_level(pose, s_cam, light, cars).items() for poly in polys]

    def by_level(self, pose: CameraPose, s_cam: float, light: Light, cars: list[CarView],
                 shift_v: int = 0) -> dict[int, list[np.ndarray]]:
        """{mask value: polygons, in drawing order}; ``shift_v`` is subtracted from every
        fixed-point v (the light mask starts at the ground row)."""
        out: dict[int, list[np.ndarray]] = {}
        crisp = light.sun > 0.15 and light.sun_elev > 0.03
        level = int(LIT * light.shadow_ratio) if crisp else LIT
        # (mask value, x, y, ordered) of every polygon set, all projected in one step
        sets: list[tuple[int, np.ndarray, np.ndarray, bool]] = []
        if crisp:
            static = self._static
            if static is None or static.light != light:
                static = self._static = _StaticShadows(self.scene, light)
            self._trees(sets, s_cam, static, level)
            self._poles(sets, s_cam, static, level)
            self._houses(sets, s_cam, static, level)
        self._cars(sets, pose, cars, light, level, crisp)
        if sets:
            projected = self.cam.ground_polygon_sets(
                pose, [(x, y, ordered) for _, x, y, ordered in sets], shift_v=shift_v)
            for (value, _, _, _), polys in zip(sets, projected, strict=True):
                self._emit(out, polys, value)
        self._tunnels(out, pose, s_cam, light, shift_v)
        return out

    @staticmethod
    def _emit(out: dict[int, list[np.ndarray]], polys: list[np.ndarray], value: int) -> None:
        if polys:
            out.setdefault(value, []).extend(polys)

    def _trees(self, sets, s_cam, static: _StaticShadows, level: int) -> None:
        win = self.scene.trees.window(s_cam - 20.0, s_cam + 75.0)
        if win.start == win.stop:
            return
        static.ensure_trees(win.start, win.stop)
        keep = np.nonzero(static.tree_near[win])[0]
        if not len(keep):
            return
        keep += win.start
        # rows are (blob, tree): the three blobs of every kept tree, then the trunks
        bx = static.blob_x[:, keep].reshape(-1, _CIRCLE.size)
        by = static.blob_y[:, keep].reshape(-1, _CIRCLE.size)
        sets.append((level, bx, by, False))
        sets.append((level, static.trunk_x[keep], static.trunk_y[keep], False))

    def _poles(self, sets, s_cam, static: _StaticShadows, level: int) -> None:
        win = self.scene.poles.window(s_cam - 20.0, s_cam + 90.0)
        if win.start == win.stop:
            return
        sets.append((level, static.pole_x[win], static.pole_y[win], True))

    def _houses(self, sets, s_cam, static: _StaticShadows, level: int) -> None:
        win = self.scene.houses.window(s_cam - 30.0, s_cam + 100.0)
        if win.start == win.stop:
            return
        a, b = win.start, win.stop
        sx = np.concatenate([static.house_x[a:b], static.prism_x[4 * a:4 * b]])
        sy = np.concatenate([static.house_y[a:b], static.prism_y[4 * a:4 * b]])
        sets.append((level, sx, sy, False))

    def _cars(self, sets, pose, cars: list[CarView], light: Light, level: int,
              crisp: bool) -> None:
        if not cars:
            return
        cols = np.array([(c.heading, c.x, c.y, c.length / 2 + 0.1, c.width / 2 + 0.05)
                         for c in cars]).T[:, :, None]
        heading, cx, cy, hl, hw = cols
        fx, fy = hl * _FWD_SIGNS, hw * _LEFT_SIGNS
        cos, sin = np.cos(heading), np.sin(heading)
        x = cx + fx * cos - fy * sin
        y = cy + fx * sin + fy * cos
        if crisp:
            near = (cx[:, 0] - pose.x) ** 2 + (cy[:, 0] - pose.y) ** 2 < 90.0 ** 2
            if near.any():
                height = np.array([c.height for c in cars])[near]
                reach = np.minimum(height * 0.6 / math.tan(light.sun_elev), 12.0)
                sx, sy = _prism_shadow(x[near], y[near], -math.cos(light.sun_az) * reach,
                                       -math.sin(light.sun_az) * reach)
                sets.append((level, sx, sy, False))
        contact = int(LIT * 0.35)  # contact shadows, in one step
        sets.append((contact, x, y, False))

    def _tunnels(self, out, pose, s_cam: float, light: Light, shift_v: int) -> None:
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
            ss = linspace(s0, s1, max(2, int((s1 - s0) / 10.0) + 1))
            right = scene.outer_right - 3.0
            left = scene.outer_left + 3.0
            xr, yr = scene.geometry.to_world(ss, np.full_like(ss, right))
            xl, yl = scene.geometry.to_world(ss[::-1], np.full_like(ss, left))
            poly = self.cam.polygon(pose, np.concatenate([xr, xl]), np.concatenate([yr, yl]),
                                    0.0)
            if poly is not None:
                if shift_v:
                    poly[:, 1] -= shift_v
                self._emit(out, [poly], value)


class _StaticShadows:
    """World ground polygons of every tree, pole and house shadow of a scene under one light
    (rebuilt when the light changes, every few seconds of drive)."""

    def __init__(self, scene: Scene, light: Light) -> None:
        self.light = light
        reach = min(1.0 / math.tan(light.sun_elev), _MAX_REACH_M / 6.0)
        ax, ay = -math.cos(light.sun_az), -math.sin(light.sun_az)
        self._tree_args = (scene, light, reach, ax, ay)
        n = len(scene.trees)
        self.tree_near = np.empty(n, bool)
        self.blob_x, self.blob_y = np.empty((3, n, _CIRCLE.size)), np.empty((3, n, _CIRCLE.size))
        self.trunk_x, self.trunk_y = np.empty((n, 4)), np.empty((n, 4))
        self._tree_chunks = np.zeros((n + _TREE_CHUNK - 1) // _TREE_CHUNK, bool)
        self._build_poles(scene, reach, ax, ay)
        self._build_houses(scene, reach, ax, ay)

    def ensure_trees(self, a: int, b: int) -> None:
        """Build the shadows of trees ``a..b`` if not yet done under this light. A scene has
        hundreds to thousands of trees and a frame sees a few dozen: building them by chunks
        of :data:`_TREE_CHUNK` as they come into view keeps a light change from costing the
        whole scene's trees in one frame (the chunk's rows are the very numbers a build of
        all trees gives: the arithmetic is element-wise per tree)."""
        for c in range(a // _TREE_CHUNK, (b + _TREE_CHUNK - 1) // _TREE_CHUNK):
            if not self._tree_chunks[c]:
                self._build_trees(slice(c * _TREE_CHUNK, (c + 1) * _TREE_CHUNK),
                                  *self._tree_args)
                self._tree_chunks[c] = True

    def _build_trees(self, rows: slice, scene: Scene, light: Light, reach: float, ax: float,
                     ay: float) -> None:
        t = scene.trees
        stretch = min(1.0 / max(math.sin(light.sun_elev), 0.1), 4.0)
        r, z = t["crown_r"][rows], t["crown_z"][rows]
        shift = np.minimum(z * reach, _MAX_REACH_M)
        # only shadows that can reach the road or its verges are worth drawing
        h = scene.geometry.sample(t["s"][rows])[2]
        across = shift * (-np.sin(h) * ax + np.cos(h) * ay)  # towards +d
        d_shadow = t["d"][rows] + across
        self.tree_near[rows] = (d_shadow - r * stretch < scene.outer_left + 4.0) & (
            d_shadow + r * stretch > scene.outer_right - 4.0)
        r, shift = r[:, None], shift[:, None]
        fx, fy = t["x"][rows][:, None], t["y"][rows][:, None]
        cx, cy = fx + ax * shift, fy + ay * shift
        # a crown's shadow is three overlapping blobs (seeded by the tree's shade value)
        jitter = t["shade"][rows][:, None]
        for k, (da, db, scale) in enumerate(((0.0, 0.0, 1.0), (0.45, 0.35, 0.7),
                                              (-0.4, -0.4, 0.65))):
            sa = da * r * stretch * (0.5 + jitter)
            sb = db * r * (1.5 - jitter) * (1 if k % 2 else -1)
            a = np.cos(_CIRCLE)[None, :] * r * stretch * scale + sa  # along the sun direction
            b = np.sin(_CIRCLE)[None, :] * r * scale + sb
            self.blob_x[k, rows] = cx + a * ax - b * ay  # (blob, tree, vertex)
            self.blob_y[k, rows] = cy + a * ay + b * ax
        w = 0.15  # the trunk's thin shadow from its foot to the crown's
        self.trunk_x[rows] = np.concatenate([fx - ay * w, cx - ay * w, cx + ay * w,
                                             fx + ay * w], axis=1)
        self.trunk_y[rows] = np.concatenate([fy + ax * w, cy + ax * w, cy - ax * w,
                                             fy - ax * w], axis=1)

    def _build_poles(self, scene: Scene, reach: float, ax: float, ay: float) -> None:
        p = scene.poles
        x, y = p["x"], p["y"]
        length = np.minimum(p["height"] * reach, _MAX_REACH_M)
        ex, ey = x + ax * length, y + ay * length
        w = 0.13
        self.pole_x = np.stack([x - ay * w, ex - ay * w, ex + ay * w, x + ay * w], axis=1)
        self.pole_y = np.stack([y + ax * w, ey + ax * w, ey - ax * w, y - ax * w], axis=1)

    def _build_houses(self, scene: Scene, reach: float, ax: float, ay: float) -> None:
        h = scene.houses
        s, d = h["s"], h["d"]
        hw, hd = h["width"][:, None] / 2, h["depth"][:, None] / 2
        side = np.where(d > 0, 1.0, -1.0)[:, None]
        ss = s[:, None] + hw * np.array([-1.0, 1.0, 1.0, -1.0])
        dd = d[:, None] + side * hd * np.array([-1.0, -1.0, 1.0, 1.0])
        x, y = scene.geometry.to_world(ss, dd)  # footprints
        shift = np.minimum(h["height"] * reach, _MAX_REACH_M)
        sx, sy = _prism_shadow(x, y, ax * shift, ay * shift)
        n = len(s)
        self.house_x, self.house_y = sx[:n], sy[:n]
        self.prism_x, self.prism_y = sx[n:], sy[n:]


def _prism_shadow(x: np.ndarray, y: np.ndarray, tx: np.ndarray,
                  ty: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ground shadow of upright prisms with footprints (n, 4), cast by (tx, ty) each: the
    footprint and the parallelogram each edge sweeps (their union is the shadow; overlaps do
    not matter in a light mask). Returns (5n, 4) polygon corners."""
    tx, ty = np.asarray(tx, float).reshape(-1, 1), np.asarray(ty, float).reshape(-1, 1)
    return _sweep(x, tx), _sweep(y, ty)


def _sweep(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """One coordinate of :func:`_prism_shadow`: the footprints, then per edge (corner k to
    k + 1) the corners k, k + 1, k + 1 + t, k + t; filled in place (np.roll and np.stack
    cost more than the arithmetic here)."""
    n = len(x)
    nxt = x[:, _NEXT]
    out = np.empty((n + 4 * n, 4))
    out[:n] = x
    quads = out[n:].reshape(n, 4, 4)
    quads[:, :, 0] = x
    quads[:, :, 1] = nxt
    quads[:, :, 2] = nxt + t
    quads[:, :, 3] = x + t
    return out
