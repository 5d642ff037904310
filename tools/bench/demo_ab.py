"""`make demo`'s latency with the default scheduling (early ticks and holds) against early
ticks alone and commands on the grid only, in the closed loop: the plant renders every frame,
so the camera side is in the figures, as the replay bench (tools/bench/runtime.py) leaves it
out.

Each round runs ``invehicle demo --seed S --duration D`` once per seed and configuration, back
to back, so all see the same machine load, in the opposite order every other round: ``hold`` with the defaults, ``early`` with a copy
of calib/safety.toml that says ``hold_ms = 0``, ``grid`` with one that says ``early_ms = 0``. Figures per configuration, from each run
folder's frames.csv and commands.csv: capture-to-command p50/p99 pooled and per run (how many
runs under issue 14's 25 ms), the tick wait, the runtime's own share (receipt -> command) pooled
and per run (how many under 8 ms), the receive stage, the intervals between ticks and the
autonomy. ``--analyze DIR...`` reads demo folders made before instead of running anything
(``hold``, ``early`` or ``grid`` between dashes in each name says which configuration it
ran; folders of the configurations present are compared).

    .venv/bin/python tools/bench/demo_ab.py [--rounds 4] [--seeds 1000,1002] [--duration 40]
        [--configs hold,early,grid] [--out runs/demo-ab] [--json] | --analyze DIR [DIR...]
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from machine import describe_machine
from runtime import safety_variant

from invehicle.runtime.report import read_table

CONFIGS = ("hold", "early", "grid")
TARGETS_P99_MS = {"latency": 25.0, "share": 8.0}  # issue 14's, on this 2-core machine


def run_demos(out: Path, rounds: int, seeds: list[int], duration: float,
              configs: tuple[str, ...] = CONFIGS) -> list[Path]:
    """Every round: each seed once per configuration, back to back; returns the folders."""
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="demo-ab-"))
    safety = {"hold": None, "early": safety_variant(tmp, "early", hold_ms=0),
              "grid": safety_variant(tmp, "grid", early_ms=0)}
    folders = []
    for k in range(1, rounds + 1):
        for seed in seeds:
            # the order alternates by round: under load, bursts on the camera side struck the
            # run that came first in its group more often (2026-12-25, docs/runtime.md)
            for config in (configs if k % 2 else configs[::-1]):
                folder = out / f"{config}-{seed}-{k}"
                if folder.exists():
                    raise SystemExit(f"{folder}: exists (choose another --out)")
                extra = ["--safety", str(safety[config])] if safety[config] else []
                cmd = [sys.executable, "-m", "invehicle.cli", "demo", "--seed", str(seed),
                       "--duration", str(duration), "--out", str(folder), *extra]
                done = subprocess.run(cmd, capture_output=True, text=True, timeout=duration + 600)
                if done.returncode != 0:
                    raise SystemExit(f"{' '.join(cmd)}: exit {done.returncode}: "
                                     f"{done.stderr.strip().splitlines()[-1:]}")
                print(f"round {k} seed {seed} {config}: done", file=sys.stderr)
                folders.append(folder)
    return folders


def measure(folders: list[Path]) -> dict:
    """The figures of one configuration's run folders (module docstring)."""
    total, share, tick, receive, intervals = [], [], [], [], []
    per_run, per_run_share, autonomy = [], [], []
    for folder in folders:
        frames = read_table(folder / "run" / "frames.csv")
        done = np.isfinite(frames["lat_total_ms"])
        run_total = frames["lat_total_ms"][done]
        run_share = (frames["cmd_t"][done] - frames["t_received"][done]) * 1e3
        total += list(run_total)
        share += list(run_share)
        tick += list(frames["lat_tick_ms"][done])
        receive += list(frames["lat_receive_ms"][done])
        per_run.append(float(np.percentile(run_total, 99)))
        per_run_share.append(float(np.percentile(run_share, 99)))
        commands = read_table(folder / "run" / "commands.csv")
        intervals += list(np.diff(commands["t"][:-1]) * 1e3)  # the last row is stop's frame
        summary = json.loads((folder / "demo_summary.json").read_text())
        autonomy.append((summary["autonomy_pct"], summary["interventions"]))

    def p(values: list[float], q: float) -> float:
        return round(float(np.percentile(values, q)), 1)

    return {"runs": len(folders), "latency_p50_ms": p(total, 50), "latency_p99_ms": p(total, 99),
            "per_run_p99_ms": [round(v, 1) for v in per_run],
            "runs_under_25_ms": sum(v < TARGETS_P99_MS["latency"] for v in per_run),
            "tick_p50_ms": p(tick, 50), "tick_p99_ms": p(tick, 99),
            "share_p50_ms": p(share, 50), "share_p99_ms": p(share, 99),
            "per_run_share_p99_ms": [round(v, 1) for v in per_run_share],
            "runs_share_under_8_ms": sum(v < TARGETS_P99_MS["share"] for v in per_run_share),
            "receive_p50_ms": p(receive, 50), "receive_p99_ms": p(receive, 99),
            "interval_min_ms": p(intervals, 0), "interval_p1_ms": p(intervals, 1),
            "interval_p50_ms": p(intervals, 50), "interval_p99_ms": p(intervals, 99),
            "autonomy": sorted({f"{a:.1f}% / {i}" for a, i in autonomy})}


