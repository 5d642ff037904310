"""Evaluate one checkpoint on data specs: the rows, the JSON/Markdown, the angle-curve figure."""

from __future__ import annotations

import datetime as _dt
import logging
import platform
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..data.clips import Sequence, select_frames
from ..errors import DataError
from ..model.checkpoint import load_model
from ..model.streaming import preprocess_of
from ..outputs import atomic_path
from .evaluate import EvalRow, ModelUnderTest, evaluate
from .report import plot_angle_curve, rows_to_json, rows_to_markdown

__all__ = ["CheckpointEval", "evaluate_checkpoint", "machine"]

log = logging.getLogger(__name__)


def machine() -> str:
    import os

    import torch
    return (f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"torch {torch.__version__}")


@dataclass
class CheckpointEval:
    rows: list[EvalRow]
    json: dict[str, Any]
    markdown: str
    plot: Path | None


def evaluate_checkpoint(path: Path, specs: list[str],
                        loader: Callable[[list[str], Any], list[Sequence]], *,
                        frames: tuple[int | None, int | None] | None = None,
                        plot: Path | None = None, force: bool = False) -> CheckpointEval:
    """Evaluate ``path`` on ``specs``; ``plot``: write the angle curve there (atomically;
    ``force`` replaces an existing file)."""
    model, ckpt = load_model(path)
    seqs = loader(specs, preprocess_of(model))
    if frames is not None:
        seqs = select_frames(seqs, *frames)
    if not seqs:
        raise DataError(f"eval: no frames in {specs} (after --frames)")
    camera_only = all(s.camera_only for s in seqs)
    mode = ckpt.feedback_mode
    used = "autoregressive" if mode == "measured" and camera_only else mode
    if used != mode:
        log.warning("camera-only data: the measured-mode model runs autoregressively")
    mut = ModelUnderTest(path.stem, model, ckpt.norm, mode)
    rows, preds = evaluate([(mut, seqs)], ckpt.norm.mean, hold_is_oracle=used != "measured")
    rows[0].note = f"{ckpt.kind}, feedback {used}"
    meta = {"checkpoint": str(path), "data": specs, "feedback": used,
            "frames": rows[0].frames, "machine": machine(),
            "date": _dt.date.today().isoformat()}
    out_plot = None
    if plot is not None:
        truth = np.concatenate([s.labels[:, 2] for s in seqs])
        t0 = seqs[0].times_ns[0]
        t_s = np.concatenate([(s.times_ns - t0) / 1e9 for s in seqs])
        shown = {path.stem: np.concatenate(preds[path.stem])[:, 2]}
        with atomic_path(plot, force=force) as tmp:
            plot_angle_curve(tmp, t_s, truth, shown, f"{path.name} on {', '.join(specs)} "
                             f"({'no' if used == 'none' else used} feedback)")
        out_plot = Path(plot)
    head = (f"`{path}` ({ckpt.kind}, feedback {used}) on {', '.join(specs)}: "
            f"{rows[0].frames} frames; {meta['date']}, {meta['machine']}\n\n")
    return CheckpointEval(rows, rows_to_json(rows, **meta), head + rows_to_markdown(rows),
                          out_plot)
