"""DAgger for the steering model: drive, let the expert label what was driven, retrain.

    python -m invehicle.train.dagger -o runs/dagger [--rounds 3] [--model deep_steering]

Behaviour cloning from demonstrations alone fails in closed loop: the model never saw the
states its own small errors lead to (covariate shift, Ross et al. 2011). The synthetic world
has an expert that can label any state (the reference controller's pure pursuit on ground
truth, :mod:`invehicle.sim.expert`), so:

* round 0: train on demonstrations labelled by the expert (``sim generate --labels expert``:
  the simulated human drives, wandering as humans do, and every frame carries the expert's
  corrective command: demonstrator noise with expert labels, as in DART); with
  ``--view-offset M`` each demonstration also gets a twin rendered from a camera wandering up
  to M m off the car's path, labelled by the expert for that displaced pose (recovery views,
  :mod:`invehicle.sim.viewpoint`), and the twins stay in the data of every round;
* round i >= 1: the current model drives its own seeds in the lock-step loop
  (``sim drive --record``), with the expert's command mixed in per window with probability
  ``beta_i = beta0 * decay^(i-1)``; every recorded frame is labelled by the expert; the new
  drives join the data and the model is fine-tuned from the previous round (``train --init``);
* after each round the model drives the *validation* seeds (never the test seeds) in the
  lock-step loop; the round with the best validation autonomy is the result (ties: the later).

The measured state the car fed back is kept apart from the expert's label (``expert:DIR``
data, :class:`~invehicle.data.clips.Sequence.feedback`), so a model with measured feedback
learns to correct from the image and cannot copy its input.

Every step is a subprocess of the project's own commands (``invehicle sim generate``,
``invehicle train``, ``invehicle sim drive``), each logged under ``OUT``; a finished step is
not repeated when the command is run again (``OUT/dagger.json`` keeps what each round did).
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

from ..cli._common import number
from ..paths import project_root
from ..sim.sweep import parse_seeds
from ..sim.viewpoint import MAX_VIEW_OFFSET_M

__all__ = ["DaggerConfig", "run_dagger", "round_table"]

log = logging.getLogger(__name__)


@dataclass
class DaggerConfig:
    out: Path
    rounds: int = 3
    model: str = "deep_steering"
    demo_seeds: tuple[int, ...] = (101, 102, 103, 104)
    demo_minutes: float = 3.0
    drive_seeds: int = 4            # seeds driven per round (distinct every round)
    drive_seed_base: int = 2000     # round i drives drive_seed_base + 100 i + k
    drive_s: float = 120.0
    val_seeds: tuple[int, ...] = (500, 501, 502, 503, 504)
    val_s: float = 120.0
    beta0: float = 0.5
    beta_decay: float = 0.5
    epochs0: int = 6
    epochs: int = 3                 # per fine-tuning round
    size: str = "320x240"
    jobs: int = 2
    threads: int = 2
    view_offset_m: float | None = None  # recovery-view twins of the demonstrations
    train_args: list[str] = field(default_factory=list)

    def seeds_of(self, round_: int) -> list[int]:
        return [self.drive_seed_base + 100 * round_ + k for k in range(self.drive_seeds)]

    def beta_of(self, round_: int) -> float:
        return self.beta0 * self.beta_decay ** (round_ - 1)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "invehicle.cli", *args]


def _run(cmd: list[str], log_path: Path) -> None:
    """Run one step, its output in ``log_path``; a failure names the step and its log."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with open(log_path, "w") as fh:
        fh.write(" ".join(cmd) + "\n")
        fh.flush()
        result = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=project_root())
    log.info("%s: %.0f s", log_path.stem, time.monotonic() - t0)
    if result.returncode != 0:
        tail = log_path.read_text(errors="replace").splitlines()[-5:]
        raise RuntimeError(f"{' '.join(cmd[2:5])} failed ({result.returncode}); see "
                           f"{log_path}: {' | '.join(tail)}")


def _demos(cfg: DaggerConfig) -> list[str]:
    """The expert-labelled demonstrations (and their recovery-view twins), generated ``jobs``
    at a time where missing."""
    jobs = [(seed, cfg.out / "demos" / f"seed_{seed}", ()) for seed in cfg.demo_seeds]
    if cfg.view_offset_m is not None:
        jobs += [(seed, cfg.out / "demos" / f"views_seed_{seed}",
                  ("--view-offset", str(cfg.view_offset_m))) for seed in cfg.demo_seeds]

    def generate(job: tuple[int, Path, tuple[str, ...]]) -> None:
        seed, drive, extra = job
        if (drive / "map.png").is_file():  # generate writes its pictures last
            return
        shutil.rmtree(drive, ignore_errors=True)  # a half-written earlier attempt
        _run(_cli("sim", "generate", "-o", str(drive), "--minutes", str(cfg.demo_minutes),
                  "--seed", str(seed), "--size", cfg.size, "--labels", "expert", *extra, "-q"),
             cfg.out / "logs" / f"generate_{drive.name}.log")

    with ThreadPoolExecutor(max_workers=max(1, cfg.jobs)) as pool:
        list(pool.map(generate, jobs))
    return [f"expert:{drive}" for _, drive, _ in jobs]


