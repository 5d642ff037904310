"""The road's centre line for the renderer: :meth:`Road.sample` and :meth:`Road.to_world`
without numpy's Python-level wrappers.

The renderer samples the road a few dozen times per frame on small arrays, where
``np.interp``'s and ``np.clip``'s argument checks cost more than the interpolation itself.
The arithmetic is the same (the compiled interpolation behind ``np.interp``, clamping as
``np.clip`` does for finite values), so every sampled point, and every frame, is unchanged.
"""

from __future__ import annotations

import numpy as np

from .road import Road

try:  # the function np.interp calls after checking its arguments
    from numpy._core.multiarray import interp as _compiled_interp
except ImportError:  # pragma: no cover - another numpy layout: the public function
    _compiled_interp = None

__all__ = ["RoadGeometry"]


class RoadGeometry:
    """Fast ``sample``/``to_world``/``heading`` over one :class:`Road`."""

    def __init__(self, road: Road) -> None:
        self.road = road
        self._s, self._x, self._y, self._h = road.s, road.x, road.y, road.heading
        self._end = road.s[-1]

    def _interp(self, s, fp):
        if _compiled_interp is None:
            return np.interp(s, self._s, fp)
        return _compiled_interp(s, self._s, fp, None, None)

    def _clamp(self, s):
        return np.minimum(np.maximum(s, 0.0), self._end)

    def sample(self, s):
        """Centre-line x, y and heading at arc lengths ``s`` (clamped to the road)."""
        s = self._clamp(s)
        return self._interp(s, self._x), self._interp(s, self._y), self._interp(s, self._h)

    def heading(self, s):
        return self._interp(self._clamp(s), self._h)

    def to_world(self, s, d):
        """World x, y of Frenet points (s, d)."""
        x, y, h = self.sample(s)
        return x - np.sin(h) * d, y + np.cos(h) * d
