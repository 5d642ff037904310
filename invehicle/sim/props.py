"""Roadside props: trees, bushes, utility poles with wires, signs, houses and guard rails.

Props are billboards or convex solids: cheap to draw (a few OpenCV primitives each) and, sorted
far to near by the renderer, correctly layered. Positions of everything in view are transformed
in one vectorised step per kind; the per-prop Python work is only the drawing calls.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np

from .arrays import geomspace, linspace
from .lighting import Light, lit, lit_many
from .project import NEAR_M, CameraPose, PinholeCamera
from .scene import Scene
from .solid import draw_solids, face_normals

__all__ = ["PropPainter", "Drawable"]

Drawable = tuple[float, Callable[[np.ndarray], None]]  # (depth m, draw(img))

_S = PinholeCamera.SHIFT
_ONE = PinholeCamera.ONE
_HOUSE_WALLS = [(228, 232, 236), (170, 200, 215), (200, 185, 160), (70, 85, 150),
                (150, 160, 165), (120, 160, 190)]
_ROOFS = [(60, 60, 65), (40, 55, 95), (70, 75, 80), (45, 45, 120)]
_SIGNS = [(60, 120, 30), (235, 235, 235), (30, 190, 235), (150, 70, 20)]
_VIEW_M = 220.0
_TRUNK = np.array([45.0, 60.0, 75.0])
_LEAF, _LEAF_SHADE = np.array([35.0, 75.0, 40.0]), np.array([25.0, 45.0, 45.0])
_NEEDLE = np.array([1.0, 0.8, 0.6])
_POLE = np.array([62.0, 78.0, 92.0])
_ARM = np.array([-0.9, 0.0, 0.9])  # cross-arm: where the three wires hang, across the road
_WIRE_T = np.linspace(0.0, 1.0, 7)  # points along a wire
_WIRE_SAG = 0.9 * 4.0 * _WIRE_T * (1.0 - _WIRE_T)  # its sag (m) at those points
_POST_Z = np.array([0.0, 0.6])  # a guard-rail post's foot and top
_CULL_PX = 4.0  # margin (px) around a prop's drawn bounds before it counts as out of view


class PropPainter:
    """Collects the props in view of one frame as depth-tagged draw calls."""

    def __init__(self, cam: PinholeCamera, scene: Scene) -> None:
        self.cam, self.scene = cam, scene
        self._house_geometry: tuple | None = None  # built on first use (static per scene)
        self._house_looks: dict[int, tuple] = {}  # faces, colours, normals per house
        self._tree_table: _TreeTable | None = None  # built on first use (static per scene)
        self._pole_table: _PoleTable | None = None  # likewise

    def collect(self, pose: CameraPose, s_cam: float, light: Light,
                haze_m: float) -> list[Drawable]:
        """Draw calls for every prop in view, tagged with their depth (m)."""
        out: list[Drawable] = []
        self._trees(out, pose, s_cam, light, haze_m)
        self._bushes(out, pose, s_cam, light, haze_m)
        self._poles(out, pose, s_cam, light, haze_m)
        self._signs(out, pose, s_cam, light, haze_m)
        self._houses(out, pose, s_cam, light, haze_m)
        return out

    def _in_view(self, pose: CameraPose, kind: str, s_cam: float, near: float = -15.0,
                 far: float = _VIEW_M):
        """(props, indices, depth) of the props of ``kind`` whose foot is in view."""
        found = self._feet_in_view(pose, kind, s_cam, near, far)
        return None if found is None else found[:3]

    def _feet_in_view(self, pose: CameraPose, kind: str, s_cam: float, near: float = -15.0,
                      far: float = _VIEW_M):
        """:meth:`_in_view` plus the kept feet's camera x (right) and forward distance
        (``ahead``), which the callers reuse instead of projecting the feet again."""
        props = getattr(self.scene, kind)
        win = props.window(s_cam + near, s_cam + far)
        if win.start == win.stop:
            return None
        cam, cols = self.cam, props.cols
        # to_camera's arithmetic for ground points (z = 0), without the unused camera y:
        # zc as PinholeCamera.lift computes it (ahead cp, plus (h - 0) sp)
        dx, dy = cols["x"][win] - pose.x, cols["y"][win] - pose.y
        ahead = dx * pose.cos + dy * pose.sin
        xc = dx * pose.sin - dy * pose.cos
        zc = ahead * cam.cp
        zc += (cam.h - 0.0) * cam.sp
        u = cam.cx + cam.fx * xc / np.maximum(zc, 1e-3)
        keep = (zc > 1.0) & (u > -0.6 * cam.width) & (u < 1.6 * cam.width)
        idx = keep.nonzero()[0]
        if not len(idx):  # none in view: the callers' array work on nothing is skipped
            return None
        idx += win.start
        return props, idx, zc[keep], xc[keep], ahead[keep]

    def _stand(self, right: np.ndarray, ahead: np.ndarray,
               heights: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels u, v (n, k) and depth of points at ``heights`` (n, k) over n ground points
        whose camera x and forward distance are known: :meth:`PinholeCamera.to_camera` of
        the repeated points gives the very same numbers (every element's arithmetic is the
        same), with neither the repeat nor the repeated rotation."""
        cam = self.cam
        zc, yc = cam.lift(ahead[:, None], cam.h - heights)
        u, v = cam.to_pixels(right[:, None], yc, zc)  # (n, 1) broadcasts over the heights
        return u, v, zc

    def _column(self, pose: CameraPose, x: float, y: float, zs) -> tuple[np.ndarray, ...]:
        """Pixel u, v of points at heights ``zs`` above a ground point, and its depth."""
        xc, yc, zc = self.cam.to_camera(pose, np.full(len(zs), x), np.full(len(zs), y),
                                        np.asarray(zs, dtype=np.float64))
        u, v = self.cam.to_pixels(xc, yc, zc)
        return u, v, zc

    # --- trees and bushes ------------------------------------------------------------------
    def _trees(self, out, pose, s_cam, light: Light, haze_m: float) -> None:
        found = self._feet_in_view(pose, "trees", s_cam, far=190.0)
        if found is None:
            return
        _, idx, depth, right, ahead = found
        n = len(idx)
        table = self._tree_table
        if table is None:
            table = self._tree_table = _TreeTable(self.scene)
        conifer, r = table.conifer[idx], table.crown_r[idx]
        u, v, _ = self._stand(right, ahead, table.heights[idx])
        scale = self.cam.fx / depth
        shown = self._trees_shown(u, v, r * scale, conifer, scale)
        if shown is not None:  # trees wholly outside the image draw nothing: left out
            idx, depth, conifer, r, u, v, scale = (a[shown] for a in (idx, depth, conifer, r,
                                                                      u, v, scale))
            n = len(idx)
            if not n:
                return
        lo = light.ambient * 0.7 + light.sun * 0.25
        hi = light.ambient * 0.9 + light.sun * 0.75
        haze = 1.0 - np.exp(-depth / haze_m)
        # dark crown, bright crown and trunk in one lit_many call (rows: the same arithmetic)
        base = np.empty((3 * n, 3))
        base[:n] = base[n:2 * n] = table.green[idx]
        base[2 * n:] = _TRUNK
        level = np.repeat(np.array([lo, hi, lo]), n)
        colours = lit_many(base, level, light, np.concatenate([haze, haze, haze]))
        sun_side = -1.0 if math.sin(light.sun_az - pose.yaw) > 0 else 1.0
        shapes = _tree_shapes(u, v, r * scale, conifer, scale, sun_side)
        out.extend(zip(depth.tolist(), map(_tree_draw, shapes, colours[:n], colours[n:2 * n],
                                           colours[2 * n:]), strict=True))

    def _trees_shown(self, u: np.ndarray, v: np.ndarray, rp: np.ndarray, conifer: np.ndarray,
                     scale: np.ndarray) -> np.ndarray | None:
        """Which trees can touch the image (None: all of them), from the bounds of what
        :func:`_tree_draw` draws: the trunk (foot u0 +- w/2, rows v0..v1), the crown disc
        and its clumps (all within rp of the crown centre u0, v2: every clump's offset plus
        radius is at most one crown radius) or the conifer's triangles (tip u2, v2, base
        u0 +- rp at v1). A tree whose bounds, widened by _CULL_PX for the anti-aliased
        edges and the fixed-point rounding, miss the image draws no pixel, so leaving it
        out changes nothing; the others are computed exactly as before (row by row)."""
        cam = self.cam
        w = np.maximum(0.5, 0.35 * scale * np.where(conifer, 1.6, 1.0))  # as _tree_shapes
        reach = np.maximum(rp, w / 2)
        u0, v0, v1, u2, v2 = u[:, 0], v[:, 0], v[:, 1], u[:, 2], v[:, 2]
        m = _CULL_PX
        shown = ((np.maximum(u0 + reach, u2) > -m) & (np.minimum(u0 - reach, u2) < cam.width + m)
                 & (np.maximum(np.maximum(v0, v1), v2 + rp) > -m)
                 & (np.minimum(np.minimum(v1, v2 - rp), v0) < cam.height + m))
        return None if shown.all() else shown

    def _bushes(self, out, pose, s_cam, light: Light, haze_m: float) -> None:
        found = self._feet_in_view(pose, "bushes", s_cam, far=120.0)
        if found is None:
            return
        b, idx, depth, right, ahead = found
        cam = self.cam
        zc, yc = cam.lift(ahead, cam.h - b["r"][idx] * 0.55)  # the bush's centre
        u, v = cam.to_pixels(right, yc, zc)
        sh = b["shade"][idx][:, None]
        green = np.array([30.0, 80.0, 60.0]) + sh * np.array([30.0, 40.0, 30.0])
        colours = lit_many(green, light.ambient * 0.8 + light.sun * 0.45, light,
                           1.0 - np.exp(-depth / haze_m))
        rad = b["r"][idx] * self.cam.fx / depth
        # every bush's fixed-point centre and axes at once (as _pt/int one by one would give)
        cu, cv = np.rint(u * _ONE).astype(int).tolist(), np.rint(v * _ONE).astype(int).tolist()
        a0, a1 = (rad * _ONE).astype(int).tolist(), (rad * 0.6 * _ONE).astype(int).tolist()
        centres, axes = zip(cu, cv, strict=True), zip(a0, a1, strict=True)
        out.extend(zip(depth.tolist(), map(_bush_draw, centres, axes, colours), strict=True))

    # --- poles and wires -------------------------------------------------------------------
    def _poles(self, out, pose, s_cam, light: Light, haze_m: float) -> None:
        """Poles, cross-arms and three sagging wires to the next pole, projected together."""
        found = self._feet_in_view(pose, "poles", s_cam, near=-60.0)
        if found is None:
            return
        p, idx, depth, right, ahead = found
        cam, n = self.cam, len(idx)
        table = self._pole_table
        if table is None:
            table = self._pole_table = _PoleTable(self.scene)
        foot_top = np.zeros((n, 2))
        foot_top[:, 1] = p["height"][idx]
        u, v, _ = self._stand(right, ahead, foot_top)
        wired = table.wired[idx]
        wxc, wyc, wzc = cam.to_camera(pose, table.wire_x[idx], table.wire_y[idx],
                                      table.wire_z[idx])
        wpix = cam.to_fixed(wxc, wyc, wzc)
        wok = wzc > NEAR_M * 3
        haze = 1.0 - np.exp(-depth / haze_m)
        colours = lit_many(np.broadcast_to(_POLE, (n, 3)),
                           light.ambient * 0.8 + light.sun * 0.3, light, haze)
        wire_c = lit((40, 40, 40), light.ambient, light, 0.3)
        w = np.maximum(0.6, 0.26 * cam.fx / depth)
        rect = _rounded([u[:, 0] - w / 2, v[:, 0], u[:, 0] + w / 2, v[:, 1]]).tolist()
        arm_w = np.maximum(1, (w * 0.6).astype(int)).tolist()
        wok_n = wok.sum(axis=2)
        wired_l, arm_ok = wired.tolist(), wok[:, :, 0].all(axis=1).tolist()
        for k, depth_k in enumerate(depth.tolist()):
            wires = [wpix[k, j][wok[k, j]] for j in range(3)
                     if wired_l[k] and wok_n[k, j] >= 2] if wired_l[k] else []
            arm_px = wpix[k, :, 0].tolist() if arm_ok[k] else None
            out.append((depth_k, _pole_draw(rect[k], arm_w[k], arm_px, wires, colours[k],
                                            wire_c)))

    # --- signs -----------------------------------------------------------------------------
    def _signs(self, out, pose, s_cam, light: Light, haze_m: float) -> None:
        found = self._in_view(pose, "signs", s_cam, far=160.0)
        if found is None:
            return
        g, idx, depth = found
        for i, z in zip(idx, depth, strict=True):
            out.append((float(z), self._sign_fn(pose, g, int(i), float(z), light, haze_m)))

    def _sign_fn(self, pose, g, i: int, z: float, light: Light, haze_m: float):
        cam, road = self.cam, self.scene.geometry
        haze = 1.0 - math.exp(-z / haze_m)
        kind = int(g["colour"][i])
        level = light.ambient + light.sun * 0.5
        plate = lit(_SIGNS[kind], level * 1.1, light, haze)
        post = lit((150, 150, 150), level, light, haze)
        s, d, w, h, ph = (g[k][i] for k in ("s", "d", "w", "h", "post_h"))
        u, v, _ = self._column(pose, g["x"][i], g["y"][i], [0.0, ph])
        lat = np.array([-w / 2, w / 2, w / 2, -w / 2])
        hz = np.array([ph, ph, ph + h, ph + h])
        if kind == 2:  # yellow warning diamond
            lat = np.array([0.0, w / 2, 0.0, -w / 2])
            hz = np.array([ph, ph + h / 2, ph + h, ph + h / 2])
        px, py = road.to_world(np.full(4, s), d + lat)
        poly = cam.polygon(pose, px, py, hz)
        pw = max(0.5, 0.08 * cam.fx / z)

        def draw(img: np.ndarray) -> None:
            cv2.rectangle(img, _pt(u[0] - pw, v[0]), _pt(u[0] + pw, v[1]), post, -1,
                          cv2.LINE_8, _S)
            if poly is not None:
                cv2.fillConvexPoly(img, poly, plate, cv2.LINE_AA, _S)
                if kind == 1:  # black lettering rows on a white plate
                    c = poly.mean(axis=0)
                    cv2.polylines(img, [((poly - c) * 0.6 + c).astype(np.int32)], True,
                                  lit((30, 30, 30), level, light, haze), 1, cv2.LINE_AA, _S)
        return draw

    # --- houses ----------------------------------------------------------------------------
    def _houses(self, out, pose, s_cam, light: Light, haze_m: float) -> None:
        """Houses in view: their vertices, the facing test of their faces and the front
        windows of those nearer than 90 m are projected or computed for all of them in one
        step each (element-wise, and each face's sum over its three products as house by
        house), then one draw call per house."""
        found = self._in_view(pose, "houses", s_cam, near=-25.0)
        if found is None:
            return
        _, idx, depth = found
        if self._house_geometry is None:
            self._house_geometry = _house_geometry(self.scene)
        verts, windows, sides = self._house_geometry
        cam, n = self.cam, len(idx)
        flat = verts[idx].reshape(-1, 3)  # every house in view projected in one step
        xc, yc, zc = cam.to_camera(pose, flat[:, 0], flat[:, 1], flat[:, 2])
        pix = cam.to_fixed(xc, yc, zc)
        pix, front = pix.reshape(n, 10, 2), (zc >= NEAR_M).reshape(n, 10)
        idx_l, depth_l = idx.tolist(), depth.tolist()
        looks = [self._house_look(i, verts, sides) for i in idx_l]
        p0 = np.stack([look[2][0] for look in looks])
        normal = np.stack([look[2][1] for look in looks])
        facing = (((p0 - np.array([pose.x, pose.y, cam.h])) * normal).sum(axis=2) < 0.0).tolist()
        glass = self._windows(pose, [windows[i] if z < 90.0 else None  # a few pixels beyond
                                     for i, z in zip(idx_l, depth_l, strict=True)])
        for k, (i, z) in enumerate(zip(idx_l, depth_l, strict=True)):
            faces, colours, normals = looks[k]
            out.append((z + 4.0, self._house_fn(
                pose, verts[i], (pix[k], front[k]), faces, colours, glass[k],
                1.0 - math.exp(-z / haze_m), light, normals, facing[k])))

    def _house_look(self, i: int, verts: np.ndarray, sides: np.ndarray):
        """House ``i``'s faces, face colours and face normals: houses do not move, so these
        are kept once made."""
        look = self._house_looks.get(i)
        if look is None:
            hs = self.scene.houses
            wall = _HOUSE_WALLS[int(hs["colour"][i] * len(_HOUSE_WALLS)) % len(_HOUSE_WALLS)]
            roof = _ROOFS[int(hs["roof"][i] * len(_ROOFS)) % len(_ROOFS)]
            faces = _HOUSE_FACES[sides[i] > 0]
            colours = {"front": wall, "back": wall, "end0": wall, "end1": wall,
                       "roof_f": roof, "roof_b": roof}
            look = self._house_looks[i] = (faces, colours, face_normals(verts[i], faces))
        return look

    def _windows(self, pose, windows: list[np.ndarray | None]) -> list:
        """Per house, its windows (n, 4, 3) as :meth:`PinholeCamera.polygons` would give
        them, projected for all houses together where every corner is in front of the near
        plane (the common case: the polygons in their order); the world corners where some
        are not (drawn through ``polygons`` itself then); None for no windows."""
        have = [w for w in windows if w is not None]
        if not have:
            return windows
        cam = self.cam
        allw = np.concatenate(have)
        xc, yc, zc = cam.to_camera(pose, allw[..., 0], allw[..., 1], allw[..., 2])
        pix = cam.to_fixed(xc, yc, zc)
        ok = (zc.min(axis=1) >= NEAR_M).tolist()
        out: list = []
        at = 0
        for w in windows:
            if w is None:
                out.append(None)
                continue
            m = len(w)
            out.append(list(pix[at:at + m]) if all(ok[at:at + m]) else w)
            at += m
        return out

    def _house_fn(self, pose, verts, projected, faces, colours, windows, haze: float,
                  light: Light, normals, facing: list[bool]):
        def draw(img: np.ndarray) -> None:
            # walls are listed before the roof, so the roof is drawn over them
            shown = draw_solids(img, self.cam, pose, [(verts, faces, colours)], light, haze,
                                projected=projected, normals=[normals], facing=[facing])[0]
            if windows is not None and "front" in shown:
                glass = lit((70, 60, 50), light.ambient * 1.2, light, haze)
                polys = windows if type(windows) is list else self.cam.polygons(
                    pose, windows[..., 0], windows[..., 1], windows[..., 2])
                for poly in polys:
                    cv2.fillConvexPoly(img, poly, glass, cv2.LINE_AA, _S)
        return draw

    # --- guard rails (drawn before the other props: they hug the road) ----------------------
    def draw_guardrails(self, img: np.ndarray, pose: CameraPose, s_cam: float, light: Light,
                        haze_m: float) -> None:
        lay = self.scene.layout
        for s0, s1, side in self.scene.guardrails:
            a, b = max(s0, s_cam + 1.5), min(s1, s_cam + 160.0)
            if b <= a:
                continue
            d = (lay.right_edge - lay.shoulder_m - 0.4) if side < 0 else (
                lay.left_edge + lay.shoulder_m + 0.4)
            mid = min(b, a + 20.0)
            ss = np.concatenate([linspace(a, mid, 8), geomspace(mid + 1.0, b + 1.0, 16) - 1.0])
            x, y = self.scene.geometry.to_world(ss, np.full_like(ss, d))
            level = light.ambient + light.sun * 0.4
            colour = lit((175, 180, 182), level, light, 1.0 - math.exp(-60.0 / haze_m))
            # the rail's stations are rotated into the camera frame once; the rail (0.55 m to
            # 0.85 m) and the posts (0 to 0.6 m) are points at heights over them
            dx, dy = x - pose.x, y - pose.y
            ahead = dx * pose.cos + dy * pose.sin
            right = dx * pose.sin - dy * pose.cos
            lo = self._rail(pose, x, y, right, ahead)
            if lo is not None:
                cv2.fillPoly(img, [lo], colour, cv2.LINE_AA, _S)
            post = lit((90, 95, 100), level, light, 0.2)
            near = ss < s_cam + 30.0  # posts farther away are about a pixel: the rail shows
            self._posts(img, right[near], ahead[near], post)

    def _rail(self, pose: CameraPose, x: np.ndarray, y: np.ndarray, right: np.ndarray,
              ahead: np.ndarray) -> np.ndarray | None:
        """The rail band's fixed-point polygon: the lower edge out, the upper edge back, as
        :meth:`PinholeCamera.polygon` of those points gives it (that call itself where the
        band reaches behind the near plane and is clipped)."""
        cam = self.cam
        zc_lo, yc_lo = cam.lift(ahead, cam.h - 0.55)
        zc_hi, yc_hi = cam.lift(ahead, cam.h - 0.85)
        zc = np.concatenate([zc_lo, zc_hi[::-1]])
        if zc.min() < NEAR_M:
            return cam.polygon(pose, np.concatenate([x, x[::-1]]), np.concatenate([y, y[::-1]]),
                               np.concatenate([np.full(len(x), 0.55), np.full(len(x), 0.85)]))
        return cam.to_fixed(np.concatenate([right, right[::-1]]),
                            np.concatenate([yc_lo, yc_hi[::-1]]), zc)

    def _posts(self, img: np.ndarray, right: np.ndarray, ahead: np.ndarray, colour) -> None:
        """Posts (foot to 0.6 m) at the near stations; one polylines call per line width."""
        cam = self.cam
        zc, yc = cam.lift(ahead[:, None], cam.h - _POST_Z)
        ok = zc.min(axis=1) > 1.0
        u, v = cam.to_pixels(right[:, None][ok], yc[ok], zc[ok])
        pts = cam.fixed_grid(u, v)
        width = np.maximum(1, (0.12 * cam.fx / zc[ok, 0]).astype(int))
        for w in sorted(set(width.tolist())):  # np.unique's values, without its overhead
            cv2.polylines(img, list(pts[width == w]), False, colour, w, cv2.LINE_8, _S)


