"""Other vehicles as convex solids: an under-body (wheels), a body and a glass cabin, with
tail lights, brake lights, headlights and a number plate.

A sedan, SUV, van or truck is two or three stacked convex solids; drawing the lower one first
is correct because the camera (1.45 m up) never sees a lower part in front of an upper one.
At dusk, in tunnels or when braking, lights also leave a glow for the renderer to add after
exposure.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .lighting import Light, lit
from .project import NEAR_M, CameraPose, PinholeCamera
from .props import Drawable
from .solid import BOX_FACES, draw_solids, stacked_facing
from .traffic import CarView

__all__ = ["VehiclePainter", "Glow"]

Glow = tuple[float, float, float, tuple[float, float, float]]  # u, v, radius px, BGR
_S = PinholeCamera.SHIFT
_GLASS = (75, 62, 52)
_TYRE = (25, 25, 28)
_UNDER = {"*": _TYRE}
_LAMP_SIGN = np.array([[1.0] * 4, [-1.0] * 4, [0.0] * 4])
_LAMP_OFFSET = np.array([[-0.35, -0.05, -0.05, -0.35], [0.35, 0.05, 0.05, 0.35],
                         [-0.26, 0.26, 0.26, -0.26]])


class VehiclePainter:
    """Collects the vehicles in view as depth-tagged draw calls; lights go to ``glows``."""

    def __init__(self, cam: PinholeCamera) -> None:
        self.cam = cam
        self.glows: list[Glow] = []

    def collect(self, pose: CameraPose, cars: list[CarView], light: Light, haze_m: float,
                lights_on: float, shade_of) -> list[Drawable]:
        self.glows = []
        out: list[Drawable] = []
        if not cars:
            return out
        # every car's position projected in one step (the same values as one at a time)
        xcs, _, zcs = self.cam.to_camera(pose, np.array([c.x for c in cars]),
                                         np.array([c.y for c in cars]), 0.0)
        seen: list[tuple[CarView, float]] = []
        for car, x_cam, z in zip(cars, xcs.tolist(), zcs.tolist(), strict=True):
            if z < -car.length or z > 260.0:
                continue
            u = self.cam.cx + self.cam.fx * x_cam / max(z, 0.5)
            if z > 2.0 and not -0.8 * self.cam.width < u < 1.8 * self.cam.width:
                continue
            seen.append((car, z))
        if not seen:
            return out
        # every box of every car in view, and their lamp quads, built, projected and tested
        # for facing in one step: each vertex's and each face's arithmetic is the one a car
        # by car (or part by part) construction and projection does, so the same pixels
        cam = self.cam
        allv, looks, n_boxes = _car_points(pose, seen)
        xc, yc, zc = cam.to_camera(pose, allv[:, 0], allv[:, 1], allv[:, 2])
        pix = cam.to_fixed(xc, yc, zc)
        front = zc >= NEAR_M
        total = 8 * len(looks)  # box vertices first, then 12 lamp points per car
        verts = allv[:total].reshape(-1, 8, 3)
        boxes = [(v, BOX_FACES, c) for v, c in zip(verts, looks, strict=True)]
        normals, facing, levels = stacked_facing(verts, BOX_FACES,
                                                 np.array([pose.x, pose.y, cam.h]), light)
        box, lamp = 0, total
        for (car, z), nb in zip(seen, n_boxes, strict=True):
            at, nv = 8 * box, 8 * nb
            lamps = slice(lamp, lamp + 12)
            out.append((max(z, 0.1), self._car_fn(
                pose, car, z, light, haze_m, lights_on, shade_of(car), boxes[box:box + nb],
                (pix[at:at + nv], front[at:at + nv]), normals[box:box + nb],
                facing[box:box + nb], levels[box:box + nb], allv[lamps].reshape(3, 4, 3),
                zc[lamps].reshape(3, 4), pix[lamps].reshape(3, 4, 2))))
            box, lamp = box + nb, lamp + 12
        return out

    def _car_fn(self, pose, car: CarView, z: float, light: Light, haze_m: float,
                lights_on: float, shade: float, boxes, projected, normals, facing, levels,
                quads: np.ndarray, lamp_zc: np.ndarray, lamp_pix: np.ndarray):
        """Draw call for one car: its boxes (with their projection, normals, facing test
        and face levels) and its lamp quads (world corners, depths, fixed-point pixels)."""
        haze = 1.0 - math.exp(-max(z, 0.0) / haze_m)

        def draw(img: np.ndarray) -> None:
            draw_solids(img, self.cam, pose, boxes, light, haze, shade, projected=projected,
                        normals=normals, facing=facing, levels=levels)
            self._lamps(img, pose, car, light, haze, lights_on, z, quads, lamp_zc, lamp_pix)
        return draw

    def _lamps(self, img, pose, car: CarView, light: Light, haze: float,
               lights_on: float, z: float, quads: np.ndarray, zc: np.ndarray,
               pix: np.ndarray) -> None:
        """Tail/brake lights and plate on the rear, headlights on the front (if facing us):
        ``quads`` their world corners, ``zc`` and ``pix`` their depths and fixed-point pixels
        (projected with the body); quads near or behind the near plane are clipped."""
        cam = self.cam
        facing = _facing(pose, car)
        if z < 4.0 or zc.min() < 0.5:
            polys = [cam.polygon(pose, quads[k, :, 0], quads[k, :, 1], quads[k, :, 2])
                     for k in range(3)]
        else:
            polys = list(pix)
        if facing > 0:
            lamp = (215, 235, 240)
        else:
            lamp = (40, 40, 235) if car.braking else (30, 30, 160)
        bright = light.ambient + light.sun * 0.5
        on = lights_on > 0.3 or (car.braking and facing < 0)
        colour = lit(lamp, max(bright, 1.6 if on else 0.0), light, haze * 0.5)
        for poly in polys[:2]:
            if poly is None:
                continue
            cv2.fillConvexPoly(img, poly, colour, cv2.LINE_AA, _S)
            if on:
                c = poly.mean(axis=0) / PinholeCamera.ONE
                radius = max(2.0, 0.45 * cam.fx / max(z, 1.0)) * (2.2 if facing > 0 else 1.3)
                self.glows.append((float(c[0]), float(c[1]), radius,
                                   (200.0, 230.0, 255.0) if facing > 0 else (40.0, 40.0, 255.0)))
        if facing < 0 and polys[2] is not None:
            cv2.fillConvexPoly(img, polys[2], lit((215, 215, 215), bright, light, haze),
                               cv2.LINE_AA, _S)


def _facing(pose: CameraPose, car: CarView) -> float:
    """> 0 where the camera sees the car's front, < 0 its rear."""
    return (pose.x - car.x) * math.cos(car.heading) + (pose.y - car.y) * math.sin(car.heading)


