"""Real-time scheduling for the threads that keep the deadlines (commander, bus reader).

The kit times commands out after 100 ms and the safety layer promises enable=0 within one
20 ms period, so the commander's thread must not wait behind a busy machine. Linux threads
inherit their creator's policy, so :func:`realtime_threads` raises the *calling* thread to
SCHED_RR, lets the caller start the threads that need it, and puts the calling thread back:
the model and camera threads, started afterwards, stay at normal priority and cannot starve
the rest of the machine. Where SCHED_RR is not granted it says so and changes nothing.

Python adds one twist: every thread needs the GIL, so a real-time commander waiting for a GIL
held by a normal-priority thread that the OS has descheduled waits as long as that thread
does (priority inversion). :func:`raise_process_priority` therefore gives the whole process a
higher nice level (-10) first; threads inherit it, so the model and camera threads hold the
GIL for short, rarely preempted stretches, while still yielding the CPU to real-time work.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["realtime_threads", "raise_process_priority"]

log = logging.getLogger(__name__)


@contextmanager
def realtime_threads(enabled: bool, priority: int = 10) -> Iterator[str]:
    """Threads started inside the block run SCHED_RR at ``priority``; yields what was granted
    ("SCHED_RR priority N", or "normal")."""
    if not enabled or not hasattr(os, "sched_setscheduler"):
        yield "normal"
        return
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))
    except (OSError, ValueError) as exc:
        log.warning("real-time scheduling not granted (%s): commander at normal priority", exc)
        yield "normal"
        return
    try:
        yield f"SCHED_RR priority {priority}"
    finally:
        os.sched_setscheduler(0, before[0], before[1])


def raise_process_priority(nice: int = -10) -> str:
    """Set the calling thread's nice level (on Linux, per thread; threads started later
    inherit it): call it before any thread exists. Returns what was granted."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
        return f"nice {nice}"
    except (OSError, AttributeError) as exc:
        log.warning("nice %d not granted (%s): the model runs at normal priority", nice, exc)
        return "nice 0"
