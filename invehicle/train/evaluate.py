"""Predictions over whole sequences, the baselines, and RMSE on a common set of frames.

A sequence is processed as consecutive windows overlapping by ``R - 1`` frames with the recurrent
state carried, i.e. exactly the streaming predictor's computation (tests check they agree).

Feedback at evaluation time:
* ``autoregressive``: ``prev`` is never given; the network only ever sees its own outputs. No
  ground-truth value can reach the input (a test perturbs the labels and checks that the
  predictions do not move by a single bit).
* ``measured``: the previous frame's measured state (the labels, which are the CAN state at
  capture time, or ``Sequence.feedback`` where the labels are an expert's) is fed back, as
  the runtime does with the Kalman state. On camera-only data
  (``Sequence.camera_only``, e.g. HMB_3) a measured-mode model runs autoregressively instead.
The Hold baseline (previous true angle) is an oracle on camera-only data and is labelled so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ..data.clips import Sequence
from ..errors import DataError
from ..model.baselines import BASELINES
from ..model.config import FIELDS
from ..model.deep_steering import DeepSteering
from ..model.norm import Normaliser
from ..model.preprocess import to_tensor

__all__ = ["ModelUnderTest", "predict_sequence", "baseline_predictions", "rmse",
           "EvalRow", "evaluate"]

_CHUNK = 64  # predicted frames per window: memory stays small for any sequence length


@dataclass
class ModelUnderTest:
    name: str
    model: nn.Module
    norm: Normaliser
    feedback: str  # "autoregressive" | "measured" | "none"


@torch.inference_mode()
def predict_sequence(m: ModelUnderTest, seq: Sequence) -> np.ndarray:
    """SI predictions [N, 3] (NaN where not ready or never labelled)."""
    model = m.model.eval()
    out = np.full((len(seq), 3), np.nan)
    if not isinstance(model, DeepSteering):
        for a in range(0, len(seq), 256):
            x = to_tensor(seq.frames[a:a + 256])
            out[a:a + 256, 2] = model(x)[:, 0].double().numpy() * m.norm.std[2] + m.norm.mean[2]
        return out
    r = model.config.receptive_frames
    state = model.initial_state(1)
    std_labels = torch.as_tensor(np.nan_to_num(m.norm.standardise(seq.fed_back)))
    valid = torch.as_tensor(np.isfinite(seq.fed_back[:, FIELDS.index("angle")]))
    for first in range(r - 1, len(seq), _CHUNK):  # first predicted frame of the window
        last = min(first + _CHUNK, len(seq))
        clip = to_tensor(seq.frames[first - r + 1:last]).permute(1, 0, 2, 3)[None]
        prev = prev_valid = None
        if m.feedback == "measured" and not seq.camera_only:  # never feed a human label back
            prev = std_labels[first - 1:last - 1][None]
            prev_valid = valid[first - 1:last - 1][None]
        y, state = model(clip, state, prev, prev_valid)
        out[first:last] = m.norm.unstandardise(y[0].double().numpy())
    return out


def baseline_predictions(seq: Sequence, train_mean: tuple[float, float, float]
                         ) -> dict[str, np.ndarray]:
    """Zero, Mean (training mean) and Hold (previous measured value) for every field. With
    expert labels Hold holds the measured state (what a car has), not the expert's label."""
    return {name: fn(seq.fed_back if name == "Hold" else seq.labels, train_mean)
            for name, fn in BASELINES.items()}


def rmse(pred: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> float | None:
    ok = mask & np.isfinite(pred) & np.isfinite(truth)
    if not ok.any():
        return None
    return float(np.sqrt(np.mean((pred[ok] - truth[ok]) ** 2)))


@dataclass
class EvalRow:
    name: str
    rmse: float | None          # angle, rad
    frames: int
    rmse_speed: float | None
    rmse_torque: float | None
    note: str = ""


def evaluate(runs: list[tuple[ModelUnderTest, list[Sequence]]],
             train_mean: tuple[float, float, float], hold_is_oracle: bool
             ) -> tuple[list[EvalRow], dict[str, list[np.ndarray]]]:
    """Every model and the baselines on the same frames: those where every model is ready.

    ``runs`` pairs each model with the sequences read through its own preprocessing (PilotNet
    sees 200x66 YUV, Deep Steering its own crop); they must be the same frames.
    """
    ref = runs[0][1]
    for m, seqs in runs:
        if [len(s) for s in seqs] != [len(s) for s in ref]:
            raise DataError(f"eval: {m.name} was given different frames than {runs[0][0].name}")
    warmup = max(getattr(m.model.config, "receptive_frames", 1) for m, _ in runs) - 1
    preds: dict[str, list[np.ndarray]] = {m.name: [predict_sequence(m, s) for s in seqs]
                                          for m, seqs in runs}
    for k in ("Zero", "Mean", "Hold"):
        preds[k] = [baseline_predictions(s, train_mean)[k] for s in ref]
    masks = []
    for seq in ref:
        mask = np.zeros(len(seq), bool)
        mask[max(warmup, 1):] = True  # frame 0 has no previous state for Hold either
        masks.append(mask)
    mask, truth = np.concatenate(masks), np.concatenate([s.labels for s in ref])
    notes = {"Hold": "oracle: previous TRUE angle" if hold_is_oracle
             else "previous measured state", "Mean": "training mean", "Zero": ""}
    rows = []
    for name, parts in preds.items():
        p = np.concatenate(parts)
        cols = [rmse(p[:, j], truth[:, j], mask) for j in range(3)]
        frames = int((mask & np.isfinite(p[:, 2]) & np.isfinite(truth[:, 2])).sum())
        rows.append(EvalRow(name, cols[2], frames, cols[0], cols[1], notes.get(name, "")))
    return rows, preds