# a box: (rear, front, half width, z0, z1, top inset (rear, front, side)), in the car's frame
_Box = tuple[float, float, float, float, float, tuple[float, float, float]]
_NONE = (0.0, 0.0, 0.0)
_BELT = {"sedan": 0.95, "suv": 1.05, "van": 1.15}


def _boxes(car: CarView, hl: float, hw: float, z: float) -> tuple[list[_Box], list[dict]]:
    """A car's boxes and their colours: under-body, body and cabin (a truck: body and cab);
    beyond 70 m (a car is then < 25 px wide at 640x480) one box, as level of detail."""
    body, height = car.colour, car.height
    if z >= 70.0:
        return [(-hl, hl, hw, 0.15, height * 0.85, (0.4, 0.6, 0.1))], [{"*": body}]
    boxes = [(-hl + 0.5, hl - 0.5, hw - 0.08, 0.0, 0.42, _NONE)]
    if car.kind == "truck":
        boxes += [(-hl, hl - 2.2, hw, 0.55, height, _NONE),
                  (hl - 2.1, hl, hw - 0.1, 0.45, height * 0.8, _NONE)]
        return boxes, [_UNDER, {"*": body}, {"*": (200, 200, 205), "front": _GLASS}]
    belt = _BELT[car.kind]
    if car.kind == "van":
        inset = (0.15, 0.9, 0.08)
        rear, front = -hl, hl - 0.2
    else:
        inset = (0.3, 0.45, 0.14)
        rear, front = -hl + (0.7 if car.kind == "sedan" else 0.35), hl - 1.5
    boxes += [(-hl, hl, hw, 0.3, belt, _NONE), (rear, front, hw - 0.06, belt, height, inset)]
    return boxes, [_UNDER, {"*": body}, {"*": _GLASS, "top": body}]


