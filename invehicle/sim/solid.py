"""Convex solids (boxes, frusta, gabled houses) drawn face by face with back-face culling.

For a convex solid, keeping only the faces that point towards the camera is a complete
visibility solution, so vehicles and houses need no depth buffer. Faces are lit by their
normal: sky light from above, direct sun by the angle to the sun.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .lighting import Light, lit
from .project import NEAR_M, CameraPose, PinholeCamera

__all__ = ["box_vertices", "BOX_FACES", "face_level", "draw_solid", "local_to_world"]

# vertex order: bottom (rear-right, rear-left, front-left, front-right), then the same on top;
# every face is listed counter-clockwise as seen from outside
BOX_FACES = {
    "rear": (0, 4, 5, 1), "front": (3, 2, 6, 7), "left": (1, 5, 6, 2),
    "right": (0, 3, 7, 4), "top": (4, 7, 6, 5),
}


def local_to_world(x: float, y: float, heading: float, fwd: np.ndarray,
                   left: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = math.cos(heading), math.sin(heading)
    return x + fwd * c - left * s, y + fwd * s + left * c


def box_vertices(x: float, y: float, heading: float, rear: float, front: float, half_w: float,
                 z0: float, z1: float, top_inset: tuple[float, float, float] = (0, 0, 0)):
    """8 world vertices (N, 3) of a box, optionally narrower on top (rear, front, side inset)."""
    ir, ifr, iw = top_inset
    fwd = np.array([rear, rear, front, front, rear + ir, rear + ir, front - ifr, front - ifr])
    left = np.array([-half_w, half_w, half_w, -half_w,
                     -half_w + iw, half_w - iw, half_w - iw, -half_w + iw])
    wx, wy = local_to_world(x, y, heading, fwd, left)
    wz = np.array([z0] * 4 + [z1] * 4, dtype=np.float64)
    return np.stack([wx, wy, wz], 1)


def face_level(normal: np.ndarray, light: Light) -> float:
    """Light on a face with unit outward ``normal``: sky light from above plus direct sun."""
    ce = math.cos(light.sun_elev)
    sun = np.array([ce * math.cos(light.sun_az), ce * math.sin(light.sun_az),
                    math.sin(light.sun_elev)])
    sky = light.ambient * (0.62 + 0.38 * normal[2])
    return float(sky + light.sun * max(0.0, float(normal @ sun)))


def _normal(pts: np.ndarray) -> np.ndarray:
    """Unit normal of a planar face from its first vertices (plain floats: called per face)."""
    (ax, ay, az), (bx, by, bz), (cx, cy, cz) = pts[0].tolist(), pts[1].tolist(), pts[2].tolist()
    ux, uy, uz, vx, vy, vz = bx - ax, by - ay, bz - az, cx - ax, cy - ay, cz - az
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    length = math.sqrt(nx * nx + ny * ny + nz * nz)
    if length < 1e-9 and len(pts) > 3:
        return _normal(pts[[0, 2, 3]])
    return np.array([nx, ny, nz]) / max(length, 1e-9)


def draw_solid(img: np.ndarray, cam: PinholeCamera, pose: CameraPose, verts: np.ndarray,
               faces: dict[str, tuple[int, ...]], colours: dict[str, tuple], light: Light,
               haze: float, only: tuple[str, ...] | None = None,
               shade: float = 1.0) -> dict[str, np.ndarray]:
    """Draw the camera-facing faces; returns their outward unit normals by name.

    ``colours`` maps face name (or "*") to a base BGR colour; ``shade`` scales the light (e.g.
    inside a tunnel). Faces with no colour are skipped but still reported. The vertices are
    transformed once; only faces crossing the near plane are clipped separately.
    """
    eye = np.array([pose.x, pose.y, cam.h])
    xc, yc, zc = cam.to_camera(pose, verts[:, 0], verts[:, 1], verts[:, 2])
    u, v = cam.to_pixels(xc, yc, zc)
    pix = np.stack([np.rint(u * cam.ONE), np.rint(v * cam.ONE)], 1).astype(np.int32)
    front = zc >= NEAR_M
    shown = {}
    for name, idx in faces.items():
        if only is not None and name not in only:
            continue
        sel = list(idx)
        pts = verts[sel]
        normal = _normal(pts)
        if float(normal @ (pts.mean(axis=0) - eye)) >= 0.0:
            continue  # faces away from the camera
        shown[name] = normal
        base = colours.get(name, colours.get("*"))
        if base is None:
            continue
        if front[sel].all():
            poly = pix[sel]
        else:
            poly = cam.polygon(pose, pts[:, 0], pts[:, 1], pts[:, 2])
            if poly is None:
                continue
        colour = lit(base, face_level(normal, light) * shade, light, haze)
        cv2.fillConvexPoly(img, poly, colour, cv2.LINE_AA, PinholeCamera.SHIFT)
    return shown
