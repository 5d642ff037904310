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

__all__ = ["BOX_FACES", "face_levels", "face_normals", "draw_solids", "stacked_facing"]

# vertex order: bottom (rear-right, rear-left, front-left, front-right), then the same on top;
# every face is listed counter-clockwise as seen from outside
BOX_FACES = {
    "rear": (0, 4, 5, 1), "front": (3, 2, 6, 7), "left": (1, 5, 6, 2),
    "right": (0, 3, 7, 4), "top": (4, 7, 6, 5),
}


_SUN: tuple = (None, None)  # (light, its sun direction): one tuple, swapped atomically


def _sun_vector(light: Light) -> np.ndarray:
    global _SUN
    cached = _SUN
    if cached[0] is light:
        return cached[1]
    ce = math.cos(light.sun_elev)
    sun = np.array([ce * math.cos(light.sun_az), ce * math.sin(light.sun_az),
                    math.sin(light.sun_elev)])
    _SUN = (light, sun)
    return sun


def face_levels(normals: np.ndarray, light: Light) -> list:
    """Light on faces with unit outward ``normals`` (..., 3): sky light from above plus
    direct sun, as nested lists of floats of shape (...).

    sky = ambient (0.62 + 0.38 z), plus sun times the positive part of the dot product with
    the sun, whose three products numpy sums over the last axis in order ((x sx + y sy) +
    z sz): numpy's BLAS dot's answer on this machine, the arithmetic the frames were made
    with, without depending on which BLAS kernel a CPU gets (one that fused a multiply and
    an add would move the last bit of some levels)."""
    sun = _sun_vector(light)
    dot = (normals * sun).sum(axis=-1)
    np.maximum(dot, 0.0, out=dot)
    dot *= light.sun
    level = normals[..., 2] * 0.38
    level += 0.62
    level *= light.ambient
    level += dot
    return level.tolist()


class _FaceTable:
    """Index arrays of a faces dict, computed once per dict (faces are a few fixed shapes)."""

    __slots__ = ("names", "lists", "first", "index")

    def __init__(self, faces: dict[str, tuple[int, ...]]) -> None:
        self.names = list(faces)
        self.lists = [list(faces[n]) for n in self.names]
        self.first = np.array([[f[0], f[1], f[2]] for f in self.lists])
        self.index = [np.array(f) for f in self.lists]


_TABLES: dict[tuple, _FaceTable] = {}  # one entry per distinct shape (a handful)
_BY_ID: dict[int, tuple[dict, _FaceTable]] = {}  # the same, found by the dict's identity


def _table(faces: dict[str, tuple[int, ...]]) -> _FaceTable:
    hit = _BY_ID.get(id(faces))
    if hit is not None and hit[0] is faces:
        return hit[1]
    key = tuple(faces.items())
    table = _TABLES.get(key)
    if table is None:
        table = _TABLES[key] = _FaceTable(faces)
    if len(_BY_ID) < 256:  # the faces dicts are module constants; keep them alive here
        _BY_ID[id(faces)] = (faces, table)
    return table


