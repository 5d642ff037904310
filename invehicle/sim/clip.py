"""Sutherland-Hodgman clipping of small polygons against the near plane, on Python floats.

A frame's shadows reach behind the camera: a few of their polygons, and now and then a face
of a solid, cross the near plane and must be clipped. The arithmetic is done on Python floats
(read out of the arrays with ``tolist``), which are the same IEEE doubles as numpy's float64
scalars, so every clipped vertex (``f = (near - zi) / (zj - zi)``, ``xi + f * (xj - xi)``) is
the one a loop over numpy scalars gives, at a fraction of the cost; several polygons are
clipped in one call so that their vertices can be projected together. Written by hand:
OpenCV clips only in 2-D, and no library at hand clips 3-D polygons against a plane.
"""

from __future__ import annotations

import numpy as np

__all__ = ["clip_near", "clip_near_rows"]


def _clip_into(out_x: list, out_y: list, out_z: list, xs: list, ys: list, zs: list,
               near: float) -> int:
    """Append the clipped polygon of one row to the outputs; return its vertex count."""
    n = len(zs)
    before = len(out_z)
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        zi, zj = zs[i], zs[j]
        if zi >= near:
            out_x.append(xs[i])
            out_y.append(ys[i])
            out_z.append(zi)
        if (zi >= near) != (zj >= near):
            f = (near - zi) / (zj - zi)
            xi, yi = xs[i], ys[i]
            out_x.append(xi + f * (xs[j] - xi))
            out_y.append(yi + f * (ys[j] - yi))
            out_z.append(near)
    return len(out_z) - before


def clip_near(xc: np.ndarray, yc: np.ndarray, zc: np.ndarray,
              near: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One polygon's camera coordinates (k,) clipped against z = ``near`` (x, y, z)."""
    out_x: list[float] = []
    out_y: list[float] = []
    out_z: list[float] = []
    _clip_into(out_x, out_y, out_z, xc.tolist(), yc.tolist(), zc.tolist(), near)
    return np.array(out_x), np.array(out_y), np.array(out_z)


def clip_near_rows(xc: np.ndarray, yc: np.ndarray, zc: np.ndarray,
                   near: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """m polygons of k vertices each, camera coordinates (m, k), clipped against z = ``near``:
    the clipped vertices of all of them concatenated (x, y, z, 1-D) and each one's count."""
    out_x: list[float] = []
    out_y: list[float] = []
    out_z: list[float] = []
    counts = [_clip_into(out_x, out_y, out_z, xs, ys, zs, near)
              for xs, ys, zs in zip(xc.tolist(), yc.tolist(), zc.tolist(), strict=True)]
    return np.array(out_x), np.array(out_y), np.array(out_z), counts
