"""The pinhole camera of calib/camera.toml on a flat road: world -> pixels, pixels -> ground.

World frame: x, y on the road plane, z up, yaw counter-clockwise from x. Camera frame (OpenCV):
x right, y down, z forward, pitched nose-down by the calibrated pitch. Because the road is
flat and the camera rides at a fixed height and pitch, the ground point under every pixel
(forward and left distance from the lens) is fixed: :class:`PinholeCamera` computes it once,
which is what makes texturing the road a single ``cv2.remap`` per frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..camera.calib import CameraCalib
from .arrays import scalar
from .clip import clip_near, clip_near_rows

__all__ = ["NEAR_M", "CameraPose", "PinholeCamera"]

NEAR_M = 0.3  # near clipping distance along the optical axis
_LIMIT = 20000.0  # pixel coordinates are clamped here before fixed-point conversion
_F8 = np.dtype(np.float64)


@dataclass(frozen=True, slots=True)
class CameraPose:
    """Lens position on the road plane (m) and the heading it looks along (rad)."""

    x: float
    y: float
    yaw: float
    # computed once: every projection of a frame reads them (hundreds of times)
    cos: float = field(init=False, repr=False, compare=False)
    sin: float = field(init=False, repr=False, compare=False)
    # x, y, cos and sin as 0-d arrays, for the array paths (see :func:`~invehicle.sim.arrays.scalar`)
    arrays: tuple[np.ndarray, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "cos", math.cos(self.yaw))
        object.__setattr__(self, "sin", math.sin(self.yaw))
        object.__setattr__(self, "arrays", tuple(
            scalar(v) for v in (self.x, self.y, self.cos, self.sin)))


def _is_f8(value) -> bool:
    """``value`` is a float64 array (0-d constants keep its arithmetic: :func:`~invehicle.sim.arrays.scalar`)."""
    return type(value) is np.ndarray and value.dtype is _F8


class _Constants:
    """The projection's constants, all plain floats or all 0-d float64 arrays."""

    __slots__ = ("h", "cp", "sp", "fx", "fy", "cx", "cy", "fx_one", "fy_one", "half_near",
                 "unit", "limit", "neg_limit", "limit_one", "neg_limit_one")

    def __init__(self, **values) -> None:
        for name in self.__slots__:
            setattr(self, name, values[name])