class _TreeTable:
    """What the tree layer reads of every tree that does not change: trees do not move, so
    their columns, the heights of foot, trunk top and crown (or conifer tip) and their
    foliage colour are computed once per scene (the same element-wise arithmetic as per
    frame on the trees in view), and a frame takes the rows of the trees it sees."""

    def __init__(self, scene: Scene) -> None:
        t = scene.trees
        self.conifer = t["conifer"] > 0.5
        self.crown_r = t["crown_r"]
        self.heights = np.zeros((len(t), 3))
        self.heights[:, 1] = t["trunk_h"]
        self.heights[:, 2] = t["crown_z"]
        self.heights[self.conifer, 2] *= 1.55  # a conifer's tip
        self.green = _LEAF + t["shade"][:, None] * _LEAF_SHADE
        self.green[self.conifer] *= _NEEDLE  # conifers are darker and bluer


# counter-clockwise from outside for a house left of the road (d > 0); mirrored on the right.
# Vertices: ground near-left, far-left, far-right, near-right (near = the road side), the same
# at the eaves, then the two ends of the ridge.
_FACES_LEFT = {"front": (0, 3, 7, 4), "back": (1, 5, 6, 2), "end0": (0, 4, 8, 5, 1),
               "end1": (3, 2, 6, 9, 7), "roof_f": (4, 7, 9, 8), "roof_b": (5, 8, 9, 6)}
