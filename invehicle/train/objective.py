"""The training objective: J = 10 * L_steer + L_speed + L_torque, and the two-unroll scheme.

Each L is the mean per-frame squared error of a standardised field over the frames where that
field is labelled; an unlabelled field (NaN target, e.g. HMB_3's speed and torque) contributes
neither loss nor gradient. The two unrolls share the feature extractor's output and all weights:
the ground-truth unroll feeds the previous TRUE state back, the autoregressive one feeds the
network's own previous output. The unroll matching the model's test-time feedback mode is the
main term; the other one is an auxiliary term with weight ``aux_weight``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

from ..model.config import FIELDS
from ..model.deep_steering import DeepSteering, State

__all__ = ["FIELD_WEIGHTS", "masked_loss", "UnrollStates", "TwoUnroll", "FrameLoss"]

FIELD_WEIGHTS = torch.tensor([1.0, 1.0, 10.0])  # speed, torque, angle


def masked_loss(pred: Tensor, target: Tensor) -> tuple[Tensor, Tensor]:
    """(J, per-field mean squared errors [3]); ``target`` NaN marks a missing label."""
    mask = torch.isfinite(target)
    err = torch.where(mask, pred - torch.nan_to_num(target), torch.zeros_like(pred)) ** 2
    dims = tuple(range(err.dim() - 1))
    count = mask.sum(dim=dims).clamp(min=1)
    per_field = err.sum(dim=dims) / count
    return (FIELD_WEIGHTS.to(pred) * per_field).sum(), per_field.detach()


class UnrollStates(NamedTuple):
    """Carried between consecutive clips of a stream: shared ConvLSTM state, two predictors."""

    gt: State
    ar: State

    def detach(self) -> UnrollStates:
        return UnrollStates(self.gt.detach(), self.ar.detach())

    def reset(self, mask: Tensor) -> UnrollStates:
        """Zero the state of batch elements where ``mask`` [B] is true (a new run starts)."""
        keep = (~mask).to(self.gt.y.dtype)

        def scale(s: State) -> State:
            return State(*(t * keep.view(-1, *([1] * (t.dim() - 1))) for t in s))
        return UnrollStates(scale(self.gt), scale(self.ar))


class TwoUnroll(nn.Module):
    """Loss of one batch of clips under both feedback modes (the module DDP wraps)."""

    def __init__(self, model: DeepSteering, aux_weight: float) -> None:
        super().__init__()
        self.model = model
        self.aux_weight = aux_weight
        self.main = "ar" if model.config.feedback_mode == "autoregressive" else "gt"

    def forward(self, clip: Tensor, target: Tensor, states: UnrollStates,
                fed_back: Tensor | None = None
                ) -> tuple[Tensor, dict[str, Tensor], UnrollStates]:
        """``clip`` [B, 3, T, H, W]; ``target`` standardised labels [B, T, 3] (NaN missing);
        ``fed_back``: the standardised state the ground-truth unroll feeds back (default the
        labels; the measured state where the labels are an expert's, see data.clips)."""
        m = self.model
        r = m.config.receptive_frames
        feats, conv_h, conv_c = m.features(clip, states.gt)
        predicted = target[:, r - 1:]
        prev = (target if fed_back is None else fed_back)[:, r - 2:-1]
        prev_valid = torch.isfinite(prev[..., FIELDS.index("angle")])
        prev = torch.nan_to_num(prev)
        out_gt, h, c, y = m.steer(feats, states.gt, prev, prev_valid)
        gt = State(conv_h, conv_c, h, c, y)
        j_gt, f_gt = masked_loss(out_gt, predicted)
        if not m.config.feedback:  # without feedback both unrolls are the same computation
            return j_gt, {"gt": f_gt, "ar": f_gt}, UnrollStates(gt, gt)
        out_ar, h, c, y = m.steer(feats, states.ar, None, None)
        ar = State(conv_h, conv_c, h, c, y)
        j_ar, f_ar = masked_loss(out_ar, predicted)
        main, aux = (j_ar, j_gt) if self.main == "ar" else (j_gt, j_ar)
        return main + self.aux_weight * aux, {"gt": f_gt, "ar": f_ar}, UnrollStates(gt, ar)


class FrameLoss(nn.Module):
    """Single-frame models (PilotNet): J over the angle only (they predict nothing else)."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, x: Tensor, angle: Tensor) -> tuple[Tensor, Tensor]:
        pred = self.model(x)[:, 0]
        err = ((pred - angle) ** 2).mean()
        return FIELD_WEIGHTS[2] * err, err.detach()
