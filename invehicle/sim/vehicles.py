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
from .solid import BOX_FACES, batch_facing, box_stack, box_vertices, draw_solids, local_to_world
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
        # every box of every car in view, and their lamp quads, projected and tested for
        # facing in one step: each vertex's and each face's arithmetic is the one a car by
        # car (or part by part) projection does, so the same pixels
        parts = []
        for car, z in seen:
            hl, hw = car.length / 2, car.width / 2
            # level of detail: beyond 70 m (a car is then < 25 px wide at 640x480) one box
            solids = (self._solids(car, hl, hw, car.height) if z < 70.0
                      else self._far_solid(car, hl, hw))
            parts.append((solids, self._lamp_quads(pose, car, hl, hw)))
        cam = self.cam
        allv = np.concatenate([a for solids, quads in parts
                               for a in [v for v, _ in solids] + [quads.reshape(12, 3)]])
        xc, yc, zc = cam.to_camera(pose, allv[:, 0], allv[:, 1], allv[:, 2])
        pix = cam.to_fixed(xc, yc, zc)
        front = zc >= NEAR_M
        boxes = [(v, BOX_FACES, c) for solids, _ in parts for v, c in solids]
        normals, facing = batch_facing(boxes, np.array([pose.x, pose.y, cam.h]))
        at, box = 0, 0
        for (car, z), (solids, quads) in zip(seen, parts, strict=True):
            nv, nb = 8 * len(solids), len(solids)
            lamps = slice(at + nv, at + nv + 12)
            out.append((max(z, 0.1), self._car_fn(
                pose, car, z, light, haze_m, lights_on, shade_of(car), boxes[box:box + nb],
                (pix[at:at + nv], front[at:at + nv]), normals[box:box + nb],
                facing[box:box + nb], quads, zc[lamps].reshape(3, 4),
                pix[lamps].reshape(3, 4, 2))))
            at, box = at + nv + 12, box + nb
        return out

    def _car_fn(self, pose, car: CarView, z: float, light: Light, haze_m: float,
                lights_on: float, shade: float, boxes, projected, normals, facing,
                quads: np.ndarray, lamp_zc: np.ndarray, lamp_pix: np.ndarray):
        """Draw call for one car: its boxes (with their projection, normals and facing
        test) and its lamp quads (world corners, depths, fixed-point pixels)."""
        haze = 1.0 - math.exp(-max(z, 0.0) / haze_m)

        def draw(img: np.ndarray) -> None:
            draw_solids(img, self.cam, pose, boxes, light, haze, shade, projected=projected,
                        normals=normals, facing=facing)
            self._lamps(img, pose, car, light, haze, lights_on, z, quads, lamp_zc, lamp_pix)
        return draw

    @staticmethod
    def _far_solid(car: CarView, hl: float, hw: float):
        box = box_vertices(car.x, car.y, car.heading, -hl, hl, hw, 0.15, car.height * 0.85,
                           (0.4, 0.6, 0.1))
        return [(box, {"*": car.colour})]

    def _solids(self, car: CarView, hl: float, hw: float, height: float):
        """Under-body, body and cabin (a truck: body and cab); their vertices are built in one
        step (:func:`box_stack`)."""
        body = car.colour
        none = (0.0, 0.0, 0.0)
        boxes = [(-hl + 0.5, hl - 0.5, hw - 0.08, 0.0, 0.42, none)]
        if car.kind == "truck":
            boxes += [(-hl, hl - 2.2, hw, 0.55, height, none),
                      (hl - 2.1, hl, hw - 0.1, 0.45, height * 0.8, none)]
            looks = [_UNDER, {"*": body}, {"*": (200, 200, 205), "front": _GLASS}]
        else:
            belt = {"sedan": 0.95, "suv": 1.05, "van": 1.15}[car.kind]
            if car.kind == "van":
                inset = (0.15, 0.9, 0.08)
                rear, front = -hl, hl - 0.2
            else:
                inset = (0.3, 0.45, 0.14)
                rear, front = -hl + (0.7 if car.kind == "sedan" else 0.35), hl - 1.5
            boxes += [(-hl, hl, hw, 0.3, belt, none),
                      (rear, front, hw - 0.06, belt, height, inset)]
            looks = [_UNDER, {"*": body}, {"*": _GLASS, "top": body}]
        verts = box_stack(car.x, car.y, car.heading, boxes)
        return list(zip(verts, looks, strict=True))

    @staticmethod
    def _lamp_quads(pose, car: CarView, hl: float, hw: float) -> np.ndarray:
        """World corners (3, 4, 3) of the two lamps and the plate on the end facing us."""
        end = hl + 0.01 if _facing(pose, car) > 0 else -hl - 0.01
        z0, z1 = (0.75, 0.92) if car.kind != "truck" else (0.7, 0.95)
        # hw - 0.35 .. (right lamp), 0.35 - hw .. (left lamp), -0.26 .. 0.26 (plate): as
        # hw * sign + offset, which is exact (x * +-1 and x * 0 are), so the same numbers
        lat = hw * _LAMP_SIGN + _LAMP_OFFSET
        out = np.empty((3, 4, 3))
        out[..., 0], out[..., 1] = local_to_world(car.x, car.y, car.heading,
                                                  np.full((3, 4), end), lat)
        out[..., 2] = ((z0, z0, z1, z1), (z0, z0, z1, z1), (0.45, 0.45, 0.58, 0.58))
        return out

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