_HOUSE_FACES = {True: _FACES_LEFT,
                False: {k: tuple(reversed(v)) for k, v in _FACES_LEFT.items()}}


def _house_geometry(scene: Scene) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
    """World vertices (N, 10, 3) of every house, their front windows (n, 4, 3) each, and
    which side of the road they stand on; houses do not move, so this is done once."""
    h, road = scene.houses, scene.geometry
    s, d, w, dep, hgt = (h[k] for k in ("s", "d", "width", "depth", "height"))
    side = np.where(d > 0, 1.0, -1.0)
    ss = np.stack([s - w / 2, s - w / 2, s + w / 2, s + w / 2, s - w / 2, s + w / 2], 1)
    dd = np.stack([d, d + side * dep, d + side * dep, d, d + side * dep / 2,
                   d + side * dep / 2], 1)
    x, y = road.to_world(ss, dd)
    z4 = np.zeros((len(s), 4))
    verts = np.concatenate([np.stack([x[:, :4], y[:, :4], z4], -1),
                            np.stack([x[:, :4], y[:, :4], z4 + hgt[:, None]], -1),
                            np.stack([x[:, 4:], y[:, 4:], np.repeat(
                                (hgt + 0.35 * dep)[:, None], 2, 1)], -1)], axis=1)
    windows = []
    for i in range(len(s)):
        n = max(1, int(w[i] / 4.0))
        c = s[i] - w[i] / 2 + (np.arange(n) + 0.5) * w[i] / n
        ws = c[:, None] + np.array([-0.6, 0.6, 0.6, -0.6])[None, :]
        wx, wy = road.to_world(ws, np.full_like(ws, d[i] - side[i] * 0.02))
        wz = np.broadcast_to(np.array([0.0, 0.0, 1.1, 1.1]) + hgt[i] * 0.35, ws.shape)
        windows.append(np.stack([wx, wy, wz], -1))
    return verts, windows, side


