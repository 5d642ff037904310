"""Model cards: the Markdown file beside each released checkpoint in models/.

Written from the checkpoint and the evaluation that produced it, so the card's numbers are the
ones the results command measured, never typed by hand.
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path
from typing import Any

from ..model.checkpoint import load_checkpoint, weights_sha256
from .evaluate import EvalRow
from .summary import machine

__all__ = ["write_card", "write_dagger_card"]


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4f}"


def write_card(ckpt_path: Path, trained: Any, by_name: dict[str, EvalRow], rows: list[EvalRow],
               command: str, title: str, val_rows: list[EvalRow] | None = None) -> Path:
    """``ckpt_path`` with ``.md``: what it is, data, the command, its numbers, its limits.

    ``rows`` are the test figures; ``val_rows``, where given, the validation figures that
    chose the epoch, shown beside them (never instead of them)."""
    val = {r.name: r for r in val_rows or []}
    head = ("| model | test angle RMSE (rad) | validation angle RMSE (rad) | frames | note |",
            "|---|---|---|---|---|") if val else ("| model | angle RMSE (rad) | frames | note |",
                                                  "|---|---|---|---|")
    ckpt = load_checkpoint(ckpt_path)
    row = by_name[trained.entry.name]
    cfg = ckpt.config.to_dict()
    size_mb = ckpt_path.stat().st_size / 1e6
    norm = ckpt.norm
    lines = [
        f"# {ckpt_path.name}", "",
        f"{ckpt.kind}, feedback mode **{ckpt.feedback_mode}**, {trained.params:,} parameters, "
        f"{size_mb:.1f} MB. Released {_dt.date.today().isoformat()} on {machine()}. Weights "
        f"SHA-256 `{weights_sha256(ckpt.state_dict)}` (checked on every load).", "",
        "## Data", "",
        f"Trained on `{ckpt.provenance.get('data')}` ({ckpt.provenance.get('train_frames')} "
        f"training frames); model selection on {ckpt.provenance.get('val')}. Best epoch "
        f"{trained.summary['best_epoch']} of {trained.summary['epochs']}.", "",
        f"Recipe: {_recipe(trained.recipe or trained.entry.recipe)}.", "",
        "## Reproduce", "", "```sh", command, "```", "",
        f"## Numbers ({title})", "",
        *head,
        *[f"| {r.name}{' (this model)' if r.name == row.name else ''} | {_fmt(r.rmse)} | "
          + (f"{_fmt(val[r.name].rmse) if r.name in val else ''} | " if val else "")
          + f"{r.frames} | {r.note} |" for r in rows], "",
        *_input_output_config(cfg, norm,
                              "Use: `StreamingPredictor.from_checkpoint(path)` "
                              "(invehicle/model/streaming.py), `invehicle eval --checkpoint "
                              f"models/{ckpt_path.name} --data udacity:DIR`."),
    ]
    card = ckpt_path.with_suffix(".md")
    card.write_text("\n".join(lines))
    return card


def _input_output_config(cfg: dict[str, Any], norm: Any, use: str) -> list[str]:
    """The sections every card ends with: what goes in and out, how to use it, the config."""
    return [
        "## Input and output", "",
        f"Input: {_input(cfg)}. Output: (speed m/s, torque, steering-wheel angle rad, positive "
        "= left), unstandardised with the stored statistics: mean "
        f"{[round(v, 4) for v in norm.mean]}, std {[round(v, 4) for v in norm.std]}, "
        f"labelled {list(norm.labelled)} (unlabelled fields are reported as NaN).", "",
        use, "",
        "## Config", "", "```", *(f"{k} = {v}" for k, v in cfg.items()), "```", "",
    ]


def _input(cfg: dict[str, Any]) -> str:
    crop = f"top {cfg.get('crop_top', 0):.0%} of the image removed"
    if "clip_frames" in cfg:
        return (f"RGB frames resized to {cfg['width']}x{cfg['height']} after cropping ({crop}), "
                f"{cfg['clip_frames']}-frame clips in training (receptive field "
                f"{1 + sum(layer[1] - 1 for layer in cfg['layers'])} frames)")
    return f"one YUV frame, {cfg.get('width', 200)}x{cfg.get('height', 66)} after cropping ({crop})"


def _recipe(cfg: Any) -> str:
    average = f"EMA {cfg.ema:g}" if cfg.ema else "none"
    return (f"Adam lr {cfg.lr:g} halved on plateau, weight decay {cfg.weight_decay:g}, "
            f"{cfg.epochs} epochs, batch {cfg.batch} clips / {cfg.frame_batch} frames, gradient "
            f"norm clipped at {cfg.clip_grad:g}, mirroring {cfg.mirror}, weight average "
            f"{average}, seed {cfg.seed}")


def write_dagger_card(ckpt_path: Path, rows: list[dict], chosen: dict, table: list[str],
                      command: str, labels: str) -> Path:
    """The card of a model released from a DAgger run (:mod:`invehicle.train.dagger`).

    Its numbers are the run's own: the rounds' validation-seed table (what chose the round).
    Held-out numbers are not written here, since the release must not depend on them; they
    are in docs/results.md, measured afterwards by tools/closed_loop_sim.py.
    """
    ckpt = load_checkpoint(ckpt_path)
    cfg = ckpt.config.to_dict()
    params = sum(int(t.numel()) for t in ckpt.state_dict.values() if hasattr(t, "numel"))
    norm = ckpt.norm
    lines = [
        f"# {ckpt_path.name}", "",
        f"{ckpt.kind}, feedback mode **{ckpt.feedback_mode}**, {params:,} parameters "
        f"(tensors in the state dict), {ckpt_path.stat().st_size / 1e6:.1f} MB. Released "
        f"{_dt.date.today().isoformat()} on {machine()}. Weights SHA-256 "
        f"`{weights_sha256(ckpt.state_dict)}` (checked on every load).", "",
        "## Data", "",
        f"Labels: {labels}", "",
        f"DAgger round {chosen['round']} of {len(rows) - 1}, chosen on the validation seeds "
        f"(best autonomy, then fewest interventions): {chosen['train_frames']} training "
        f"frames from {chosen['drives']} drives. Trained on `{ckpt.provenance.get('data')}`.",
        "",
        "## Reproduce", "", "```sh", command, "```", "",
        "## Rounds (lock-step closed loop on the validation seeds)", "", *table, "",
        "Held-out seeds (1000 and up) are reported in docs/results.md, measured after the "
        "release with tools/closed_loop_sim.py; no choice was made on them.", "",
        *_input_output_config(cfg, norm,
                              f"Use: `invehicle demo --checkpoint models/{ckpt_path.name}`, "
                              f"`invehicle sim drive --checkpoint models/{ckpt_path.name} "
                              "--seeds 1000-1019`, `StreamingPredictor.from_checkpoint(path)` "
                              "(invehicle/model/streaming.py)."),
    ]
    card = ckpt_path.with_suffix(".md")
    card.write_text("\n".join(lines))
    return card