def report(results: dict, as_json: bool) -> None:
    rows = (("runs", "runs"), ("capture -> command p50 (ms)", "latency_p50_ms"),
            ("capture -> command p99, pooled (ms)", "latency_p99_ms"),
            ("runs with p99 < 25 ms", "runs_under_25_ms"), ("tick wait p50 (ms)", "tick_p50_ms"),
            ("tick wait p99 (ms)", "tick_p99_ms"), ("runtime share p50 (ms)", "share_p50_ms"),
            ("runtime share p99, pooled (ms)", "share_p99_ms"),
            ("runs with share p99 < 8 ms", "runs_share_under_8_ms"),
            ("receive p50 (ms)", "receive_p50_ms"), ("receive p99 (ms)", "receive_p99_ms"),
            ("tick interval min (ms)", "interval_min_ms"), ("tick interval p1 (ms)", "interval_p1_ms"),
            ("tick interval p50 (ms)", "interval_p50_ms"), ("tick interval p99 (ms)", "interval_p99_ms"))
    print(f"{'':38}" + "".join(f"{name:>12}" for name in results))
    for label, key in rows:
        print(f"{label:38}" + "".join(f"{str(r[key]):>12}" for r in results.values()))
    for name, r in results.items():
        print(f"{name}: per-run p99 {r['per_run_p99_ms']} ms; per-run share p99 "
              f"{r['per_run_share_p99_ms']} ms; autonomy / interventions {r['autonomy']}")
    machine = describe_machine()
    print(f"{machine}; {datetime.date.today().isoformat()}")
    if as_json:
        print(json.dumps({"machine": machine, "date": datetime.date.today().isoformat(),
                          **results}))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--seeds", default="1000,1002", help="comma-separated road seeds")
    parser.add_argument("--duration", type=float, default=40.0, help="seconds per demo")
    parser.add_argument("--configs", default=",".join(CONFIGS),
                        help=f"comma-separated, two or more of {', '.join(CONFIGS)}")
    parser.add_argument("--out", default="runs/demo-ab", help="where the run folders go")
    parser.add_argument("--analyze", nargs="+", metavar="DIR",
                        help="only read these demo folders (named hold-..., early-... or grid-...)")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    if args.analyze:
        folders = [Path(d) for d in args.analyze]
        for folder in folders:
            for part in ("run/frames.csv", "run/commands.csv", "demo_summary.json"):
                if not (folder / part).is_file():
                    raise SystemExit(f"{folder}: not a finished demo folder (no {part})")
    else:
        try:
            seeds = [int(s) for s in args.seeds.split(",") if s]
        except ValueError:
            raise SystemExit(f"--seeds: expected comma-separated integers, got {args.seeds!r}"
                             ) from None
        if args.rounds < 1 or not seeds or not args.duration > 0:
            raise SystemExit("--rounds, --seeds and --duration must be positive")
        configs = tuple(c for c in args.configs.split(",") if c)
        if len(set(configs)) < 2 or not set(configs) <= set(CONFIGS):
            raise SystemExit(f"--configs: two or more of {', '.join(CONFIGS)}, got "
                             f"{args.configs!r}")
        folders = run_demos(Path(args.out), args.rounds, seeds, args.duration, configs)
    groups = {c: [f for f in folders if c in f.name.split("-")] for c in CONFIGS}
    groups = {c: fs for c, fs in groups.items() if fs}
    if len(groups) < 2:
        raise SystemExit("need run folders of two configurations at least (hold-..., "
                         "early-..., grid-...)")
    report({c: measure(fs) for c, fs in groups.items()}, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