class _PoleTable:
    """The wires of every pole: the points (poles, 3 wires, 7) of the three wires from its
    cross-arm to the next pole's, and whether it is wired to it. Poles do not move, so this
    is built once per scene, with the per-frame code's element-wise arithmetic on all poles
    at once (the cross-arm ends through ``to_world``, the straight line between them, the
    sag); a frame takes the rows of the poles it sees, the same numbers."""

    def __init__(self, scene: Scene) -> None:
        p, road = scene.poles, scene.geometry
        idx = np.arange(len(p))
        nxt = np.minimum(idx + 1, len(p) - 1)
        ax, ay = road.to_world(np.broadcast_to(p["s"][:, None], (len(p), 3)),
                               p["d"][:, None] + _ARM)
        bx, by = ax[nxt], ay[nxt]
        self.wired = (nxt > idx) & (np.abs(p["d"][nxt] - p["d"][idx]) < 2.5) & (
            p["s"][nxt] - p["s"][idx] < 80.0)
        self.wire_x = ax[:, :, None] + (bx - ax)[:, :, None] * _WIRE_T
        self.wire_y = ay[:, :, None] + (by - ay)[:, :, None] * _WIRE_T
        self.wire_z = (p["height"] - 0.5)[:, None, None] - _WIRE_SAG + np.zeros((len(p), 3, 1))