def _train(cfg: DaggerConfig, out: Path, data: list[str], epochs: int,
           init: Path | None) -> dict:
    summary_path = out / "summary.json"
    if summary_path.is_file():
        return json.loads(summary_path.read_text())
    cmd = _cli("train", "--model", cfg.model, "-o", str(out), "--epochs", str(epochs),
               "--threads", str(cfg.threads), "--json", *sum((["--data", d] for d in data), []))
    if init is not None:
        cmd += ["--init", str(init)]  # the model options then are the checkpoint's
    cmd += cfg.train_args
    if out.exists():
        cmd.append("--force")  # an interrupted earlier attempt of this very step
    log_path = cfg.out / "logs" / f"train_{out.parent.name}.log"
    _run(cmd, log_path)
    lines = [ln for ln in log_path.read_text().splitlines() if ln.startswith("{")]
    summary = json.loads(lines[-1])
    summary_path.write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def _drive(cfg: DaggerConfig, ckpt: Path, seeds: list[int], seconds: float, out: Path,
           record: Path | None = None, beta: float = 0.0) -> dict:
    results = out / "results.json"
    if results.is_file():
        return json.loads(results.read_text())
    cmd = _cli("sim", "drive", "--checkpoint", str(ckpt), "--seeds",
               ",".join(map(str, seeds)), "--duration", str(seconds), "--jobs", str(cfg.jobs),
               "--size", cfg.size, "-o", str(out), "--force", "-q")
    if record is not None:
        cmd += ["--record", str(record), "--beta", str(beta)]
    _run(cmd, cfg.out / "logs" / f"drive_{out.parent.name}_{out.name}.log")
    return json.loads(results.read_text())


def run_dagger(cfg: DaggerConfig) -> list[dict]:
    """All rounds (skipping what an earlier run of the same folder finished); the rows."""
    cfg.out.mkdir(parents=True, exist_ok=True)
    data = _demos(cfg)
    rows: list[dict] = []
    ckpt: Path | None = None
    for r in range(cfg.rounds + 1):
        folder = cfg.out / f"round_{r}"
        beta = 0.0 if r == 0 else cfg.beta_of(r)
        if r > 0:
            assert ckpt is not None
            drives = folder / "drives"
            if not (folder / "driven" / "results.json").is_file():
                shutil.rmtree(drives, ignore_errors=True)  # a half-recorded earlier attempt
            driven = _drive(cfg, ckpt, cfg.seeds_of(r), cfg.drive_s, folder / "driven",
                            record=drives, beta=beta)
            data += [f"expert:{d}" for d in sorted(drives.glob("seed_*"))]
        else:
            driven = None
        summary = _train(cfg, folder / "model", data, cfg.epochs0 if r == 0 else cfg.epochs,
                         ckpt)
        ckpt = Path(summary["best"])
        val = _drive(cfg, ckpt, list(cfg.val_seeds), cfg.val_s, folder / "val")
        rows.append(_row(r, beta, data, summary, driven, val, ckpt))
        (cfg.out / "dagger.json").write_text(json.dumps(
            {"config": _config_dict(cfg), "rounds": rows}, indent=1) + "\n")
        for line in round_table(rows):
            log.info(line)
    return rows


def _row(r: int, beta: float, data: list[str], summary: dict, driven: dict | None,
         val: dict, ckpt: Path) -> dict:
    agg = val["aggregate"]
    return {"round": r, "beta": beta, "drives": len(data),
            "train_frames": summary.get("train_frames"),
            "val_rmse_rad": summary.get("best_val_rmse"), "checkpoint": str(ckpt),
            "driven_autonomy_pct": None if driven is None
            else driven["aggregate"]["mean_autonomy_pct"],
            "val_autonomy_pct": agg["mean_autonomy_pct"],
            "val_interventions": agg["interventions"],
            "val_per_10km": agg["interventions_per_10km"],
            "val_offset_p95_m": agg["lateral_offset_p95_abs_m"]}


def best_round(rows: list[dict]) -> dict:
    """The round chosen on the validation seeds: best autonomy, then fewer interventions,
    then the later round."""
    return max(rows, key=lambda r: (r["val_autonomy_pct"], -r["val_interventions"], r["round"]))


def round_table(rows: list[dict]) -> list[str]:
    head = ("| round | beta | drives | training frames | open-loop val RMSE (rad) | "
            "autonomy while collecting | val autonomy | val interventions | per 10 km | "
            "offset p95 (m) |")
    out = [head, "|" + "---|" * 10]
    for r in rows:
        collected = ("" if r["driven_autonomy_pct"] is None
                     else f"{r['driven_autonomy_pct']:.1f}%")
        out.append(f"| {r['round']} | {r['beta']:.2f} | {r['drives']} | {r['train_frames']} | "
                   f"{r['val_rmse_rad']:.4f} | {collected} | {r['val_autonomy_pct']:.1f}% | "
                   f"{r['val_interventions']} | {r['val_per_10km']:.1f} | "
                   f"{r['val_offset_p95_m']:.2f} |")
    return out


