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

from .lighting import Light, lit, lit_many
from .project import NEAR_M, CameraPose, PinholeCamera
from .scene import Scene
from .solid import draw_solid, face_normals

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


class PropPainter:
    """Collects the props in view of one frame as depth-tagged draw calls."""

    def __init__(self, cam: PinholeCamera, scene: Scene) -> None:
        self.cam, self.scene = cam, scene
        self._house_geometry: tuple | None = None  # built on first use (static per scene)
        self._house_normals: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._tree_table: _TreeTable | None = None  # built on first use (static per scene)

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
        scale = self.cam.fx / depth
        shapes = _tree_shapes(u, v, r * scale, conifer, scale, sun_side)
        for k, (depth_k, shape) in enumerate(zip(depth.tolist(), shapes, strict=True)):
            out.append((depth_k, _tree_draw(shape, colours[k], colours[n + k],
                                            colours[2 * n + k])))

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
        for k, depth_k in enumerate(depth.tolist()):
            def draw(img, centre=(cu[k], cv[k]), axes=(a0[k], a1[k]), colour=colours[k]) -> None:
                cv2.ellipse(img, centre, axes, 0.0, 0.0, 360.0, colour, -1, cv2.LINE_AA, _S)
            out.append((depth_k, draw))

    # --- poles and wires -------------------------------------------------------------------
    def _poles(self, out, pose, s_cam, light: Light, haze_m: float) -> None:
        """Poles, cross-arms and three sagging wires to the next pole, projected together."""
        found = self._feet_in_view(pose, "poles", s_cam, near=-60.0)
        if found is None:
            return
        p, idx, depth, right, ahead = found
        cam, road, n = self.cam, self.scene.geometry, len(idx)
        height = p["height"][idx]
        foot_top = np.zeros((n, 2))
        foot_top[:, 1] = height
        u, v, _ = self._stand(right, ahead, foot_top)
        nxt = np.minimum(idx + 1, len(p) - 1)
        # the cross-arm ends of this pole and the next, in one to_world call (element-wise)
        both = np.concatenate([idx, nxt])
        ex, ey = road.to_world(np.broadcast_to(p["s"][both][:, None], (2 * n, 3)),
                               p["d"][both][:, None] + _ARM)
        ax, ay, bx, by = ex[:n], ey[:n], ex[n:], ey[n:]
        wired = (nxt > idx) & (np.abs(p["d"][nxt] - p["d"][idx]) < 2.5) & (
            p["s"][nxt] - p["s"][idx] < 80.0)
        tt = _WIRE_T
        wx = ax[:, :, None] + (bx - ax)[:, :, None] * tt
        wy = ay[:, :, None] + (by - ay)[:, :, None] * tt
        wz = (height - 0.5)[:, None, None] - _WIRE_SAG + np.zeros((n, 3, 1))
        wxc, wyc, wzc = cam.to_camera(pose, wx, wy, wz)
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
        found = self._in_view(pose, "houses", s_cam, near=-25.0)
        if found is None:
            return
        hs, idx, depth = found
        if self._house_geometry is None:
            self._house_geometry = _house_geometry(self.scene)
        verts, windows, sides = self._house_geometry
        normals = self._house_normals
        flat = verts[idx].reshape(-1, 3)  # every house in view projected in one step
        xc, yc, zc = self.cam.to_camera(pose, flat[:, 0], flat[:, 1], flat[:, 2])
        pix = self.cam.to_fixed(xc, yc, zc)
        pix, front = pix.reshape(len(idx), 10, 2), (zc >= NEAR_M).reshape(len(idx), 10)
        for k, (i, z) in enumerate(zip(idx, depth, strict=True)):
            i = int(i)
            wall = _HOUSE_WALLS[int(hs["colour"][i] * len(_HOUSE_WALLS)) % len(_HOUSE_WALLS)]
            roof = _ROOFS[int(hs["roof"][i] * len(_ROOFS)) % len(_ROOFS)]
            glass = windows[i] if z < 90.0 else None  # windows are a few pixels beyond
            faces = _HOUSE_FACES[sides[i] > 0]
            if i not in normals:  # houses do not move: their faces' normals are kept
                normals[i] = face_normals(verts[i], faces)
            out.append((float(z) + 4.0, self._house_fn(
                pose, verts[i], (pix[k], front[k]), faces, wall, roof,
                glass, 1.0 - math.exp(-float(z) / haze_m), light, normals[i])))

    def _house_fn(self, pose, verts, projected, faces, wall, roof, windows, haze: float,
                  light: Light, normals):
        colours = {"front": wall, "back": wall, "end0": wall, "end1": wall,
                   "roof_f": roof, "roof_b": roof}

        def draw(img: np.ndarray) -> None:
            # walls are listed before the roof, so the roof is drawn over them
            shown = draw_solid(img, self.cam, pose, verts, faces, colours, light, haze,
                               projected=projected, normals=normals)
            if windows is not None and "front" in shown:
                glass = lit((70, 60, 50), light.ambient * 1.2, light, haze)
                for poly in self.cam.polygons(pose, windows[..., 0], windows[..., 1],
                                              windows[..., 2]):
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
            ss = np.concatenate([np.linspace(a, mid, 8), _geomspace(mid + 1.0, b + 1.0, 16) - 1.0])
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
        for w in np.unique(width):
            cv2.polylines(img, list(pts[width == w]), False, colour, int(w), cv2.LINE_8, _S)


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


def _geomspace(start: float, stop: float, num: int) -> np.ndarray:
    """``np.geomspace(start, stop, num)`` for positive floats, without its argument handling
    (which costs four times the arithmetic): the powers of ten of the evenly spaced
    logarithms, the ends set to ``start`` and ``stop`` exactly, as np.geomspace does; the
    same numbers (checked against it on 200,000 random intervals)."""
    out = np.power(10.0, np.linspace(np.log10(start), np.log10(stop), num))
    out[0], out[-1] = start, stop
    return out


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
    """Draw call for one tree of :func:`_tree_shapes`."""
    rp, foot, top, tri, half, disc = shape
    line = cv2.LINE_AA if rp > 6.0 else cv2.LINE_8

    def draw(img: np.ndarray) -> None:
        cv2.rectangle(img, foot, top, trunk, -1, cv2.LINE_8, _S)
        if disc is None:  # a conifer
            cv2.fillConvexPoly(img, tri, dark, line, _S)
            if rp > 2.0:
                cv2.fillConvexPoly(img, half, bright, line, _S)
            return
        cv2.circle(img, (disc[0], disc[1]), disc[2], dark, -1, line, _S)
        if rp <= 2.0:
            return
        for j, (_, _, _, colour) in enumerate(_CLUMPS[: 5 if rp > 8.0 else 2]):
            at = 3 + 3 * j
            cv2.circle(img, (disc[at], disc[at + 1]), disc[at + 2],
                       bright if colour else dark, -1, line, _S)
    return draw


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
