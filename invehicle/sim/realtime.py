"""Real-time scheduling for the closed-loop processes (plant, controller), on request.

A 100 ms command timeout is a hard deadline: a controller descheduled for longer by a busy
machine really does miss it, and the plant then (rightly) counts an intervention. Real stacks
run their control loops at real-time priority for this reason (openpilot's controlsd asks for
SCHED_FIFO); ``make_realtime`` does the same where the OS allows it, else raises the nice
level, else leaves the process as it is and says so. The loops sleep between ticks, so they
take a few percent of a core at most.
"""

from __future__ import annotations

import logging
import os

__all__ = ["make_realtime"]

log = logging.getLogger(__name__)


def make_realtime(priority: int = 10) -> str:
    """Ask for SCHED_RR at ``priority`` (1..99); returns what was granted, for the report."""
    if hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(priority))
            return f"SCHED_RR priority {priority}"
        except (OSError, ValueError) as exc:
            log.info("SCHED_RR not granted (%s); trying a higher nice level", exc)
    try:
        os.setpriority(os.PRIO_PROCESS, 0, -10)
        return "nice -10"
    except (OSError, AttributeError) as exc:
        log.warning("real-time priority not granted (%s): running at normal priority; on a "
                    "busy machine commands may time out", exc)
        return "normal"