def _config_dict(cfg: DaggerConfig) -> dict:
    out = asdict(cfg)
    out["out"] = str(cfg.out)
    return out


def _parser() -> argparse.ArgumentParser:
    d = DaggerConfig(Path("."))
    p = argparse.ArgumentParser(prog="python -m invehicle.train.dagger",
                                description=__doc__.split("\n\n")[1])
    p.add_argument("-o", "--out", type=Path, required=True)
    p.add_argument("--rounds", type=int, default=d.rounds)
    p.add_argument("--model", choices=("deep_steering", "pilotnet"), default=d.model)
    p.add_argument("--demo-seeds", type=parse_seeds, default=list(d.demo_seeds))
    p.add_argument("--demo-minutes", type=float, default=d.demo_minutes)
    p.add_argument("--drive-seeds", type=int, default=d.drive_seeds)
    p.add_argument("--drive-s", type=float, default=d.drive_s)
    p.add_argument("--val-seeds", type=parse_seeds, default=list(d.val_seeds))
    p.add_argument("--val-s", type=float, default=d.val_s)
    p.add_argument("--beta0", type=float, default=d.beta0)
    p.add_argument("--beta-decay", type=float, default=d.beta_decay)
    p.add_argument("--epochs0", type=int, default=d.epochs0)
    p.add_argument("--epochs", type=int, default=d.epochs)
    p.add_argument("--jobs", type=int, default=d.jobs)
    p.add_argument("--threads", type=int, default=d.threads)
    p.add_argument("--view-offset", default=None, metavar="M",
                   type=number(lo=0.0, lo_open=True, hi=MAX_VIEW_OFFSET_M, unit="m"),
                   help="also train on recovery-view twins of the demonstrations: rendered "
                        "from a camera wandering up to M m off the car's path, labelled by the "
                        "expert (sim generate --view-offset)")
    p.add_argument("--release", type=Path, metavar="PT",
                   help="copy the chosen round's checkpoint to PT (e.g. "
                        "models/deep_steering_sim.pt) and write its model card beside it; then "
                        "run tools/export_models.py PT for the ONNX file")
    p.add_argument("--train-arg", action="append", default=[], dest="train_args",
                   metavar="ARG", help="passed to every invehicle train (repeatable), e.g. "
                   "--train-arg=--feedback --train-arg=measured (model options apply to round "
                   "0; later rounds fine-tune its network)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    cfg = DaggerConfig(out=args.out, rounds=args.rounds, model=args.model,
                       demo_seeds=tuple(args.demo_seeds), demo_minutes=args.demo_minutes,
                       drive_seeds=args.drive_seeds, drive_s=args.drive_s,
                       val_seeds=tuple(args.val_seeds), val_s=args.val_s, beta0=args.beta0,
                       beta_decay=args.beta_decay, epochs0=args.epochs0, epochs=args.epochs,
                       jobs=args.jobs, threads=args.threads, view_offset_m=args.view_offset,
                       train_args=args.train_args)
    if args.release is not None and args.release.suffix != ".pt":
        raise SystemExit(f"--release {args.release}: must name a .pt file")
    rows = run_dagger(cfg)
    best = best_round(rows)
    sys.stdout.write("\n".join(round_table(rows)) + f"\nchosen on the validation seeds: round "
                     f"{best['round']}, {best['checkpoint']}\n")
    if args.release is not None:
        release(best, rows, args.release, _command(argv), view_offset_m=args.view_offset)
        sys.stdout.write(f"released {args.release} and {args.release.with_suffix('.md')}\n")
    return 0


def _command(argv: list[str] | None) -> str:
    words = sys.argv[1:] if argv is None else argv
    return "python -m invehicle.train.dagger " + " ".join(words)


def release(best: dict, rows: list[dict], target: Path, command: str,
            view_offset_m: float | None = None) -> None:
    """Copy the chosen checkpoint to ``target`` (atomically) and write its card.

    A release replaces the project's own released file, so it is overwritten; the checkpoint
    is loaded first (its weights' SHA-256 verified), so a damaged file is never released.
    """
    from ..model.checkpoint import load_checkpoint
    from ..outputs import atomic_path
    from .cards import write_dagger_card

    source = Path(best["checkpoint"])
    load_checkpoint(source)
    with atomic_path(target, force=True) as tmp:
        shutil.copyfile(source, tmp)
    labels = ("the expert's command (the reference controller's pure pursuit on ground truth) "
              "at every frame, for the human's demonstrations"
              + ("" if view_offset_m is None else
                 f", for their recovery-view twins (frames rendered up to {view_offset_m:g} m "
                 "off the car's path, labelled for that displaced pose)")
              + " and for the model's own drives; the fed-back state is the measured one (the "
              "car's own angle, speed and torque on the bus), never the label.")
    write_dagger_card(target, rows, best, round_table(rows), command, labels)


if __name__ == "__main__":
    sys.exit(main())
