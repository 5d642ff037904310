"""The commander's phase lock replayed on recorded predictions: which target gives commands the
youngest tail.

A run folder's frames.csv holds, per camera frame, its capture time (``t_frame``) and when its
prediction was ready (``t_predicted``); commands.csv holds each tick's lateness. This replays
those predictions, in a simulated clock, through a real
:class:`~invehicle.control.commander.Commander`'s phase lock (its own ``_phase_shift``, the
method the commander thread calls), once per lock setting, and reports per run and pooled the
capture-to-command latency each setting would have given: p50, p99, mean, and the share of
frames over 25 ms (issue 14's target). The ticks run late by the run's own recorded lateness,
in order. The first second is the lock's fast acquisition (not engaged), as in a run.

Settings (the same predictions for each, so the comparison is within one run):

* ``ready``: each tick aimed 2 ms after the recent ready times (``--lock-reference ready``,
  the lock before 2026-12-25);
* ``camera-uncapped``: capture + the 99th percentile of the last 400 delays + 0.5 ms;
* ``camera``: the same, at most 4 ms past the median delay (the default).

What it cannot show: a run whose commands went out differently would not have changed the
predictions' times, which is true here (the lock moves only the commander's grid), but the
figures are what the lock would have done, not a measurement of the bus. Record runs first,
e.g. ``invehicle demo --seed 1000 --duration 40 --out runs/lock-1000``, then::

    .venv/bin/python tools/bench/phase_lock.py runs/lock-1000 [more run folders] [--json]
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import sys
from pathlib import Path

import can
import numpy as np
from machine import describe_machine

from invehicle.control.commander import Commander
from invehicle.control.limits import load_safety_config
from invehicle.control.safety import EngageState, Safety
from invehicle.runtime.report import read_table
from invehicle.vehicle.profile import load_profile

SETTINGS: dict[str, dict] = {  # label: (reports delays?, Commander keyword arguments)
    "ready": {"delays": False, "kwargs": {}},
    "camera-uncapped": {"delays": True, "kwargs": {"tail_cap_s": math.inf}},
    "camera": {"delays": True, "kwargs": {}},
}
TARGET_MS = 25.0  # issue 14: capture-to-command p99 in make demo
ACQUIRE_S = 1.0  # not engaged for this long: the lock's fast acquisition


def run_folder(path: Path) -> Path:
    """``path`` itself, or its ``run/`` (a demo's output folder)."""
    for candidate in (path, path / "run"):
        if (candidate / "frames.csv").is_file() and (candidate / "commands.csv").is_file():
            return candidate
    raise SystemExit(f"phase_lock.py: {path}: no frames.csv and commands.csv (a run folder)")


def recorded(folder: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(capture times, ready times, tick lateness in s, the run's measured p99 in ms)."""
    frames = read_table(folder / "frames.csv")
    ready = np.asarray(frames["t_predicted"], dtype=float)
    capture = np.asarray(frames["t_frame"], dtype=float)
    ok = np.isfinite(ready) & np.isfinite(capture) & (np.asarray(frames["ready"]) > 0)
    if ok.sum() < 50:
        raise SystemExit(f"phase_lock.py: {folder}: only {int(ok.sum())} predictions")
    late = np.asarray(read_table(folder / "commands.csv")["lateness_ms"], dtype=float) / 1e3
    late = late[np.isfinite(late)]
    measured = np.asarray(frames["lat_total_ms"], dtype=float)
    measured = measured[np.isfinite(measured)]
    return (capture[ok], ready[ok], late if late.size else np.zeros(1),
            float(np.percentile(measured, 99)) if measured.size else math.nan)


def replay(capture: np.ndarray, ready: np.ndarray, late: np.ndarray, setting: dict,
           period_s: float) -> np.ndarray:
    """Capture-to-command latency (ms) of every prediction under one lock setting."""
    profile = load_profile("dbw")
    safety = Safety(load_safety_config(None, auto_engage=True,
                                       command_period_s=period_s), profile.override_torque)
    bus = can.Bus(interface="virtual", channel=f"phase-lock-bench-{id(setting)}")
    try:
        cmd = Commander(bus, profile, safety, lambda now: None, phase_lock=True,
                        **setting["kwargs"])
        served = np.full(len(ready), np.nan)
        deadline, j, k = ready[0] - 0.3, 0, 0
        while j < len(ready):
            t = deadline + late[k % len(late)]
            k += 1
            first = j
            while j < len(ready) and ready[j] <= t:
                j += 1
            served[first:j] = t  # every prediction ready by the tick is carried by it
            for i in range(first, j):
                cmd.note_ready(ready[i], ready[i] - capture[i] if setting["delays"] else None)
            if t - ready[0] > ACQUIRE_S:
                safety.state = EngageState.ENGAGED
            deadline += period_s
            deadline += cmd._phase_shift(deadline, *cmd._lock_limits())
        return (served - capture) * 1e3
    finally:
        bus.shutdown()


def figures(latency: np.ndarray) -> dict:
    return {"p50_ms": float(np.percentile(latency, 50)),
            "p99_ms": float(np.percentile(latency, 99)), "mean_ms": float(latency.mean()),
            "over_target_pct": float((latency > TARGET_MS).mean() * 100)}


def _cell(f: dict) -> str:
    return (f"{f['p50_ms']:5.1f} / {f['mean_ms']:5.1f} / {f['p99_ms']:5.1f} ms "
            f"({f['over_target_pct']:4.1f}%)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders (or demo folders)")
    parser.add_argument("--period-ms", type=float, default=20.0,
                        help="the command period to replay (default 20)")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    if not 1.0 <= args.period_ms <= 100.0:
        raise SystemExit(f"phase_lock.py: --period-ms {args.period_ms}: expected 1-100")
    period = args.period_ms / 1e3
    print(f"{describe_machine()}; {datetime.date.today()}; period {args.period_ms:g} ms")
    pooled: dict[str, list[np.ndarray]] = {name: [] for name in SETTINGS}
    rows = []
    header = f"{'run':28s} {'predictions':>11s} {'measured p99':>12s}  " + "  ".join(
        f"{name + ' p50/mean/p99 (>25 ms)':>36s}" for name in SETTINGS)
    print(header)
    for path in args.runs:
        folder = run_folder(path)
        capture, ready, late, measured = recorded(folder)
        row = {"run": str(path), "predictions": int(len(ready)), "measured_p99_ms": measured}
        cells = []
        for name, setting in SETTINGS.items():
            latency = replay(capture, ready, late, setting, period)
            pooled[name].append(latency)
            row[name] = figures(latency)
            f = row[name]
            cells.append(_cell(f))
        rows.append(row)
        print(f"{path.name[:28]:28s} {len(ready):11d} {measured:9.1f} ms  "
              + "  ".join(f"{c:>36s}" for c in cells))
    total = {name: figures(np.concatenate(parts)) for name, parts in pooled.items()}
    print(f"{'all runs':28s} {sum(r['predictions'] for r in rows):11d} {'':12s}  "
          + "  ".join(f"{_cell(total[n]):>36s}" for n in SETTINGS))
    if args.json:
        print(json.dumps({"machine": describe_machine(), "date": str(datetime.date.today()),
                          "period_ms": args.period_ms, "runs": rows, "pooled": total}))


if __name__ == "__main__":
    sys.exit(main())