def _bush_draw(centre: tuple[int, int], axes: tuple[int, int], colour):
    """Draw call for one bush: a filled ellipse, fixed-point centre and axes."""
    def draw(img: np.ndarray) -> None:
        cv2.ellipse(img, centre, axes, 0.0, 0.0, 360.0, colour, -1, cv2.LINE_AA, _S)
    return draw


def _pole_draw(rect: list[int], arm_w: int, arm_px, wires, colour, wire_c):
    """Draw call for one pole: ``rect`` the fixed-point foot and top corners, ``arm_px`` the
    cross-arm's three fixed-point points (or None), ``wires`` the wires' polylines."""
    foot, top = (rect[0], rect[1]), (rect[2], rect[3])

    def draw(img: np.ndarray) -> None:
        cv2.rectangle(img, foot, top, colour, -1, cv2.LINE_8, _S)
        if arm_px is not None:
            cv2.line(img, tuple(arm_px[0]), tuple(arm_px[2]), colour, arm_w, cv2.LINE_AA, _S)
        if wires:
            cv2.polylines(img, wires, False, wire_c, 1, cv2.LINE_AA, _S)
    return draw


# crown clumps: offset (in crown radii, the sun side first), size, lit (1) or shaded (0)
_CLUMPS = ((0.3, -0.25, 0.62, 1), (-0.45, 0.2, 0.5, 0), (0.55, 0.2, 0.42, 1),
           (-0.2, -0.6, 0.4, 1), (-0.6, -0.25, 0.38, 0))


