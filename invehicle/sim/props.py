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
from .solid import draw_solids, face_levels, face_normals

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
# the kinds of prop, and the arc lengths (m, from the camera) in which their feet are sought
_WINDOWS = (("trees", -15.0, 190.0), ("bushes", -15.0, 120.0), ("poles", -60.0, _VIEW_M),
            ("signs", -15.0, 160.0), ("houses", -25.0, _VIEW_M))


class PropPainter:
    """Collects the props in view of one frame as depth-tagged draw calls."""

    def __init__(self, cam: PinholeCamera, scene: Scene) -> None:
        self.cam, self.scene = cam, scene
        self._house_geometry: tuple | None = None  # built on first use (static per scene)
        self._house_looks: dict[int, tuple] = {}  # faces, colours, normals per house
        self._tree_table: _TreeTable | None = None  # built on first use (static per scene)
        self._pole_table: _PoleTable | None = None  # likewise
        self._sign_table: _SignTable | None = None  # likewise
        self._bush_table: _BushTable | None = None  # likewise

    def collect(self, pose: CameraPose, s_cam: float, light: Light,
                haze_m: float) -> list[Drawable]:
        """Draw calls for every prop in view, tagged with their depth (m)."""
        out: list[Drawable] = []
        trees, bushes, poles, signs, houses = self._feet_in_view(pose, s_cam)
        self._trees(out, trees, pose, light, haze_m)
        self._bushes(out, bushes, light, haze_m)
        self._poles(out, poles, pose, light, haze_m)
        self._signs(out, signs, pose, light, haze_m)
        self._houses(out, houses, pose, light, haze_m)
        return out

    def _feet_in_view(self, pose: CameraPose, s_cam: float) -> list[tuple | None]:
        """Per kind of :data:`_WINDOWS`, the props whose foot is in view: (props, indices,
        depth, camera x (right), forward distance (``ahead``)), which the callers reuse
        instead of projecting the feet again; or None.

        The feet of every kind in its window are projected in one step (element-wise, the
        numbers of one step per kind) and the kept ones split by kind; the per-call overhead
        of five small projections was most of their cost.
        """
        cam = self.cam
        found: list[tuple | None] = [None] * len(_WINDOWS)
        spans, xs, ys = [], [], []
        for k, (kind, near, far) in enumerate(_WINDOWS):
            props = getattr(self.scene, kind)
            win = props.window(s_cam + near, s_cam + far)
            if win.start != win.stop:
                spans.append((k, props, win.start, win.stop - win.start))
                xs.append(props.cols["x"][win])
                ys.append(props.cols["y"][win])
        if not spans:
            return found
        # to_camera's arithmetic for ground points (z = 0), without the unused camera y:
        # zc as PinholeCamera.lift computes it (ahead cp, plus (h - 0) sp)
        dx = (np.concatenate(xs) if len(xs) > 1 else xs[0]) - pose.x
        dy = (np.concatenate(ys) if len(ys) > 1 else ys[0]) - pose.y
        ahead = dx * pose.cos + dy * pose.sin
        xc = dx * pose.sin - dy * pose.cos
        zc = ahead * cam.cp
        zc += (cam.h - 0.0) * cam.sp
        u = cam.cx + cam.fx * xc / np.maximum(zc, 1e-3)
        keep = (zc > 1.0) & (u > -0.6 * cam.width) & (u < 1.6 * cam.width)
        sel = keep.nonzero()[0]
        if not len(sel):
            return found
        depth, right, ahead = zc[sel], xc[sel], ahead[sel]
        at, ends = 0, []
        for _, _, _, n in spans:
            at += n
            ends.append(at)
        cuts = np.searchsorted(sel, ends).tolist()  # where each kind's kept rows end
        first, at = 0, 0
        for (k, props, start, n), last in zip(spans, cuts, strict=True):
            if last > first:  # none in view: the callers' array work on nothing is skipped
                found[k] = (props, sel[first:last] + (start - at), depth[first:last],
                            right[first:last], ahead[first:last])
            first, at = last, at + n
        return found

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

    # --- trees and bushes ------------------------------------------------------------------
    def _trees(self, out, found, pose, light: Light, haze_m: float) -> None:
        if found is None:
            return
        _, idx, depth, right, ahead = found
        table = self._tree_table
        if table is None:
            table = self._tree_table = _TreeTable(self.scene)
        conifer = table.conifer[idx]
        u, v, _ = self._stand(right, ahead, table.heights[idx])
        scale = self.cam.fx / depth
        rp = table.crown_r[idx] * scale
        half_w = np.maximum(0.5, 0.35 * scale * np.where(conifer, 1.6, 1.0)) / 2  # trunk
        shown = self._trees_shown(u, rp, half_w)
        if shown is not None:  # trees wholly outside the image draw nothing: left out
            idx, depth, conifer, rp, half_w, u, v = (
                a[shown] for a in (idx, depth, conifer, rp, half_w, u, v))
            if not len(idx):
                return
        n = len(idx)
        lo = light.ambient * 0.7 + light.sun * 0.25
        hi = light.ambient * 0.9 + light.sun * 0.75
        haze = 1.0 - np.exp(depth / -haze_m)  # -(d / h) is d / -h, exactly
        # dark crown, bright crown and trunk in one lit_many call (rows: the same arithmetic)
        base = np.empty((3 * n, 3))
        base[:n] = base[n:2 * n] = table.green[idx]
        base[2 * n:] = _TRUNK
        level = np.repeat(np.array([lo, hi, lo]), n)
        colours = lit_many(base, level, light, np.concatenate([haze, haze, haze]))
        sun_side = -1.0 if math.sin(light.sun_az - pose.yaw) > 0 else 1.0
        shapes = _tree_shapes(u, v, rp, half_w, conifer, sun_side)
        out.extend(zip(depth.tolist(), map(_tree_draw, shapes, colours[:n], colours[n:2 * n],
                                           colours[2 * n:]), strict=True))

    def _trees_shown(self, u: np.ndarray, rp: np.ndarray,
                     half_w: np.ndarray) -> np.ndarray | None:
        """Which trees can touch the image (None: all of them), from the columns of what
        :func:`_tree_draw` draws: the trunk (foot u0 +- w/2), the crown disc and its clumps
        (all within rp of the crown centre u0: every clump's offset plus radius is at most
        one crown radius) or the conifer's triangles (tip u2, base u0 +- rp). A tree whose
        columns, widened by _CULL_PX for the anti-aliased edges and the fixed-point
        rounding, miss the image draws no pixel, so leaving it out changes nothing; the
        others are computed exactly as before (row by row). Only columns are tested: a tree
        wholly above or below the image (which a tree seldom is) is drawn, and draws
        nothing, which changes nothing either."""
        reach = np.maximum(rp, half_w)
        u0, u2 = u[:, 0], u[:, 2]
        m = _CULL_PX
        shown = ((np.maximum(u0 + reach, u2) > -m)
                 & (np.minimum(u0 - reach, u2) < self.cam.width + m))
        return None if shown.all() else shown

    def _bushes(self, out, found, light: Light, haze_m: float) -> None:
        if found is None:
            return
        _, idx, depth, right, ahead = found
        cam, table = self.cam, self._bush_table
        if table is None:
            table = self._bush_table = _BushTable(self.scene, cam)
        zc, yc = cam.lift(ahead, table.centre_down[idx])  # the bush's centre
        # its fixed-point centre: rint(u * ONE), rint(v * ONE) of to_pixels, in one step
        centres = map(tuple, cam.to_fixed(right, yc, zc).tolist())
        colours = lit_many(table.green[idx], light.ambient * 0.8 + light.sun * 0.45, light,
                           1.0 - np.exp(depth / -haze_m))  # -(d / h) is d / -h, exactly
        # the ellipse's axes: int(rad * ONE) and int(rad * 0.6 * ONE), as one product each
        # (ONE is a power of two: rad * 0.6 * ONE is rad * (0.6 * ONE), exactly)
        rad = table.r[idx] * cam.fx / depth
        axes = map(tuple, (rad[:, None] * _BUSH_AXES).astype(int).tolist())
        out.extend(zip(depth.tolist(), map(_bush_draw, centres, axes, colours), strict=True))

    # --- poles and wires -------------------------------------------------------------------
    def _poles(self, out, found, pose, light: Light, haze_m: float) -> None:
        """Poles, cross-arms and three sagging wires to the next pole, projected together."""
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
    def _signs(self, out, found, pose, light: Light, haze_m: float) -> None:
        """Signs in view: the post's foot and top and the plate's corners of all of them
        projected in one step each (the arithmetic of one sign at a time, element by
        element; a plate reaching behind the near plane is clipped on its own, as
        :meth:`PinholeCamera.polygon` does), then one draw call per sign."""
        if found is None:
            return
        _, idx, depth, _, _ = found
        table = self._sign_table
        if table is None:
            table = self._sign_table = _SignTable(self.scene)
        cam = self.cam
        xc, yc, zc = cam.to_camera(pose, table.post_x[idx], table.post_y[idx],
                                   table.post_z[idx])
        u, v = cam.to_pixels(xc, yc, zc)
        px, py, pz = table.plate_x[idx], table.plate_y[idx], table.plate_z[idx]
        xc, yc, zc = cam.to_camera(pose, px, py, pz)
        whole = (zc.min(axis=1) >= NEAR_M).tolist()
        pix = cam.to_fixed(xc, yc, zc)  # the rows not wholly in front are not used
        level = light.ambient + light.sun * 0.5
        for k, (i, z) in enumerate(zip(idx.tolist(), depth.tolist(), strict=True)):
            poly = pix[k] if whole[k] else cam.polygon(pose, px[k], py[k], pz[k])
            out.append((z, self._sign_fn(int(table.kind[i]), u[k], v[k], poly, z, level, light,
                                         haze_m)))

    def _sign_fn(self, kind: int, u: np.ndarray, v: np.ndarray, poly: np.ndarray | None,
                 z: float, level: float, light: Light, haze_m: float):
        """Draw call for one sign: ``u``, ``v`` its post's foot and top, ``poly`` its plate."""
        haze = 1.0 - math.exp(-z / haze_m)
        plate = lit(_SIGNS[kind], level * 1.1, light, haze)
        post = lit((150, 150, 150), level, light, haze)
        pw = max(0.5, 0.08 * self.cam.fx / z)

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
    def _houses(self, out, found, pose, light: Light, haze_m: float) -> None:
        """Houses in view: their vertices, the facing test of their faces and the front
        windows of those nearer than 90 m are projected or computed for all of them in one
        step each (element-wise, and each face's sum over its three products as house by
        house), then one draw call per house."""
        if found is None:
            return
        _, idx, depth, _, _ = found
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
        # np.array of equal-shaped arrays is np.stack's result, without its Python layers
        p0 = np.array([look[2][0] for look in looks])
        normal = np.array([look[2][1] for look in looks])
        facing = (((p0 - np.array([pose.x, pose.y, cam.h])) * normal).sum(axis=2) < 0.0).tolist()
        levels = face_levels(normal, light)
        glass = self._windows(pose, [windows[i] if z < 90.0 else None  # a few pixels beyond
                                     for i, z in zip(idx_l, depth_l, strict=True)])
        for k, (i, z) in enumerate(zip(idx_l, depth_l, strict=True)):
            faces, colours, normals = looks[k]
            out.append((z + 4.0, self._house_fn(
                pose, verts[i], (pix[k], front[k]), faces, colours, glass[k],
                1.0 - math.exp(-z / haze_m), light, normals, facing[k], levels[k])))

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
                  light: Light, normals, facing: list[bool], levels: list[float]):
        def draw(img: np.ndarray) -> None:
            # walls are listed before the roof, so the roof is drawn over them
            shown = draw_solids(img, self.cam, pose, [(verts, faces, colours)], light, haze,
                                projected=projected, normals=[normals], facing=[facing],
                                levels=[levels])[0]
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


