"""``freeze_startup_objects``: what is alive at start-up leaves the collector; later cycles do not."""

from __future__ import annotations

import gc
import weakref

from invehicle.realtime import freeze_startup_objects


class _Node:
    def __init__(self) -> None:
        self.other: _Node | None = None


def test_startup_objects_are_frozen_and_later_cycles_are_still_collected() -> None:
    try:
        before = _Node()
        before.other = before  # a cycle alive at start-up: frozen with the rest
        frozen = freeze_startup_objects()
        assert frozen > 1000 and gc.get_freeze_count() == frozen and gc.isenabled()
        later = _Node()
        later.other = later
        gone = weakref.ref(later)
        del later
        gc.collect()
        assert gone() is None  # garbage made after start-up is still found
    finally:
        gc.unfreeze()  # the rest of the test session collects as usual
