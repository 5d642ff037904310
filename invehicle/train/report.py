"""Tables (Markdown, JSON) and figures (angle curves, loss curves) of evaluations and runs."""

from __future__ import annotations

import csv
import logging
import math
from collections.abc import Sequence as Seq
from pathlib import Path
from typing import Any

import numpy as np

from ..outputs import atomic_path
from .evaluate import EvalRow

__all__ = ["rows_to_json", "rows_to_markdown", "plot_angle_curve", "plot_losses"]

log = logging.getLogger(__name__)


def _fmt(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.4f}"


def rows_to_json(rows: Seq[EvalRow], **meta: Any) -> dict[str, Any]:
    """``{"models": [{name, rmse, frames, rmse_speed, rmse_torque, note}], **meta}``."""
    return {**meta, "models": [{"name": r.name, "rmse": r.rmse, "frames": r.frames,
                                "rmse_speed": r.rmse_speed, "rmse_torque": r.rmse_torque,
                                "note": r.note} for r in rows]}


def rows_to_markdown(rows: Seq[EvalRow], extra: dict[str, dict[str, str]] | None = None,
                     label: str = "angle RMSE (rad)") -> str:
    """One row per model; ``extra[name]`` adds columns (e.g. last-epoch RMSE, parameters), in
    the order they first appear."""
    extra = extra or {}
    extra_cols = list(dict.fromkeys(k for cols in extra.values() for k in cols))
    show_speed = any(r.rmse_speed is not None for r in rows)
    show_torque = any(r.rmse_torque is not None for r in rows)
    head = ["model", label] + (["speed RMSE (m/s)"] if show_speed else []) + \
        (["torque RMSE"] if show_torque else []) + extra_cols + ["frames", "note"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r.name, _fmt(r.rmse)] + ([_fmt(r.rmse_speed)] if show_speed else []) + \
            ([_fmt(r.rmse_torque)] if show_torque else []) + \
            [extra.get(r.name, {}).get(c, "") for c in extra_cols] + [str(r.frames), r.note]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _zoom_window(truth: np.ndarray, width: int) -> tuple[int, int]:
    """The ``width``-frame window with the most steering activity (the interesting part)."""
    if len(truth) <= width:
        return 0, len(truth)
    energy = np.convolve(np.nan_to_num(np.abs(truth)), np.ones(width), "valid")
    start = int(np.argmax(energy))
    return start, start + width


def plot_angle_curve(path: str | Path, t_s: np.ndarray, truth: np.ndarray,
                     preds: dict[str, np.ndarray], title: str, zoom_frames: int = 300) -> Path:
    """Ground truth vs predictions over time, plus a zoomed window (like the paper's figure)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax, zx) = plt.subplots(2, 1, figsize=(11, 6.5), height_ratios=[1, 1])
    a, b = _zoom_window(truth, zoom_frames)
    for axis, sl in ((ax, slice(None)), (zx, slice(a, b))):
        axis.plot(t_s[sl], truth[sl], color="black", lw=1.6, label="ground truth")
        for name, p in preds.items():
            axis.plot(t_s[sl], p[sl], lw=1.0, label=name)
        axis.set_ylabel("steering-wheel angle (rad)")
        axis.grid(alpha=0.3)
    ax.axvspan(t_s[a], t_s[b - 1], color="grey", alpha=0.15)
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8, ncol=3)
    zx.set_title(f"zoom: {t_s[b - 1] - t_s[a]:.0f} s window", fontsize=9)
    zx.set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_losses(log_csv: str | Path, path: str | Path) -> Path | None:
    """Training loss and validation RMSE per epoch from a run's log.csv."""
    log_csv = Path(log_csv)
    if not log_csv.is_file():
        return None
    with log_csv.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def col(name: str) -> np.ndarray:
        return np.array([float(r[name]) if r.get(name) else np.nan for r in rows])

    epochs = col("epoch")
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(epochs, col("train_loss"), label="train J")
    ax.set_xlabel("epoch")
    ax.set_ylabel("J = 10 steer + speed + torque (standardised)")
    ax.set_yscale("log")
    ax2 = ax.twinx()
    ax2.plot(epochs, col("val_rmse"), color="tab:red", label="validation angle RMSE")
    ax2.set_ylabel("validation angle RMSE (rad)")
    fig.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    with atomic_path(path, force=True) as tmp:  # the run's own figure, redrawn each run
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return Path(path)
