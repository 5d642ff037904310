"""Recovery viewpoints: a drive rendered from a camera that wanders off the car's path.

Behaviour cloning sees only the states its demonstrator visited. PilotNet (Bojarski et al.
2016) adds views from shifted and rotated cameras, labelled with the steering that would bring
the car back; it has to warp real images to get them. The synthetic world renders any pose
exactly, and the expert (:mod:`invehicle.sim.expert`) labels any pose, so here the views are
neither warped nor guessed.

The displacement is a smooth lateral offset ``d(s)`` along the car's own arc length, the sum of
three sinusoids with seeded wavelengths (80-250 m) and phases, scaled so that ``|d| <= peak``.
The camera's heading follows the displaced path (``atan(d'(s))``, a few degrees), so a
15-frame clip shows the motion of a car actually driving that path, drifting out and back,
rather than a camera sliding sideways. The car itself, its CAN log and pose.csv are untouched:
what the car measured is still what is fed back, and only the frames and the expert's label
move (``sim generate --view-offset M``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .render import FrameState
from .world import Truth

__all__ = ["MAX_VIEW_OFFSET_M", "ViewWander"]

MAX_VIEW_OFFSET_M = 1.5  # beyond this the view leaves the lane the expert is asked to recover to
_WAVELENGTHS_M = (80.0, 250.0)


class ViewWander:
    """The displaced pose of the car (rear axle) at arc length ``s``: lateral ``d``, yaw ``psi``."""

    def __init__(self, seed: int, peak_m: float) -> None:
        if not (math.isfinite(peak_m) and 0.0 < peak_m <= MAX_VIEW_OFFSET_M):
            raise ValueError(f"view offset must be in (0, {MAX_VIEW_OFFSET_M:g}] m, "
                             f"got {peak_m}")
        rng = np.random.default_rng([seed, 31])  # a stream of its own: nothing else moves
        self.peak_m = float(peak_m)
        self._k = 2.0 * math.pi / rng.uniform(*_WAVELENGTHS_M, size=3)
        self._phase = rng.uniform(0.0, 2.0 * math.pi, size=3)
        weights = rng.uniform(0.5, 1.0, size=3)
        self._amp = self.peak_m * weights / weights.sum()

    def at(self, s: float) -> tuple[float, float]:
        """(lateral offset m, + left; heading change rad, + left) at arc length ``s``."""
        arg = self._k * s + self._phase
        d = float(np.dot(self._amp, np.sin(arg)))
        slope = float(np.dot(self._amp * self._k, np.cos(arg)))
        return d, math.atan(slope)

    def truth(self, truth: Truth) -> Truth:
        """``truth`` with the car moved onto the displaced path (what the expert labels)."""
        d, psi = self.at(truth.s)
        x, y = _shift(truth.x, truth.y, truth.yaw, d)
        return dataclasses.replace(truth, x=x, y=y, yaw=truth.yaw + psi,
                                   offset=truth.offset + d)

    def frame_state(self, state: FrameState) -> FrameState:
        """The renderer's input from the displaced pose (same light, exposure and traffic)."""
        d, psi = self.at(state.s)
        x, y = _shift(state.x, state.y, state.yaw, d)
        return dataclasses.replace(state, x=x, y=y, yaw=state.yaw + psi)


def _shift(x: float, y: float, yaw: float, d: float) -> tuple[float, float]:
    return x - d * math.sin(yaw), y + d * math.cos(yaw)
