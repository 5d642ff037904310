"""Closed-loop autonomy of several checkpoints on several road seeds, as one table.

Open-loop RMSE does not rank steering models by how well they drive (a model that copies the
measured angle scores well and drifts off the lane), so model choices for the runtime are made
on this table. Each cell is one ``invehicle demo`` run (plant and runtime as separate processes
over a real bus), run one after another because each demo needs both cores.

    python tools/closed_loop.py --seeds 500,501,502 \\
        deep_steering=models/deep_steering_sim.pt pilotnet=runs/results/sim/PilotNet/best.pt

Validation seeds (500-599) are for choosing; the held-out seeds in docs/results.md (1000 and
up) are for reporting only. Prints a markdown table; ``--json`` adds one JSON object as the
last line. A run whose demo fails is reported with its exit code, not dropped.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

from tqdm import tqdm


def _model(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=CHECKPOINT, got {text!r}")
    if not Path(path).is_file():
        raise argparse.ArgumentTypeError(f"{path}: checkpoint not found")
    return name, Path(path)


def _seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}") from None
    if not seeds:
        raise argparse.ArgumentTypeError("no seed given")
    return seeds


def run_demo(name: str, ckpt: Path, seed: int, out: Path, duration: float) -> dict:
    """One demo; its summary JSON, or the exit code and the tail of its output."""
    folder = out / f"{name}_{seed}"
    proc = subprocess.run(
        [sys.executable, "-m", "invehicle.cli", "demo", "--seed", str(seed), "--duration",
         str(duration), "--checkpoint", str(ckpt), "--out", str(folder)],
        capture_output=True, text=True)
    (out / f"{name}_{seed}.log").write_text(proc.stdout + proc.stderr)
    summary = folder / "demo_summary.json"
    if proc.returncode != 0 or not summary.is_file():
        return {"error": f"demo exited {proc.returncode}: {proc.stderr.strip()[-200:]}"}
    return json.loads(summary.read_text())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("models", nargs="+", type=_model, metavar="NAME=CHECKPOINT")
    p.add_argument("--seeds", type=_seeds, default=[500, 501, 502])
    p.add_argument("--duration", type=float, default=60.0, help="seconds per run (default 60)")
    p.add_argument("--out", type=Path, default=Path("runs/closed_loop"))
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    cells = {(n, s): {} for n, _ in args.models for s in args.seeds}
    with tqdm(total=len(cells), desc="closed loop", unit="run", file=sys.stderr) as bar:
        for name, ckpt in args.models:
            for seed in args.seeds:
                bar.set_postfix_str(f"{name} seed {seed}")
                cells[name, seed] = run_demo(name, ckpt, seed, args.out, args.duration)
                bar.update()
    head = " | ".join(f"seed {s}" for s in args.seeds)
    print(f"| model | {head} | mean autonomy | interventions |")
    print("|---|" + "---:|" * (len(args.seeds) + 2))
    result = {}
    for name, ckpt in args.models:
        row = [cells[name, s] for s in args.seeds]
        pct = [c.get("autonomy_pct") for c in row]
        shown = [f"{v:.1f}%" if v is not None else "failed" for v in pct]
        done = [v for v in pct if v is not None]
        mean = statistics.fmean(done) if done else None
        interventions = sum(c.get("interventions", 0) for c in row)
        print(f"| {name} | {' | '.join(shown)} | "
              f"{f'{mean:.1f}%' if mean is not None else '-'} | {interventions} |")
        result[name] = {"checkpoint": str(ckpt), "autonomy_pct": dict(zip(args.seeds, pct, strict=True)),
                        "mean_autonomy_pct": mean, "interventions": interventions,
                        "errors": {s: c["error"] for s, c in zip(args.seeds, row, strict=True)
                                   if "error" in c}}
    (args.out / "closed_loop.json").write_text(json.dumps(result, indent=1))
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