def _car_points(pose: CameraPose, seen: list[tuple[CarView, float]],
                ) -> tuple[np.ndarray, list[dict], list[int]]:
    """World points (P, 3) of every car in view: the 8 vertices of each of their boxes (all
    cars' boxes first, in order), then per car the 12 corners of its two lamps and its
    plate on the end facing us; with the boxes' colours and each car's number of boxes.

    The car-frame coordinates are sums of Python floats (a box's rear/front with its top
    inset, its half width with the side inset), and the rotation into the world is x + fwd
    cos - left sin, y + fwd sin + left cos with ``math``'s cos and sin of each car's heading,
    element by element: the numbers the per-car construction this replaced gave
    (tools/render_digest.py), in one set of array operations for all cars.
    """
    fwd: list[float] = []
    left: list[float] = []
    up: list[float] = []
    looks: list[dict] = []
    n_boxes: list[int] = []
    lamp_fwd: list[float] = []
    lamp_up: list[tuple] = []
    half_w: list[float] = []
    for car, z in seen:
        hl, hw = car.length / 2, car.width / 2
        boxes, colours = _boxes(car, hl, hw, z)
        for rear, front, w, z0, z1, (ir, ifr, iw) in boxes:
            fwd += [rear, rear, front, front, rear + ir, rear + ir, front - ifr, front - ifr]
            left += [-w, w, w, -w, -w + iw, w - iw, w - iw, -w + iw]
            up += [z0, z0, z0, z0, z1, z1, z1, z1]
        looks += colours
        n_boxes.append(len(boxes))
        lamp_fwd.append(hl + 0.01 if _facing(pose, car) > 0 else -hl - 0.01)
        lamp_up.append(_LAMP_Z_TRUCK if car.kind == "truck" else _LAMP_Z)
        half_w.append(hw)
    n_cars = len(seen)
    n_box_pts = len(fwd)
    points = np.empty((n_box_pts + 12 * n_cars, 3))
    f = np.empty(len(points))
    lt = np.empty(len(points))
    f[:n_box_pts] = fwd
    lt[:n_box_pts] = left
    points[:n_box_pts, 2] = up
    # hw - 0.35 .. (right lamp), 0.35 - hw .. (left lamp), -0.26 .. 0.26 (plate): as
    # hw * sign + offset, which is exact (x * +-1 and x * 0 are), so the same numbers
    lat = np.array(half_w)[:, None, None] * _LAMP_SIGN + _LAMP_OFFSET
    lt[n_box_pts:] = lat.reshape(-1)
    f[n_box_pts:] = np.repeat(np.array(lamp_fwd), 12)
    points[n_box_pts:, 2] = np.array(lamp_up).reshape(-1)
    heading = [car.heading for car, _ in seen]
    per_car = np.array([[car.x for car, _ in seen], [car.y for car, _ in seen],
                        [math.cos(h) for h in heading], [math.sin(h) for h in heading]])
    counts = np.array([8 * nb for nb in n_boxes])
    # each car's row repeated over its box vertices, then over its 12 lamp points
    x, y, c, s = np.concatenate([np.repeat(per_car, counts, axis=1),
                                 np.repeat(per_car, 12, axis=1)], axis=1)
    points[:, 0] = x + f * c - lt * s
    points[:, 1] = y + f * s + lt * c
    return points, looks, n_boxes


_LAMP_Z = (0.75, 0.75, 0.92, 0.92) * 2 + (0.45, 0.45, 0.58, 0.58)
_LAMP_Z_TRUCK = (0.7, 0.7, 0.95, 0.95) * 2 + (0.45, 0.45, 0.58, 0.58)
