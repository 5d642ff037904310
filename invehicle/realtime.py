"""Real-time scheduling for the closed-loop processes (runtime, plant, replay), on request.

A 100 ms command timeout is a hard deadline, and the safety layer promises enable=0 within one
20 ms period: a loop descheduled for longer by a busy machine really does miss them. Real
stacks run their control loops at real-time priority for this reason (openpilot's controlsd
asks for SCHED_FIFO). In a Python process that is not a matter of one thread's priority:
every thread needs the GIL, so a real-time thread waiting for a GIL held by a normal-priority
thread that the OS has preempted waits as long as that thread does (priority inversion
through the GIL; measured here: 110 ms late ticks while real-time plant and injector
processes had both cores). So the whole process runs SCHED_RR: threads inherit the policy of
the thread that creates them, and :func:`request_realtime` is called before the first thread
exists.

The loops sleep between frames and ticks (the runtime takes about 15% of one core with the
cpu preset model, the plant and controller a few percent), so they cannot starve the machine;
a model whose step is longer than the frame period should not run this way (the kernel's
real-time throttling would still leave 5% of each second to everything else). Where SCHED_RR
is not granted, a higher nice level is asked for instead, and the result is returned for the
report (``summary.json``: ``scheduling``).
"""

from __future__ import annotations

import logging
import os

__all__ = ["PLANT_PRIORITY", "RUNTIME_PRIORITY", "freeze_startup_objects", "request_realtime"]

log = logging.getLogger(__name__)

PLANT_PRIORITY = 10  # the simulated car, its controller, replay and test injectors
RUNTIME_PRIORITY = 20  # above the plant: the runtime's commander must not wait behind it


def request_realtime(priority: int = PLANT_PRIORITY) -> str:
    """SCHED_RR at ``priority`` (1..99) for this process's threads, else nice -10; returns
    what was granted."""
    if hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))
            return f"SCHED_RR priority {priority}"
        except (OSError, ValueError) as exc:
            log.info("SCHED_RR not granted (%s); trying nice -10", exc)
    try:
        os.setpriority(os.PRIO_PROCESS, 0, -10)
        return "nice -10"
    except (OSError, AttributeError) as exc:
        log.warning("no higher priority granted (%s): on a busy machine deadlines may be "
                    "missed", exc)
        return "normal"


def freeze_startup_objects() -> int:
    """Move every object alive now out of the garbage collector's reach (``gc.freeze``).

    Why: a full (generation 2) collection traverses every tracked object, and a loop process
    holds hundreds of thousands of long-lived ones after start-up (the world and its scenery,
    the codecs, the model's session, the imported libraries). When such a collection fell in
    the middle of a frame it stalled it by about 10 ms: the plant's capture-to-publish p99 was
    22 ms against a 5 ms median in a 20 s run, and 7-12 ms with this call (measured on this
    machine, 2026-12-25). The objects frozen are the ones that live until exit anyway, so
    nothing that would have been freed is kept; cycles made later are still collected. Call
    once, after start-up and before the loop; returns how many objects were frozen.
    """
    import gc

    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