def _tree_shapes(u: np.ndarray, v: np.ndarray, rp: np.ndarray, conifer: np.ndarray,
                 scale: np.ndarray, sun_side: float) -> list[tuple]:
    """Fixed-point shapes of n trees from u, v (n, 3) of foot, trunk top and crown centre
    (or conifer tip): all trees' coordinates are rounded in a few array operations (the
    same arithmetic, element by element, as one tree at a time)."""
    u0, v0, v1, u2, v2 = u[:, 0], v[:, 0], v[:, 1], u[:, 2], v[:, 2]
    w = np.maximum(0.5, 0.35 * scale * np.where(conifer, 1.6, 1.0))
    rect = _rounded([(u0 - w / 2), v0, (u0 + w / 2), v1])
    con = conifer.tolist()
    if any(con):
        tri = _rounded([u2, v2, u0 - rp, v1, u0 + rp, v1], np.int32)
        half = _rounded([u2, v2, u0 + sun_side * rp, v1, u0, v1], np.int32)
    disc_rows = _discs(u0, v2, rp, sun_side).tolist()
    rect_rows, rp_list = rect.tolist(), rp.tolist()
    out = []
    for k in range(len(rp_list)):
        x0, y0, x1, y1 = rect_rows[k]
        if con[k]:
            out.append((rp_list[k], (x0, y0), (x1, y1), tri[k].reshape(3, 2),
                        half[k].reshape(3, 2), None))
        else:
            out.append((rp_list[k], (x0, y0), (x1, y1), None, None, disc_rows[k]))
    return out


