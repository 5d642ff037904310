"""Playing recorded frames on their original timing (or as fast as possible)."""

from __future__ import annotations

import time

from ..errors import ConfigError

__all__ = ["Pacer"]


class Pacer:
    """Decides when a recorded frame is due on the wall clock.

    Anchored at the first frame asked for: frame k is due ``(capture_k - capture_0) / speed``
    seconds after that. Absolute deadlines, so sleeping late once does not delay every later
    frame. ``realtime=False`` makes every frame due at once.
    """

    def __init__(self, realtime: bool = False, speed: float = 1.0) -> None:
        if not isinstance(speed, (int, float)) or isinstance(speed, bool) or speed <= 0:
            raise ConfigError(f"camera: speed must be a positive number, got {speed!r}")
        self.realtime = bool(realtime)
        self.speed = float(speed)
        self._anchor: tuple[float, int] | None = None

    def wait(self, capture_ns: int, timeout: float | None) -> bool:
        """Sleep until the frame is due; False if it is not due within ``timeout`` s."""
        if not self.realtime:
            return True
        now = time.monotonic()
        if self._anchor is None:
            self._anchor = (now, capture_ns)
        wall0, cap0 = self._anchor
        due = wall0 + (capture_ns - cap0) / 1e9 / self.speed
        delay = due - now
        if timeout is not None and delay > timeout:
            time.sleep(max(timeout, 0.0))
            return False
        if delay > 0:
            time.sleep(delay)
        return True