class _BushTable:
    """What the bush layer reads of every bush: its radius, its foliage colour and how far
    its centre (0.55 radii up) is below the lens. Bushes do not move, so these are computed
    once per scene and camera, with the per-frame code's element-wise arithmetic."""

    def __init__(self, scene: Scene, cam: PinholeCamera) -> None:
        b = scene.bushes
        self.r = b["r"]
        self.centre_down = cam.h - b["r"] * 0.55
        self.green = np.array([30.0, 80.0, 60.0]) + b["shade"][:, None] * np.array(
            [30.0, 40.0, 30.0])


_BUSH_AXES = np.array([_ONE, 0.6 * _ONE])


class _SignTable:
    """The world points of every sign: its post's foot and top (signs, 2) and its plate's
    four corners (signs, 4), a rectangle or, for warning signs (kind 2), a diamond. Signs
    do not move, so these are built once per scene, with the element-wise arithmetic the
    per-frame code had (the corners' offsets d + lat through ``to_world``, their heights)."""

    def __init__(self, scene: Scene) -> None:
        g, road = scene.signs, scene.geometry
        s, d, w, h, ph = (g[k] for k in ("s", "d", "w", "h", "post_h"))
        self.kind = g["colour"].astype(int)
        diamond = (self.kind == 2)[:, None]
        half = w / 2
        lat = np.where(diamond, np.stack([np.zeros_like(w), half, np.zeros_like(w), -half], 1),
                       np.stack([-half, half, half, -half], 1))
        self.plate_z = np.where(diamond, np.stack([ph, ph + h / 2, ph + h, ph + h / 2], 1),
                                np.stack([ph, ph, ph + h, ph + h], 1))
        self.plate_x, self.plate_y = road.to_world(np.repeat(s[:, None], 4, axis=1),
                                                   d[:, None] + lat)
        self.post_x = np.repeat(g["x"][:, None], 2, axis=1)
        self.post_y = np.repeat(g["y"][:, None], 2, axis=1)
        self.post_z = np.stack([np.zeros_like(ph), ph], 1)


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


