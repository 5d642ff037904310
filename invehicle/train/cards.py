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

__all__ = ["write_card"]


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4f}"


def write_card(ckpt_path: Path, trained: Any, by_name: dict[str, EvalRow], rows: list[EvalRow],
               command: str, title: str) -> Path:
    """``ckpt_path`` with ``.md``: what it is, data, the command, its numbers, its limits."""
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
        "| model | angle RMSE (rad) | frames | note |", "|---|---|---|---|",
        *[f"| {r.name}{' (this model)' if r.name == row.name else ''} | {_fmt(r.rmse)} | "
          f"{r.frames} | {r.note} |" for r in rows], "",
        "## Input and output", "",
        f"Input: {_input(cfg)}. Output: (speed m/s, torque, steering-wheel angle rad, positive "
        "= left), unstandardised with the stored statistics: mean "
        f"{[round(v, 4) for v in norm.mean]}, std {[round(v, 4) for v in norm.std]}, "
        f"labelled {list(norm.labelled)} (unlabelled fields are reported as NaN).", "",
        "Use: `StreamingPredictor.from_checkpoint(path)` (invehicle/model/streaming.py), "
        f"`invehicle eval --checkpoint models/{ckpt_path.name} --data udacity:DIR`.", "",
        "## Config", "", "```", *(f"{k} = {v}" for k, v in cfg.items()), "```", "",
    ]
    card = ckpt_path.with_suffix(".md")
    card.write_text("\n".join(lines))
    return card


def _input(cfg: dict[str, Any]) -> str:
    crop = f"top {cfg.get('crop_top', 0):.0%} of the image removed"
    if "clip_frames" in cfg:
        return (f"RGB frames resized to {cfg['width']}x{cfg['height']} after cropping ({crop}), "
                f"{cfg['clip_frames']}-frame clips in training (receptive field "
                f"{1 + sum(layer[1] - 1 for layer in cfg['layers'])} frames)")
    return f"one YUV frame, 200x66 after cropping ({crop})"


def _recipe(cfg: Any) -> str:
    average = f"EMA {cfg.ema:g}" if cfg.ema else "none"
    return (f"Adam lr {cfg.lr:g} halved on plateau, weight decay {cfg.weight_decay:g}, "
            f"{cfg.epochs} epochs, batch {cfg.batch} clips / {cfg.frame_batch} frames, gradient "
            f"norm clipped at {cfg.clip_grad:g}, mirroring {cfg.mirror}, weight average "
            f"{average}, seed {cfg.seed}")
