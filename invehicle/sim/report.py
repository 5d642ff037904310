"""The closed-loop run's scorecard: interventions, PilotNet autonomy, lateral offset.

When an intervention is counted (see :mod:`invehicle.sim.plant`): while the kit is engaged,
the car more than 1 m from the lane centre, or the kit timing out the commands, makes the
simulated human take over for 6 s; each takeover is one intervention.

Autonomy is NVIDIA's PilotNet figure, ``(1 - interventions * 6 s / elapsed s) * 100``, with
``elapsed`` counted from the first engagement to the end of the run (before the controller
first engages there is nothing to score), less any time the simulator itself was stalled
(``paused_s``; simulated time stops then, see :mod:`invehicle.sim.plant`). Lateral offsets are the vehicle centre's distance
from the lane centre: over the ticks the kit was steering (``lateral_offset_m``) and over the
whole scored window (``lateral_offset_all_m``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["TAKEOVER_S", "OFF_CENTRE_M", "Intervention", "RunLog", "autonomy_pct"]

TAKEOVER_S = 6.0
OFF_CENTRE_M = 1.0


def autonomy_pct(interventions: int, elapsed_s: float) -> float | None:
    """PilotNet autonomy in percent (may go negative for a hopeless controller, as the
    formula does); None when nothing was scored."""
    if elapsed_s <= 0:
        return None
    return (1.0 - interventions * TAKEOVER_S / elapsed_s) * 100.0


@dataclass(frozen=True)
class Intervention:
    t: float  # Unix-epoch seconds
    reason: str  # "off_centre" | "timeout"
    offset_m: float


@dataclass
class RunLog:
    """Per-tick offsets and the interventions of one run."""

    started: float
    first_engaged: float | None = None
    ended: float | None = None
    interventions: list[Intervention] = field(default_factory=list)
    _engaged: list[float] = field(default_factory=list)
    _scored: list[float] = field(default_factory=list)
    engaged_ticks: int = 0
    ticks: int = 0
    paused_s: float = 0.0  # simulator stalls after the first engagement, not scored

    def tick(self, t: float, offset: float, engaged: bool) -> None:
        self.ticks += 1
        if engaged and self.first_engaged is None:
            self.first_engaged = t
        if self.first_engaged is not None:
            self._scored.append(offset)
        if engaged:
            self.engaged_ticks += 1
            self._engaged.append(offset)

    def pause(self, span: float) -> None:
        if self.first_engaged is not None:
            self.paused_s += span

    def intervene(self, t: float, reason: str, offset: float) -> None:
        self.interventions.append(Intervention(t, reason, offset))

    def summary(self, now: float) -> dict:
        self.ended = now
        elapsed = 0.0 if self.first_engaged is None else now - self.first_engaged - self.paused_s
        return {
            "duration_s": round(now - self.started, 3),
            "elapsed_s": round(elapsed, 3),
            "paused_s": round(self.paused_s, 3),
            "engaged": self.first_engaged is not None,
            "interventions": len(self.interventions),
            "interventions_by_reason": _by_reason(self.interventions),
            "intervention_times_s": [round(i.t - self.started, 2) for i in self.interventions],
            "autonomy_pct": _round(autonomy_pct(len(self.interventions), elapsed)),
            "autonomy_formula": "(1 - interventions * 6 s / elapsed s) * 100",
            "lateral_offset_m": _stats(self._engaged),
            "lateral_offset_all_m": _stats(self._scored),
            "ticks": self.ticks, "engaged_ticks": self.engaged_ticks,
        }


def _by_reason(items: list[Intervention]) -> dict[str, int]:
    out: dict[str, int] = {}
    for item in items:
        out[item.reason] = out.get(item.reason, 0) + 1
    return out


def _stats(values: list[float]) -> dict:
    if not values:
        return {"mean_abs": None, "p95_abs": None, "max_abs": None, "mean": None, "n": 0}
    a = np.abs(np.asarray(values))
    return {"mean_abs": round(float(a.mean()), 4), "p95_abs": round(float(np.percentile(a, 95)), 4),
            "max_abs": round(float(a.max()), 4), "mean": round(float(np.mean(values)), 4),
            "n": len(values)}


def _round(value: float | None) -> float | None:
    return None if value is None else round(value, 3)
