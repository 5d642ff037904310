"""Real-time scheduling for the runtime process (``invehicle run --realtime``).

The kit times commands out after 100 ms and the safety layer promises enable=0 within one
20 ms period, so the commander must not wait behind a busy machine. In a Python process that
is not a matter of one thread's priority: every thread needs the GIL, so a real-time
commander waiting for a GIL held by a normal-priority thread that the OS has preempted waits
as long as that thread does (priority inversion through the GIL; measured here: 110 ms late
ticks while real-time plant and injector processes had both cores). So the whole process
runs SCHED_RR: threads inherit the policy of the thread that creates them, and
:func:`realtime_process` is called before the first thread exists.

The runtime's threads sleep between frames and ticks (about 15% of one core with the cpu
preset model), so they cannot starve the machine; a model whose step takes longer than the
frame period should not run this way (the kernel's real-time throttling would still leave
5% of each second to everything else). Where SCHED_RR is not granted, a higher nice level is
asked for instead, and the result is reported (``summary.json``: ``scheduling``).
"""

from __future__ import annotations

import logging
import os

__all__ = ["RUNTIME_PRIORITY", "realtime_process"]

log = logging.getLogger(__name__)

RUNTIME_PRIORITY = 20  # above the simulated plant's 10 (invehicle.sim.realtime)


def realtime_process(priority: int = RUNTIME_PRIORITY) -> str:
    """SCHED_RR at ``priority`` for the calling thread and every thread it starts later; else
    nice -10; returns what was granted."""
    if hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))
            return f"SCHED_RR priority {priority}"
        except (OSError, ValueError) as exc:
            log.warning("SCHED_RR not granted (%s); trying nice -10", exc)
    try:
        os.setpriority(os.PRIO_PROCESS, 0, -10)
        return "nice -10"
    except (OSError, AttributeError) as exc:
        log.warning("no higher priority granted (%s): on a busy machine ticks may be late", exc)
        return "normal"