def face_normals(verts: np.ndarray, faces: dict[str, tuple[int, ...]]):
    """(a point of each face, its outward unit normal), for a solid's faces (pass them to
    :func:`draw_solids` for solids that do not move)."""
    table = _table(faces)
    p0 = verts[table.first[:, 0]]
    a = verts[table.first[:, 1]] - p0
    b = verts[table.first[:, 2]] - p0
    n = np.empty_like(a)
    n[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    n[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    n[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    n /= np.maximum(np.sqrt((n * n).sum(axis=1)), 1e-9)[:, None]
    return p0, n


def draw_solids(img: np.ndarray, cam: PinholeCamera, pose: CameraPose,
                solids: list[tuple[np.ndarray, dict[str, tuple[int, ...]], dict[str, tuple]]],
                light: Light, haze: float, shade: float = 1.0,
                projected: tuple[np.ndarray, np.ndarray] | None = None,
                normals: list[tuple[np.ndarray, np.ndarray]] | None = None,
                facing: list[list[bool]] | None = None,
                levels: list[list[float]] | None = None,
                ) -> list[dict[str, np.ndarray]]:
    """Draw several solids in order (lower ones first); all their vertices are projected in
    one step and every face's normal and facing test is vectorised (plain array arithmetic:
    np.cross costs more than the whole test on arrays this small). Only faces crossing the
    near plane are clipped separately. ``facing``, with ``normals``: the facing test's
    result per solid and face, if the caller did it already (:func:`stacked_facing`);
    ``levels``, with ``normals``: their :func:`face_levels` per solid and face, likewise."""
    if projected is None:
        allv = np.concatenate([v for v, _, _ in solids]) if len(solids) > 1 else solids[0][0]
        xc, yc, zc = cam.to_camera(pose, allv[:, 0], allv[:, 1], allv[:, 2])
        pix = cam.to_fixed(xc, yc, zc)
        front = zc >= NEAR_M
    else:
        pix, front = projected
    if normals is None or facing is None:
        eye = np.array([pose.x, pose.y, cam.h])
        if normals is None and len(solids) > 1 and _one_shape(solids):
            normals, facing, levels = stacked_facing(np.stack([v for v, _, _ in solids]),
                                                     solids[0][1], eye, light)
        else:
            if normals is None:
                normals = [face_normals(verts, faces) for verts, faces, _ in solids]
            # any point of a face's plane will do for the facing test
            facing = [(((p0 - eye) * n).sum(axis=1) < 0.0).tolist() for p0, n in normals]
    if levels is None:
        levels = [face_levels(n, light) for _, n in normals]
    out, base_index = [], 0
    in_front = front.tolist()  # per vertex; a face needs no clipping if all of its are
    everywhere = all(in_front)  # the common case: no face is clipped
    for s, (verts, faces, colours) in enumerate(solids):
        table = _table(faces)
        n = normals[s][1]
        own = pix[base_index:base_index + len(verts)] if base_index else pix
        shown: dict[str, np.ndarray] = {}
        for k, visible in enumerate(facing[s]):
            if not visible:
                continue
            name = table.names[k]
            shown[name] = n[k]
            colour = colours.get(name, colours.get("*"))
            if colour is None:
                continue
            if everywhere or all(in_front[base_index + j] for j in table.lists[k]):
                poly = own[table.index[k]]
            else:
                pts = verts[table.lists[k]]
                poly = cam.polygon(pose, pts[:, 0], pts[:, 1], pts[:, 2])
                if poly is None:
                    continue
            fill = lit(colour, levels[s][k] * shade, light, haze)
            cv2.fillConvexPoly(img, poly, fill, cv2.LINE_AA, PinholeCamera.SHIFT)
        out.append(shown)
        base_index += len(verts)
    return out


def _one_shape(solids) -> bool:
    """All solids have the same faces and vertex count (a vehicle's boxes)."""
    verts0, faces0, _ = solids[0]
    return all(f is faces0 and len(v) == len(verts0) for v, f, _ in solids)


def stacked_facing(verts: np.ndarray, faces: dict[str, tuple[int, ...]], eye: np.ndarray,
                   light: Light | None = None,
                   ) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[list[bool]], list | None]:
    """:func:`face_normals` and the facing test of solids of one shape, their vertices one
    (solids, vertices, 3) array, all with ``faces``, seen from ``eye``: the same element-wise
    arithmetic as solid by solid (each sum is still over one face's three products, in
    order), in one set of array operations instead of one per solid; with ``light``, also
    every face's :func:`face_levels` (else None)."""
    table = _table(faces)
    p0 = verts[:, table.first[:, 0]]
    a = verts[:, table.first[:, 1]] - p0
    b = verts[:, table.first[:, 2]] - p0
    n = np.empty_like(a)
    n[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    n[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    n[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    n /= np.maximum(np.sqrt((n * n).sum(axis=2)), 1e-9)[..., None]
    facing = (((p0 - eye) * n).sum(axis=2) < 0.0).tolist()
    levels = None if light is None else face_levels(n, light)
    return list(zip(p0, n, strict=True)), facing, levels
