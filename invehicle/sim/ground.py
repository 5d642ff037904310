"""The road surface: asphalt, shoulders, markings and patches as projected polygons, then one
texture-and-light pass over the whole ground.

Colour comes from flat polygons (cv2.fillPoly on the centre line sampled ahead of the camera,
finer near it); the surface texture is a world-fixed periodic noise tile sampled through the
camera's fixed ground map with one ``cv2.remap`` per level of detail (so the grain moves with the
road and does not shimmer far away); shadows, tunnel darkness and the ego headlights come from
a light mask drawn with the same polygons. Everything is vectorised per frame: no per-pixel
Python.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .lighting import Light, lit
from .noise import periodic_blur, periodic_noise
from .project import CameraPose, PinholeCamera
from .scene import Scene

__all__ = ["GroundPainter", "LIT", "NEAR_GROUND_M"]

LIT = 160  # light-mask value of plainly sunlit ground; 255 = 1.6x (headlight pools)
NEAR_GROUND_M = 1.0  # ground polygons are clipped here (the lowest image row sees ~2.9 m)
_TEXEL_M = 0.04
_TILE = 512
_LEVELS = 5


class GroundPainter:
    """Draws the ground band (rows below the horizon) of one camera for one scene."""

    def __init__(self, cam: PinholeCamera, scene: Scene) -> None:
        self.cam, self.scene = cam, scene
        self.offsets = np.concatenate([np.linspace(-2.0, 24.0, 14), np.geomspace(26.0, 320.0, 38)])
        self.rows = cam.height - cam.ground_row
        self.mask = np.empty((self.rows, cam.width), np.uint8)
        self._tiles = self._texture(np.random.default_rng([scene.seed, 41]))
        self._bands = self._lod_bands()
        self._wrapped = [_wrapped_tile(self._tiles[lv], fwd, left)
                         for _, _, lv, fwd, left in self._bands]
        self._half = np.empty((self._bands[-1][1], self._bands[0][3].shape[1]), np.uint8)
        self._row_dist = cam.row_distance()
        self._haze_key: tuple | None = None
        self._atten = self._haze_img = None
        # the cross-section is fixed per scene: strip edges, their offsets, drawing order
        self._edge_table = self._build_edges()
        self._edge_offsets = np.unique(np.array([d for pair in self._edge_table.values()
                                                 for d in pair]))
        self._edge_offset_list = self._edge_offsets.tolist()
        order = ["verge_r", "verge_l", "paved", "lanes"]
        order += [k for k in self._edge_table if k.startswith("track")]
        self._strip_order = order + ["edge_r", "edge_l", "yellow_r", "yellow_l"]
        # per strip in drawing order: its two boundaries' columns and the line type
        column = {d: j for j, d in enumerate(self._edge_offset_list)}
        self._strip_plan = [
            (column[float(self._edge_table[n][0])], column[float(self._edge_table[n][1])],
             cv2.LINE_AA if n.startswith(("edge", "yellow")) else cv2.LINE_8)
            for n in self._strip_order]
        self._colour_light: Light | None = None  # strip colours of this light
        lay, look = scene.layout, scene.look
        # the dashed lines' offsets and the worn white of the markings are fixed per scene
        self._dash_lines = np.array([-k * lay.lane_width_m for k in range(1, lay.lanes_ours)]
                                    + [k * lay.lane_width_m for k in range(1, lay.lanes_oncoming)])
        self._white = np.array(look.white) * (1 - look.wear) + np.array(look.asphalt) * look.wear
        self._strip_colours: list[tuple] = []

    # --- static preparation ---------------------------------------------------------------
    def _texture(self, rng: np.random.Generator) -> list[np.ndarray]:
        grain = periodic_noise(rng, (_TILE, _TILE), 0.35)
        blotch = periodic_noise(rng, (_TILE, _TILE), 1.4)
        amp = 22.0 * self.scene.look.texture
        base = 128.0 + amp * (0.65 * grain + 0.55 * blotch)
        tiles = []
        for level in range(_LEVELS):
            k = 1 << level
            if level:  # blur in the frequency domain: stays tileable (cv2 has no wrap blur)
                blurred = periodic_blur(base, 0.6 * k)
                img = cv2.resize(blurred.astype(np.float32), (_TILE // k, _TILE // k),
                                 interpolation=cv2.INTER_AREA)
            else:
                img = base
            tiles.append(np.clip(img, 0, 255).astype(np.uint8))
        return tiles

    def _lod_bands(self) -> list[tuple[int, int, int, np.ndarray, np.ndarray]]:
        """Row ranges of the half-resolution texture grid by level of detail:
        (row0, row1, level, forward/res, left/res). The surface grain is sampled at half
        resolution and scaled up: it is low-contrast noise, and this quarters the remap cost."""
        fwd, left = self.cam.forward[::2, ::2], self.cam.left[::2, ::2]
        dist = fwd[:, fwd.shape[1] // 2].astype(np.float64)
        foot = np.abs(np.gradient(dist))  # metres of road per (half-resolution) row
        level = np.clip(np.floor(np.log2(np.maximum(foot, 1e-6) / _TEXEL_M)), 0, _LEVELS - 1)
        level = np.maximum.accumulate(level[::-1])[::-1].astype(int)  # never finer farther up
        bands = []
        start, rows = 0, len(dist)
        for r in range(1, rows + 1):
            if r == rows or level[r] != level[start]:
                lv = int(level[start])
                res = np.float32(_TEXEL_M * (1 << lv))
                bands.append((start, r, lv, np.ascontiguousarray(fwd[start:r] / res),
                              np.ascontiguousarray(left[start:r] / res)))
                start = r
        return bands

    # --- per frame -------------------------------------------------------------------------
    def draw(self, img: np.ndarray, pose: CameraPose, s_cam: float, light: Light,
             shadows: dict[int, list[np.ndarray]], headlights: float) -> None:
        """Paint rows ``ground_row..`` of ``img``: colour polygons, then texture x light.
        ``shadows``: light-mask value -> polygons, already shifted to the mask's rows
        (:meth:`ShadowCaster.by_level` with ``shift_v = ground_row * ONE``)."""
        cam, look = self.cam, self.scene.look
        ground = img[cam.ground_row:]
        level = light.ground_level
        cv2.rectangle(img, (0, cam.ground_row), (cam.width, cam.height),
                      lit(look.grass, level, light), -1)
        edges = self._edges()
        strips = self._project_strips(pose, s_cam, edges)
        if strips is not None:
            self._fill_strips(img, strips, edges, level, light)
        self._fill_marks(img, pose, s_cam, level, light)
        self._light_mask(pose, light, shadows, headlights)
        self._modulate(ground, pose, light)

    def _edges(self) -> dict[str, tuple[float, float]]:
        return self._edge_table

    def _build_edges(self) -> dict[str, tuple[float, float]]:
        lay = self.scene.layout
        r, left = lay.right_edge, lay.left_edge
        out = {
            "verge_r": (r - lay.shoulder_m - lay.verge_m, r - lay.shoulder_m),
            "verge_l": (left + lay.shoulder_m, left + lay.shoulder_m + lay.verge_m),
            "paved": (r - lay.shoulder_m, left + lay.shoulder_m),
            "lanes": (r, left),
            "edge_r": (r + 0.05, r + 0.2),
            "edge_l": (left - 0.2, left - 0.05),
            "yellow_r": (-0.19, -0.07),
            "yellow_l": (0.07, 0.19),
        }
        for i in range(lay.lanes_ours):
            c = lay.lane_centre(i)
            out[f"track{i}a"] = (c - 1.05, c - 0.55)
            out[f"track{i}b"] = (c + 0.55, c + 1.05)
        return out

    def _project_strips(self, pose: CameraPose, s_cam: float,
                        edges: dict[str, tuple[float, float]]):
        """Every strip boundary as a projected polyline, clipped at the near plane: (points
        (stations, boundaries, 2), first station per boundary, whether it is drawn, end)."""
        offsets = self._edge_offsets
        s = s_cam + self.offsets
        x, y, h = self.scene.geometry.sample(s)
        sin, cos = np.sin(h)[:, None], np.cos(h)[:, None]
        wx, wy = x[:, None] - sin * offsets[None, :], y[:, None] + cos * offsets[None, :]
        xc, yc, zc = self.cam.to_camera(pose, wx, wy, 0.0)
        ok = zc >= NEAR_GROUND_M
        if not ok.any():
            return None
        k0 = np.argmax(ok, axis=0)  # first station in front of the near plane, per boundary
        ahead = np.arange(len(s))[:, None] >= k0[None, :]
        bad = ahead & ~ok
        end = int(np.where(bad.any(axis=1))[0][0]) if bad.any() else len(s)
        # move the station just before each boundary's first valid one onto the near plane
        cols = np.nonzero(k0 > 0)[0]
        if len(cols):
            a, b = k0[cols] - 1, k0[cols]
            f = (NEAR_GROUND_M - zc[a, cols]) / (zc[b, cols] - zc[a, cols])
            xc[a, cols] += f * (xc[b, cols] - xc[a, cols])
            yc[a, cols] += f * (yc[b, cols] - yc[a, cols])
            zc[a, cols] = NEAR_GROUND_M
        pts = self.cam.to_fixed(xc[:end], yc[:end], zc[:end])
        # boundary j's polyline is pts[first[j]:end, j], where it reaches the near plane
        # before ``end`` (else it is not drawn)
        return pts, np.maximum(k0 - 1, 0).tolist(), (k0 < end).tolist(), end

    def _fill_strips(self, img, lines, edges, level: float, light: Light) -> None:
        if self._colour_light is not light and self._colour_light != light:
            self._strip_colours = self._colours(edges, level, light)
            self._colour_light = light
        pts, first, seen, end = lines
        for (a, b, aa), colour in zip(self._strip_plan, self._strip_colours, strict=True):
            if not (seen[a] and seen[b]):
                continue
            poly = np.concatenate([pts[first[a]:end, a], pts[first[b]:end, b][::-1]])
            cv2.fillPoly(img, [poly], colour, aa, PinholeCamera.SHIFT)

    def _colours(self, edges, level: float, light: Light) -> list[tuple]:
        """The strips' colours under ``light``, in drawing order."""
        look = self.scene.look
        wear = look.wear
        white = np.array(look.white) * (1 - wear) + np.array(look.asphalt) * wear
        yellow = np.array(look.yellow) * (1 - wear) + np.array(look.asphalt) * wear
        track = np.array(look.asphalt) * 0.93
        colours = {"verge_r": look.verge, "verge_l": look.verge, "paved": look.shoulder,
                   "lanes": look.asphalt, "edge_r": white, "edge_l": white,
                   "yellow_r": yellow, "yellow_l": yellow}
        return [lit(colours.get(name, track), level, light) for name in self._strip_order]

    def _quads(self, pose: CameraPose, s0: np.ndarray, s1: np.ndarray, d0: np.ndarray,
               d1: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """Ground quads between arc lengths s0..s1 and offsets d0..d1, projected; and which
        of the inputs they are (quads reaching behind the near plane are left out)."""
        n = len(s0)
        wx, wy = self.scene.geometry.to_world(np.concatenate([s0, s1, s1, s0]),
                                          np.concatenate([d0, d0, d1, d1]))
        wx, wy = wx.reshape(4, n).T, wy.reshape(4, n).T
        xc, yc, zc = self.cam.to_camera(pose, wx, wy, 0.0)
        keep = (zc >= NEAR_GROUND_M).all(axis=1)
        return list(self.cam.to_fixed(xc[keep], yc[keep], zc[keep])), keep

    def _fill_marks(self, img, pose: CameraPose, s_cam: float, level: float,
                    light: Light) -> None:
        """Asphalt patches, then the dashed lane lines over them; the quads of both are
        projected in one :meth:`_quads` call (the same numbers as one call each)."""
        patches, dashes = self._patch_quads(s_cam), self._dash_quads(s_cam)
        parts = [q for q in (patches, dashes) if q is not None]
        if not parts:
            return
        quads, keep = self._quads(pose, *(np.concatenate([q[k] for q in parts])
                                          for k in range(4)))
        n_patch = 0 if patches is None else len(patches[0])
        kept_patch = int(np.count_nonzero(keep[:n_patch]))
        if patches is not None:
            base = np.array(self.scene.look.asphalt, dtype=np.float64)
            for quad, t in zip(quads[:kept_patch], patches[4][keep[:n_patch]], strict=True):
                cv2.fillConvexPoly(img, quad, lit(base * (1 + t), level, light), cv2.LINE_8,
                                   PinholeCamera.SHIFT)
        if dashes is not None and len(quads) > kept_patch:
            cv2.fillPoly(img, quads[kept_patch:], lit(self._white, level, light), cv2.LINE_AA,
                         PinholeCamera.SHIFT)

    def _dash_quads(self, s_cam: float):
        """(s0, s1, d0, d1) of the lane-line dashes ahead, or None (a road of two lanes)."""
        look, lines = self.scene.look, self._dash_lines
        if not len(lines):
            return None
        period = look.dash_m + look.gap_m
        first = math.floor((s_cam - 2.0) / period) * period
        starts = np.arange(first, s_cam + 130.0, period)
        s0 = np.concatenate([starts] * len(lines))  # np.tile's result
        d = lines.repeat(len(starts))
        s1 = s0 + look.dash_m
        s0 = np.maximum(s0, s_cam + 1.5)  # cut at the near plane instead of dropping
        return s0, np.maximum(s1, s0 + 0.01), d - 0.075, d + 0.075

    def _patch_quads(self, s_cam: float):
        """(s0, s1, d0, d1, tone) of the asphalt patches near the camera, or None."""
        p = self.scene.patches
        win = p.window(s_cam - 30.0, s_cam + 90.0)
        if win.start == win.stop:
            return None
        s0, d, length, width, tone = (p[k][win] for k in ("s", "d", "length", "width", "tone"))
        s1 = s0 + length
        s0 = np.maximum(s0, s_cam + 1.5)
        return s0, np.maximum(s1, s0 + 0.01), d - width / 2, d + width / 2, tone

    def _light_mask(self, pose: CameraPose, light: Light,
                    by_level: dict[int, list[np.ndarray]], headlights: float) -> None:
        mask = self.mask
        mask.fill(LIT)
        if headlights > 0.15:
            self._headlight_pool(mask, pose, headlights)
        for value in sorted(by_level, reverse=True):  # darkest last
            cv2.fillPoly(mask, by_level[value], value, cv2.LINE_8, PinholeCamera.SHIFT)
        if by_level:
            cv2.blur(mask, (5, 3), dst=mask)  # penumbra: shadow edges are never razor sharp

    def _headlight_pool(self, mask: np.ndarray, pose: CameraPose, strength: float) -> None:
        lay = self.scene.layout
        half = 0.5 * lay.lane_width_m + 0.6
        # nested trapezoids ahead of the car (its own frame: forward, left), brightest inside:
        # a soft-edged pool without blurring the whole mask
        for k, grow in enumerate((1.6, 1.25, 1.0)):
            fwd = np.array([3.0, 20.0 + 25.0 * grow, 20.0 + 25.0 * grow, 3.0])
            left = np.array([-1.2 * grow, -half * 2.0 * grow, half * 2.0 * grow, 1.2 * grow])
            wx = pose.x + fwd * pose.cos - left * pose.sin
            wy = pose.y + fwd * pose.sin + left * pose.cos
            poly = self.cam.polygon(pose, wx, wy, 0.0)
            if poly is None:
                continue
            poly[:, 1] -= self.cam.ground_row * PinholeCamera.ONE
            value = int(min(255, LIT * (1.0 + 0.3 * (k + 1) * strength)))
            cv2.fillConvexPoly(mask, poly, value, cv2.LINE_AA, PinholeCamera.SHIFT)

    def _modulate(self, ground: np.ndarray, pose: CameraPose, light: Light) -> None:
        tex = self._surface(pose)
        mod = cv2.multiply(tex, self.mask, scale=1.0 / LIT)
        atten, haze = self._haze(light)
        mod = cv2.multiply(mod, atten, scale=1.0 / 255.0)
        cv2.multiply(ground, cv2.cvtColor(mod, cv2.COLOR_GRAY2BGR), dst=ground,
                     scale=1.0 / 128.0)
        cv2.add(ground, haze, dst=ground)

    def _surface(self, pose: CameraPose) -> np.ndarray:
        out = self._half
        c, s = pose.cos, pose.sin
        for (r0, r1, level, fwd, left), tile in zip(self._bands, self._wrapped, strict=True):
            size = _TILE >> level
            res = _TEXEL_M * (1 << level)
            ox = (pose.x / res) % size
            oy = (pose.y / res) % size
            mu = cv2.addWeighted(fwd, c, left, -s, ox)
            mv = cv2.addWeighted(fwd, s, left, c, oy)
            # far bands sample blurred mip levels: nearest is as good there and cheaper
            interp = cv2.INTER_LINEAR if level < 2 else cv2.INTER_NEAREST
            band = out[r0:r1]
            drawn = cv2.remap(tile, mu, mv, interp, dst=band, borderMode=cv2.BORDER_WRAP)
            if drawn is not band:  # an OpenCV that would not write into the buffer
                band[...] = drawn
        return cv2.resize(out, (self.cam.width, self.rows), interpolation=cv2.INTER_LINEAR)

    def _haze(self, light: Light) -> tuple[np.ndarray, np.ndarray]:
        if self._haze_key != light.key or self._atten is None or self._haze_img is None:
            reach = light.haze_reach_m
            f = 1.0 - np.exp(-self._row_dist / reach)
            f = np.maximum(f, np.clip((self._row_dist - 250.0) / 300.0, 0.0, 1.0))  # far end
            # one row value per image row: rounded to uint8 first, then repeated across
            # (the element-wise clip and cast commute with the repeat: the same images)
            width = self.cam.width
            self._atten = np.repeat(((1.0 - f) * 255.0).astype(np.uint8)[:, None], width, axis=1)
            haze = (f[:, None, None] * light.haze_colour[None, None, :]).clip(0, 255)
            self._haze_img = np.repeat(haze.astype(np.uint8), width, axis=1)
            self._haze_key = light.key
        return self._atten, self._haze_img


def _wrapped_tile(tile: np.ndarray, fwd: np.ndarray, left: np.ndarray,
                  limit: int = 2048) -> np.ndarray:
    """``tile`` repeated so that a band's texture coordinates (an offset below one tile plus
    at most the band's ground radius) fall inside it.

    ``cv2.remap`` takes a slow per-pixel path for every sample outside its source, and with
    one tile nearly every sample is; inside the repeated tile it takes the fast path. The
    repeat is periodic with the tile and BORDER_WRAP still handles what lies beyond (negative
    coordinates, the far bands capped at ``limit`` pixels), so every sample reads the same
    texels with the same weights: the result is byte-identical, about twice as fast.
    """
    size = tile.shape[0]
    radius = float(np.sqrt(fwd.astype(np.float64) ** 2 + left.astype(np.float64) ** 2).max())
    reps = max(1, min(math.ceil((radius + 2.0) / size) + 1, limit // size))
    return np.ascontiguousarray(np.tile(tile, (reps, reps)))