class PinholeCamera:
    """Projection for one calibrated camera; fixed-point output uses ``SHIFT`` fraction bits."""

    SHIFT = 2
    ONE = 1 << SHIFT

    def __init__(self, calib: CameraCalib) -> None:
        self.calib = calib
        self.width, self.height = calib.width, calib.height
        self.fx, self.fy, self.cx, self.cy = calib.fx, calib.fy, calib.cx, calib.cy
        self.h = calib.mount_height_m
        self.cp, self.sp = math.cos(calib.pitch_rad), math.sin(calib.pitch_rad)
        self.horizon_v = self.cy - self.fy * math.tan(calib.pitch_rad)
        self.ground_row = min(max(int(math.floor(self.horizon_v)) + 1, 0), self.height - 1)
        self.forward, self.left = self._ground_maps()
        # for to_fixed, per number of dimensions: (cx, cy) shaped to add to u and v stacked
        # on a first axis, and the axes that view (..., 2) points as u and v stacked so
        self._centre = {nd: np.array([self.cx, self.cy]).reshape((2,) + (1,) * nd)
                        for nd in range(1, 5)}
        # the same in fixed-point units: to_fixed scales by ONE (a power of two) up front
        self._fx_one, self._fy_one = self.fx * self.ONE, self.fy * self.ONE
        self._centre_one = {nd: c * self.ONE for nd, c in self._centre.items()}
        self._uv_axes = {nd: (nd,) + tuple(range(nd)) for nd in range(1, 5)}
        # the constants of the projection as plain floats and as 0-d float64 arrays, the
        # latter for float64 operands (see :func:`~invehicle.sim.arrays.scalar`)
        self._kf = _Constants(
            h=self.h, cp=self.cp, sp=self.sp, fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy, fx_one=self._fx_one,
            fy_one=self._fy_one, half_near=NEAR_M * 0.5, unit=1.0, limit=_LIMIT,
            neg_limit=-_LIMIT, limit_one=_LIMIT * self.ONE, neg_limit_one=-_LIMIT * self.ONE)
        self._k0 = _Constants(**{name: scalar(getattr(self._kf, name))
                                 for name in _Constants.__slots__})

    def pose_of(self, x: float, y: float, yaw: float) -> CameraPose:
        """The lens pose of a vehicle whose rear axle is at (x, y) heading ``yaw``."""
        fwd = self.calib.mount_forward_m
        return CameraPose(x + fwd * math.cos(yaw), y + fwd * math.sin(yaw), yaw)

    def _ground_maps(self) -> tuple[np.ndarray, np.ndarray]:
        rows = np.arange(self.ground_row, self.height, dtype=np.float64) + 0.5
        cols = np.arange(self.width, dtype=np.float64) + 0.5
        ny = (rows - self.cy) / self.fy
        nx = (cols - self.cx) / self.fx
        down = ny * self.cp + self.sp  # ray components in the level (unpitched) frame
        ahead = -ny * self.sp + self.cp
        t = self.h / np.maximum(down, 1e-6)
        forward = np.repeat((t * ahead)[:, None], self.width, axis=1)
        left = -(t[:, None] * nx[None, :])
        return forward.astype(np.float32), left.astype(np.float32)

    def row_distance(self) -> np.ndarray:
        """Forward ground distance (m) of each ground row at the image centre column."""
        return self.forward[:, self.width // 2].astype(np.float64)

    def to_camera(self, pose: CameraPose, x: np.ndarray, y: np.ndarray,
                  z: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World points -> camera coordinates (x right, y down, z forward), metres.

        ahead = dx cos + dy sin, right = dx sin - dy cos (-left, exactly: negation is exact),
        zc = down sp + ahead cp, yc = down cp - ahead sp. Written with in-place operations
        where the shapes allow, and with the pose's and camera's constants as 0-d arrays
        where every operand is float64 (:func:`~invehicle.sim.arrays.scalar`): the same IEEE operations per
        element (sums commuted), without the temporaries and the scalar conversions; this
        runs a few dozen times per frame, mostly on small arrays, where each shows.
        """
        if (type(x) is not np.ndarray or type(y) is not np.ndarray or x.shape != y.shape
                or not x.ndim):
            dx, dy = x - pose.x, y - pose.y
            right, ahead = dx * pose.sin - dy * pose.cos, dx * pose.cos + dy * pose.sin
        else:
            px, py, cos, sin = (pose.arrays if x.dtype is _F8 and y.dtype is _F8
                                else (pose.x, pose.y, pose.cos, pose.sin))
            dx, dy = x - px, y - py
            ahead = dx * cos
            t = dy * sin
            ahead += t
            right = dx * sin
            np.multiply(dy, cos, out=t)
            right -= t
        zc, yc = self.lift(ahead, (self._k0 if _is_f8(z) else self._kf).h - z)
        return right, yc, zc

    def lift(self, ahead: np.ndarray, down) -> tuple[np.ndarray, np.ndarray]:
        """Camera z and y of points ``ahead`` of the lens (m, level) and ``down`` below it:
        :meth:`to_camera` for points whose ``ahead`` is known already (columns of points at
        several heights over one ground point share it)."""
        if type(ahead) is not np.ndarray or (type(down) is np.ndarray
                                             and down.shape != ahead.shape):
            return down * self.sp + ahead * self.cp, down * self.cp - ahead * self.sp
        k = self._k0 if ahead.dtype is _F8 else self._kf
        # a number below the lens meets plain floats; an array, the constants chosen
        kd = k if _is_f8(down) else self._kf
        zc = ahead * k.cp
        zc += down * kd.sp
        yc = ahead * k.sp
        np.subtract(down * kd.cp, yc, out=yc)
        return zc, yc

    def to_pixels(self, xc: np.ndarray, yc: np.ndarray,
                  zc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera coordinates (z > 0) -> float pixel coordinates, clamped far outside.

        u = cx + (fx xc) / max(zc, near/2), clamped to +-_LIMIT with np.minimum/np.maximum
        rather than np.clip (several times less overhead on small arrays); in place where the
        shapes allow, and with 0-d constants for float64 operands, as in :meth:`to_camera`.
        """
        k = self._k0 if _is_f8(xc) and _is_f8(yc) and _is_f8(zc) else self._kf
        inv = np.maximum(zc, k.half_near)
        np.divide(k.unit, inv, out=inv)
        if type(xc) is not np.ndarray or xc.shape != inv.shape or yc.shape != inv.shape:
            u = np.minimum(np.maximum(k.cx + k.fx * xc * inv, k.neg_limit), k.limit)
            v = np.minimum(np.maximum(k.cy + k.fy * yc * inv, k.neg_limit), k.limit)
            return u, v
        u = k.fx * xc
        u *= inv
        u += k.cx
        np.maximum(u, k.neg_limit, out=u)
        np.minimum(u, k.limit, out=u)
        v = k.fy * yc
        v *= inv
        v += k.cy
        np.maximum(v, k.neg_limit, out=v)
        np.minimum(v, k.limit, out=v)
        return u, v

    def to_fixed(self, xc: np.ndarray, yc: np.ndarray, zc: np.ndarray,
                 shift_v: int = 0) -> np.ndarray:
        """Camera coordinates of any shape S -> int32 fixed-point pixels of shape S + (2,):
        ``fixed_grid(*to_pixels(xc, yc, zc), shift_v)`` in half the array operations.

        u and v are computed stacked in one (2, ...) array, so the offset, clamp, scaling and
        rounding are one call each for both, and the rounding writes the int32 points
        directly (through a transposed view); per element these are the same IEEE operations
        in the same order (fx xc, times 1 / max(zc, near/2), plus cx, clamped, times ONE,
        rounded to even, cast; the times ONE folded into the constants, which is exact), so
        the points are the same. Inputs of different shapes (broadcasting) or of more
        dimensions take the two-step path.
        """
        shape = zc.shape if type(zc) is np.ndarray else ()
        if (type(xc) is not np.ndarray or xc.shape != shape or yc.shape != shape
                or len(shape) not in self._centre):
            return self.fixed_grid(*self.to_pixels(xc, yc, zc), shift_v)
        k = self._k0 if xc.dtype is _F8 and _is_f8(yc) and zc.dtype is _F8 else self._kf
        inv = np.maximum(zc, k.half_near)
        np.divide(k.unit, inv, out=inv)
        # scaled by ONE from the start: multiplying by a power of two is exact and commutes
        # with every rounding here (x ONE fx, x inv, + ONE cx, the clamp at ONE _LIMIT), so
        # these are the values of ((fx xc inv + cx) clamped) x ONE, one operation fewer
        uv = np.empty((2,) + shape)
        np.multiply(xc, k.fx_one, out=uv[0])
        np.multiply(yc, k.fy_one, out=uv[1])
        uv *= inv
        uv += self._centre_one[len(shape)]
        np.maximum(uv, k.neg_limit_one, out=uv)
        np.minimum(uv, k.limit_one, out=uv)
        pts = np.empty(shape + (2,), np.int32)
        np.rint(uv, out=pts.transpose(self._uv_axes[len(shape)]), casting="unsafe")
        if shift_v:
            pts[..., 1] -= shift_v
        return pts

    def fixed(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Float pixels -> int32 (N, 2) fixed-point points for cv2 drawing with ``SHIFT``."""
        pts = np.empty((len(u), 2), dtype=np.int32)
        pts[:, 0] = np.rint(u * self.ONE)
        pts[:, 1] = np.rint(v * self.ONE)
        return pts

    def polygon(self, pose: CameraPose, x: np.ndarray, y: np.ndarray,
                z: np.ndarray | float) -> np.ndarray | None:
        """One world polygon -> fixed-point image polygon, clipped at the near plane."""
        xc, yc, zc = self.to_camera(pose, x, y, z)
        if zc.min() < NEAR_M:
            if zc.max() < NEAR_M:
                return None
            xc, yc, zc = clip_near(xc, yc, np.broadcast_to(zc, xc.shape), NEAR_M)
            if len(zc) < 3:
                return None
        return self.to_fixed(xc, yc, zc)

    def polygons(self, pose: CameraPose, x: np.ndarray, y: np.ndarray,
                 z: np.ndarray | float, ordered: bool = False,
                 shift_v: int = 0) -> list[np.ndarray]:
        """Many world polygons of k vertices each, (n, k) arrays -> fixed-point polygons.

        Polygons wholly in front of the near plane are projected in one vectorised step; the
        few that cross it are clipped one by one; those wholly behind are left out. The
        clipped ones come after the others, unless ``ordered`` (then the input order is kept,
        as a loop of :meth:`polygon` calls would give). ``shift_v`` is subtracted from every
        fixed-point v (drawing into a band of the image).
        """
        xc, yc, zc = self.to_camera(pose, x, y, z)
        if zc.shape != xc.shape:  # z varies less than x, y (rare: zc is mostly full-sized)
            zc = np.broadcast_to(zc, xc.shape)
        front = zc.min(axis=1) >= NEAR_M
        if front.all():  # the common case: no clipping, input order
            return self._fixed_rows(xc, yc, zc, shift_v)
        if ordered:
            return self._polygons_ordered(xc, yc, zc, front, shift_v)
        out: list[np.ndarray] = []
        if front.any():
            out.extend(self._fixed_rows(xc[front], yc[front], zc[front], shift_v))
        cross = np.nonzero(~front & (zc.max(axis=1) >= NEAR_M))[0]
        out.extend(p for p in self._clipped_rows(xc[cross], yc[cross], zc[cross], shift_v)
                   if p is not None)
        return out

    def ground_polygon_sets(self, pose: CameraPose,
                            sets: list[tuple[np.ndarray, np.ndarray, bool]],
                            shift_v: int = 0) -> list[list[np.ndarray]]:
        """:meth:`polygons` (z = 0) of several sets of ground polygons, ``(x, y, ordered)``
        with (n, k) corners each (k may differ between sets), projected in one step.

        Every vertex goes through the same element-wise arithmetic as in one call per set, and
        each set's list comes out as that call's (front polygons, then the clipped ones, or in
        input order when ``ordered``); only the per-call overhead, which dominates on a frame's
        few dozen shadows, is shared.
        """
        sizes = [x.size for x, _, _ in sets]
        xs = np.concatenate([x.reshape(-1) for x, _, _ in sets])
        ys = np.concatenate([y.reshape(-1) for _, y, _ in sets])
        xc, yc, zc = self.to_camera(pose, xs, ys, 0.0)
        pts = self.to_fixed(xc, yc, zc, shift_v)
        # every vertex in front of the near plane (the common case): no set needs the
        # per-polygon test, whose answer would be "all in front" for each
        everywhere = len(zc) == 0 or np.minimum.reduce(zc) >= NEAR_M
        out, at = [], 0
        for (x, _, ordered), size in zip(sets, sizes, strict=True):
            shape = x.shape
            part = slice(at, at + size)
            at += size
            if everywhere:
                out.append(list(pts[part].reshape(shape + (2,))))
                continue
            z_set = zc[part].reshape(shape)
            front = z_set.min(axis=1) >= NEAR_M
            rows = pts[part].reshape(shape + (2,))
            if front.all():
                out.append(list(rows))
                continue
            out.append(self._mixed_rows(rows, front, xc[part].reshape(shape),
                                        yc[part].reshape(shape), z_set, ordered, shift_v))
        return out

    def _mixed_rows(self, rows: np.ndarray, front: np.ndarray, xc, yc, zc, ordered: bool,
                    shift_v: int) -> list[np.ndarray]:
        """A set's polygons when some cross or lie behind the near plane (see
        :meth:`polygons` for the order)."""
        cross = ~front & (zc.max(axis=1) >= NEAR_M)
        where = np.nonzero(cross)[0]
        # none crossing (the others wholly behind): nothing to clip, nor to gather for it
        clipped = self._clipped_rows(xc[where], yc[where], zc[where], shift_v) if len(
            where) else []
        if not ordered:
            return list(rows[front]) + [p for p in clipped if p is not None]
        by_row = dict(zip(where.tolist(), clipped, strict=True))
        out: list[np.ndarray] = []
        for i in np.nonzero(front | cross)[0].tolist():
            poly = rows[i] if i not in by_row else by_row[i]
            if poly is not None:
                out.append(poly)
        return out

    def _fixed_rows(self, xc, yc, zc, shift_v: int) -> list[np.ndarray]:
        return list(self.to_fixed(xc, yc, zc, shift_v))

    def fixed_grid(self, u: np.ndarray, v: np.ndarray, shift_v: int = 0) -> np.ndarray:
        """Float pixels of any shape S -> int32 fixed-point points of shape S + (2,)."""
        pts = np.empty(u.shape + (2,), np.int32)
        pts[..., 0] = np.rint(u * self.ONE)
        pts[..., 1] = np.rint(v * self.ONE)
        if shift_v:
            pts[..., 1] -= shift_v
        return pts

    def _clipped_rows(self, xc: np.ndarray, yc: np.ndarray, zc: np.ndarray,
                      shift_v: int) -> list[np.ndarray | None]:
        """Every row of (m, k) camera coordinates clipped at the near plane and projected to
        fixed-point pixels, None where fewer than three vertices remain: the rows are
        clipped in one call (:func:`clip_near_rows`) and, to_fixed being element-wise, the
        clipped vertices of all rows projected together give each row's points."""
        if not len(zc):
            return []
        cx, cy, cz, counts = clip_near_rows(xc, yc, zc, NEAR_M)
        pts = self.to_fixed(cx, cy, cz, shift_v)
        out: list[np.ndarray | None] = []
        at = 0
        for n in counts:
            out.append(pts[at:at + n] if n >= 3 else None)
            at += n
        return out

    def _polygons_ordered(self, xc, yc, zc, front, shift_v: int) -> list[np.ndarray]:
        if front.all():
            return self._fixed_rows(xc, yc, zc, shift_v)
        rows = iter(self._fixed_rows(xc[front], yc[front], zc[front], shift_v))
        cross = ~front & (zc.max(axis=1) >= NEAR_M)
        where = np.nonzero(cross)[0]
        clipped = iter(self._clipped_rows(xc[where], yc[where], zc[where], shift_v))
        out: list[np.ndarray] = []
        for ok, crossing in zip(front.tolist(), cross.tolist(), strict=True):
            if ok:
                out.append(next(rows))
            elif crossing:
                poly = next(clipped)
                if poly is not None:
                    out.append(poly)
        return out

