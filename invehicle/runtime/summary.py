"""The numbers of one run: what ``summary.json`` holds (every second, and at exit).

Top-level keys a script can rely on: ``latency_p50_ms`` / ``latency_p99_ms`` (capture time of
a frame to the send time of the first SteerCmd carrying its prediction), ``frames_dropped``,
``e2e_rejections``, ``engaged_s``, ``engaged_pct``, ``faults`` (transition reasons by check),
and, in the final summary only, ``angle_vs_bus`` (RMSE of prediction and command against the
steering angle the bus reported at each frame: in a replay, the recorded human's).
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import TYPE_CHECKING, Any

from ..control.safety import Check

if TYPE_CHECKING:
    from .pipeline import Runtime

__all__ = ["runtime_summary", "camera_stats", "fault_reasons"]

log = logging.getLogger(__name__)

_CHECKS = {c.value for c in Check}


def camera_stats(camera: object) -> dict[str, Any]:
    """A source's own counters: ``stats()`` where it has one, else its count attributes."""
    stats = getattr(camera, "stats", None)
    if callable(stats):
        return dict(stats())
    return {k: int(getattr(camera, k)) for k in ("received", "dropped", "malformed")
            if isinstance(getattr(camera, k, None), int)}


def fault_reasons(transitions: list[dict]) -> dict[str, int]:
    """How often each check took the car out of READY/ENGAGED (reasons as logged)."""
    counts: Counter = Counter()
    for tr in transitions:
        if tr["from"] in ("ready", "engaged") and tr["to"] in ("fault", "disengaged"):
            for part in str(tr["reason"]).split("; "):
                name = part.split(":", 1)[0].strip()
                counts[name if name in _CHECKS else part] += 1
    return dict(counts.most_common())


def runtime_summary(rt: Runtime, final: bool = False) -> dict[str, Any]:
    now = rt.clock()
    started = rt.started or now
    elapsed = max(now - started, 1e-9)
    engaged = rt.engaged_s(now)
    transitions = [t.as_dict() for t in rt.safety.transitions_copy()]
    health = rt.reader.health()
    cam = camera_stats(rt.camera)
    sync = rt.aligner.stats()
    frames = {k: int(v) for k, v in sorted(rt.counts.items())}
    frames.update({k: int(v) for k, v in rt.matcher.counts.items()})
    dropped = int(cam.get("dropped", 0)) + sum(int(sync.get(k, 0)) for k in
                                               ("late", "future", "duplicate",
                                                "out_of_order"))
    dropped += int(rt.counts.get("model_skipped", 0))
    latency = rt.latency.summary()
    commander = rt.commander.stats()
    rejected = health.rejected
    return {
        "final": final, "started": started, "now": now, "duration_s": round(elapsed, 3),
        "vehicle": rt.profile.name, "scheduling": rt.scheduling,
        "engage_state": rt.safety.state.value,
        "engaged_s": round(engaged, 3), "engaged_pct": round(100.0 * engaged / elapsed, 2),
        "engage_requests_denied": rt.safety.denied,
        "transitions": len(transitions), "faults": fault_reasons(transitions),
        "latency_p50_ms": latency["total"].get("p50"),
        "latency_p99_ms": latency["total"].get("p99"),
        "latency_ms": latency,
        "frames_dropped": dropped,
        "e2e_rejections": int(rejected.get("bad_crc", 0)) + int(rejected.get("bad_counter", 0)),
        "frames": frames, "camera": cam, "sync": sync,
        "reader": health.as_dict(), "estimator": rt.estimator.stats(),
        "commander": commander, "tx_refused": rt.tx.refused, "failure": rt.failure,
        "command_jitter_p99_ms": commander.get("lateness", {}).get("p99_ms"),
    }