# the crown disc and its clumps as columns: the offset along v (in crown radii) and the radius
# factor (the offset along u depends on the sun's side, see _discs)
_DISC_DV = np.array([0.0] + [c[1] for c in _CLUMPS])
_DISC_K = np.array([1.0] + [c[2] for c in _CLUMPS])


def _discs(u0: np.ndarray, v2: np.ndarray, rp: np.ndarray, sun_side: float) -> np.ndarray:
    """(n, 18) fixed-point circles of n broadleaf crowns: centre u, v and radius of the disc,
    then of each clump. Vectorised over trees and clumps at once; per element the arithmetic
    of ``rint((u0 + sun_side * du * rp) * ONE)``, ``rint((v2 + dv * rp) * ONE)`` and
    ``int(k * rp * ONE)`` (the disc itself: ``rint(u0 * ONE)``, ``rint(v2 * ONE)``,
    ``int(rp * ONE)``), as the clump-by-clump code gave."""
    n = len(rp)
    cols = np.empty((n, len(_DISC_K), 3))
    rp_ = rp[:, None]
    du = np.array([0.0] + [sun_side * c[0] for c in _CLUMPS])  # sun_side * du, as floats
    cu = u0[:, None] + du[None, 1:] * rp_
    cols[:, 0, 0] = u0
    cols[:, 1:, 0] = cu
    cols[:, 0, 1] = v2
    cols[:, 1:, 1] = v2[:, None] + _DISC_DV[None, 1:] * rp_
    cols[:, :, :2] *= _ONE
    np.rint(cols[:, :, :2], out=cols[:, :, :2])
    cols[:, 0, 2] = rp
    cols[:, 1:, 2] = _DISC_K[None, 1:] * rp_
    cols[:, :, 2] *= _ONE
    return cols.reshape(n, -1).astype(int)  # radii truncate, as int() does