# A tree's fixed-point u coordinates are u0 + a (w / 2) + b rp (u0 its foot, w its trunk's
# width, rp its crown radius), by column: the trunk's left and right edge; the conifer's base
# corners; the sun-lit half's base corners (b = the sun's side, then 0); the crown disc's
# centre and its clumps' (b = the sun's side times the clump's offset). Terms with a or b
# zero add exactly 0.0, and a or b of -1 subtracts exactly, so each is the one sum of the
# shape it belongs to.
_TREE_A = np.array([-1.0, 1.0] + [0.0] * 10)
_TREE_B = {side: np.array([0.0, 0.0, -1.0, 1.0, side, 0.0, 0.0]
                          + [side * c[0] for c in _CLUMPS]) for side in (-1.0, 1.0)}
# the crown disc and its clumps: the offset along v (in crown radii) and the radius factor
_DISC_DV = np.array([0.0] + [c[1] for c in _CLUMPS])
_DISC_K = np.array([1.0] + [c[2] for c in _CLUMPS])


def _tree_shapes(u: np.ndarray, v: np.ndarray, rp: np.ndarray, half_w: np.ndarray,
                 conifer: np.ndarray, sun_side: float) -> list[tuple]:
    """Fixed-point shapes of n trees from u, v (n, 3) of foot, trunk top and crown centre
    (or conifer tip): every tree's coordinates (:data:`_TREE_A`; then the tip's u, the three
    v, the disc's and clumps' v) are computed and rounded in one array, and the circles'
    radii (truncated) in another; element by element the arithmetic of one tree, and one
    shape, at a time."""
    n = len(rp)
    rp_ = rp[:, None]
    cols = np.empty((n, 22))
    np.multiply(_TREE_A, half_w[:, None], out=cols[:, :12])
    cols[:, :12] += u[:, :1]
    cols[:, :12] += _TREE_B[sun_side] * rp_
    cols[:, 12] = u[:, 2]
    cols[:, 13:16] = v
    np.multiply(_DISC_DV, rp_, out=cols[:, 16:])
    cols[:, 16:] += v[:, 2:]
    cols *= _ONE
    np.rint(cols, out=cols)
    rows = cols.astype(int).tolist()
    radii = _DISC_K * rp_
    radii *= _ONE
    radii_rows = radii.astype(int).tolist()  # truncated, as int() does
    out = []
    for row, radius, con, r in zip(rows, radii_rows, conifer.tolist(), rp.tolist(),
                                   strict=True):
        foot, top = (row[0], row[13]), (row[1], row[14])
        if con:
            tip = [row[12], row[15]]
            tri = np.array([tip, [row[2], row[14]], [row[3], row[14]]], np.int32)
            half = np.array([tip, [row[4], row[14]], [row[5], row[14]]], np.int32)
            out.append((r, foot, top, tri, half, None))
        else:
            out.append((r, foot, top, None, None,
                        [((row[6 + j], row[16 + j]), radius[j]) for j in range(6)]))
    return out


