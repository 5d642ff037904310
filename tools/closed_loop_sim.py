"""Closed-loop table of several models on many held-out seeds, with the lock-step evaluator.

    python tools/closed_loop_sim.py --seeds 1000-1019 --duration 300 -o runs/closed_loop \\
        "Deep Steering (released)=models/deep_steering_sim.pt" reference=controller:reference

Each model is one ``invehicle sim drive`` over all seeds (the runtime's own decision path,
tick by tick in simulated time, deterministic; docs/sim.md shows it agrees with the bus loop),
so 20 seeds x 300 s fit on this machine where 20 real-time demos per model would not. A model
already driven into ``OUT/<slug>/results.json`` with the same seeds and duration is not
driven again. Prints one markdown table (mean autonomy, interventions per 10 km, km per
intervention, lateral offset p95) and writes ``OUT/table.md`` and ``OUT/table.json``.

The held-out seeds (1000 and up) are for reporting only; choices are made on validation seeds
(500-599), as python -m invehicle.train.dagger does.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path


def _model(text: str) -> tuple[str, str]:
    name, sep, what = text.partition("=")
    if not sep or not name or not what:
        raise argparse.ArgumentTypeError(f"expected NAME=CHECKPOINT or NAME=controller:MODE, "
                                         f"got {text!r}")
    if not what.startswith("controller:") and not Path(what).is_file():
        raise argparse.ArgumentTypeError(f"{what}: checkpoint not found")
    return name, what


def _slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")


def drive(name: str, what: str, args: argparse.Namespace) -> dict:
    out = args.out / _slug(name)
    results = out / "results.json"
    if results.is_file():
        done = json.loads(results.read_text())
        if (done.get("seeds") == args.seed_list
                and done.get("config", {}).get("duration_s") == args.duration):
            return done
    how = (["--controller", what.split(":", 1)[1]] if what.startswith("controller:")
           else ["--checkpoint", what])
    cmd = [sys.executable, "-m", "invehicle.cli", "sim", "drive", *how, "--seeds", args.seeds,
           "--duration", str(args.duration), "--jobs", str(args.jobs), "-o", str(out),
           "--force"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    (args.out / f"{_slug(name)}.log").write_text(proc.stdout + proc.stderr)
    if proc.returncode != 0 or not results.is_file():
        raise SystemExit(f"{name}: sim drive exited {proc.returncode}: "
                         f"{proc.stderr.strip()[-300:]}")
    return json.loads(results.read_text())


def table(rows: list[tuple[str, dict]]) -> list[str]:
    lines = ["| model | mean autonomy | min autonomy | interventions | per 10 km | km per "
             "intervention | lateral offset p95 (m) |", "|---|---|---|---|---|---|---|"]
    for name, res in rows:
        a = res["aggregate"]
        km = a.get("km_per_intervention")
        lines.append(f"| {name} | {a['mean_autonomy_pct']:.1f}% | {a['min_autonomy_pct']:.1f}% "
                     f"| {a['interventions']} | {a['interventions_per_10km']:.1f} | "
                     f"{'no intervention' if km is None else f'{km:.2f}'} | "
                     f"{a['lateral_offset_p95_abs_m']:.2f} |")
    return lines


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("models", nargs="+", type=_model, metavar="NAME=CKPT")
    p.add_argument("--seeds", default="1000-1019")
    p.add_argument("--duration", type=float, default=300.0)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("-o", "--out", type=Path, required=True)
    args = p.parse_args()
    from machine import describe_machine  # tools/bench/machine.py (on sys.path below)

    from invehicle.errors import ConfigError
    from invehicle.sim.sweep import parse_seeds

    try:
        args.seed_list = parse_seeds(args.seeds)
    except ConfigError as exc:
        p.error(str(exc))
    if not 0 < args.duration <= 86400:
        p.error(f"--duration {args.duration:g}: expected seconds in (0, 86400]")
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, what in args.models:
        rows.append((name, drive(name, what, args)))
        print(f"{name}: done", file=sys.stderr, flush=True)
    lines = table(rows)
    header = (f"{len(args.seed_list)} seeds ({args.seeds}), {args.duration:g} s each; "
              f"{describe_machine()}")
    (args.out / "table.md").write_text(header + "\n\n" + "\n".join(lines) + "\n")
    (args.out / "table.json").write_text(json.dumps(
        {"seeds": args.seed_list, "duration_s": args.duration, "machine": describe_machine(),
         "rows": {n: r["aggregate"] for n, r in rows}}, indent=1) + "\n")
    print(header)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent / "bench"))
    sys.exit(main())