def _tree_draw(shape: tuple, dark, bright, trunk):
    """Draw call for one tree of :func:`_tree_shapes` (what is fixed per tree, such as the
    line type and how many clumps it shows, is decided here, once, not in the call)."""
    rp, foot, top, tri, half, disc = shape
    line = cv2.LINE_AA if rp > 6.0 else cv2.LINE_8
    if disc is None:  # a conifer
        shaded = rp > 2.0

        def draw_conifer(img: np.ndarray) -> None:
            cv2.rectangle(img, foot, top, trunk, -1, cv2.LINE_8, _S)
            cv2.fillConvexPoly(img, tri, dark, line, _S)
            if shaded:
                cv2.fillConvexPoly(img, half, bright, line, _S)
        return draw_conifer
    clumps = [((disc[at], disc[at + 1]), disc[at + 2], bright if lit_ else dark)
              for at, lit_ in _CLUMP_SLOTS[: 0 if rp <= 2.0 else 5 if rp > 8.0 else 2]]
    centre, radius = (disc[0], disc[1]), disc[2]

    def draw(img: np.ndarray) -> None:
        cv2.rectangle(img, foot, top, trunk, -1, cv2.LINE_8, _S)
        cv2.circle(img, centre, radius, dark, -1, line, _S)
        for at, r, colour in clumps:
            cv2.circle(img, at, r, colour, -1, line, _S)
    return draw


# per clump: where its circle starts in a _discs row, and whether it is lit
_CLUMP_SLOTS = [(3 + 3 * j, c[3]) for j, c in enumerate(_CLUMPS)]


def _rounded(columns: list[np.ndarray], dtype=int) -> np.ndarray:
    """``rint(stack(columns, 1) * ONE).astype(dtype)``: fixed-point columns side by side,
    filled into one array (np.stack's generality costs more than the rest here)."""
    out = np.empty((len(columns[0]), len(columns)))
    for k, col in enumerate(columns):
        out[:, k] = col
    out *= _ONE
    np.rint(out, out=out)
    return out.astype(dtype)


def _pt(u: float, v: float) -> tuple[int, int]:
    return int(round(u * _ONE)), int(round(v * _ONE))


def _pts(arr: np.ndarray) -> np.ndarray:
    return np.rint(arr * _ONE).astype(np.int32)