def _tree_draw(shape: tuple, dark, bright, trunk):
    """Draw call for one tree of :func:`_tree_shapes` (what is fixed per tree, such as the
    line type and how many clumps it shows, is decided here, once, not in the call)."""
    rp, foot, top, tri, half, circles = shape
    line = cv2.LINE_AA if rp > 6.0 else cv2.LINE_8
    if circles is None:  # a conifer
        shaded = rp > 2.0

        def draw_conifer(img: np.ndarray) -> None:
            cv2.rectangle(img, foot, top, trunk, -1, cv2.LINE_8, _S)
            cv2.fillConvexPoly(img, tri, dark, line, _S)
            if shaded:
                cv2.fillConvexPoly(img, half, bright, line, _S)
        return draw_conifer
    shown = 0 if rp <= 2.0 else 5 if rp > 8.0 else 2
    clumps = [(at, r, bright if c[3] else dark)
              for (at, r), c in zip(circles[1:1 + shown], _CLUMPS, strict=False)]
    centre, radius = circles[0]

    def draw(img: np.ndarray) -> None:
        cv2.rectangle(img, foot, top, trunk, -1, cv2.LINE_8, _S)
        cv2.circle(img, centre, radius, dark, -1, line, _S)
        for at, r, colour in clumps:
            cv2.circle(img, at, r, colour, -1, line, _S)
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
