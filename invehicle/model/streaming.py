"""One frame at a time: the predictor the in-vehicle runtime calls.

Contract (the runtime's side)::

    predictor = StreamingPredictor.from_checkpoint("models/deep_steering_sim.pt", device="cpu")
    predictor.reset()                                  # at start and after any gap in frames
    p = predictor.step(image_bgr, prev_state)          # once per camera frame, in order
    if p.ready: use p.angle_rad (steering-wheel angle, rad, positive = left), p.speed_mps, p.torque

* ``image_bgr``: HxWx3 uint8 BGR at any resolution; it is cropped/resized to ``input_size``.
* ``prev_state``: ``(speed m/s, torque Nm, angle rad)`` measured (Kalman-smoothed) at this frame's
  capture time, or None. As in the paper's 1-step-delayed recurrence, it becomes the feedback of
  the *next* frame: the prediction for frame k uses frames <= k and the state at frame k-1. None
  (or a state with a non-finite value) means autoregressive feedback for that step: the network's
  own previous prediction. ``feedback_mode`` says which the model was trained for ("measured" for
  the car, "autoregressive" for camera-only data such as HMB_3; "none" for PilotNet).
* ``ready`` is False for the first ``receptive_frames - 1`` frames after a reset (the 3-D
  convolutions need that much context); the values are then NaN. A field the model never saw
  labels for (speed and torque of a HMB_3 model) is always NaN.

Why it is cheap: the ST-Conv layers have valid temporal kernels, so the newest output slice of a
layer depends only on its last ``kt`` input slices. The predictor caches, per layer, the previous
``kt - 1`` input slices (frames for the first layer, activations after), computes just the newest
slice of every layer, and carries the ConvLSTM/LSTM state. This is an exact re-organisation of
:meth:`DeepSteering.forward` over the whole stream (equal within float rounding; a test checks
1e-5), while one step costs about one temporal slice instead of a whole 15-frame clip.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from .checkpoint import load_model
from .deep_steering import DeepSteering, State
from .norm import Normaliser
from .pilotnet import PilotNet
from .preprocess import Preprocess, to_tensor

__all__ = ["Prediction", "StreamStep", "StreamingPredictor", "ClipRecomputePredictor",
           "ConvRecomputePredictor", "preprocess_of"]


@dataclass(frozen=True)
class Prediction:
    """One frame's outputs in SI units (NaN while not ready or where never labelled)."""

    angle_rad: float
    speed_mps: float
    torque: float
    ready: bool


def preprocess_of(model: nn.Module) -> Preprocess:
    cfg = model.config
    if isinstance(model, PilotNet):
        return cfg.preprocess()
    return Preprocess(cfg.width, cfg.height, cfg.crop_top, cfg.crop_bottom, "rgb")


class StreamStep(nn.Module):
    """The per-frame computation as a pure function of (frame, feedback, caches, state).

    Shares the parameters of ``model``. ``caches[l]`` holds the previous ``kt_l - 1`` input
    slices of ST-Conv layer ``l`` (``[1, C_in, kt-1, h, w]``). ``prev`` is in SI units and is
    standardised here, so the exported ONNX graph has SI in and out.
    """

    def __init__(self, model: DeepSteering, norm: Normaliser) -> None:
        super().__init__()
        self.model = model
        mean, std, _ = norm.tensors(model.head.weight.dtype)
        self.register_buffer("mean", mean)
        self.register_buffer("std", std)

    def initial_caches(self, like: Tensor) -> list[Tensor]:
        cfg, caches = self.model.config, []
        h, w, ch = cfg.height, cfg.width, 3
        for (channels, kt, _k, _s), (oh, ow) in zip(cfg.layers, cfg.spatial_sizes(), strict=True):
            caches.append(like.new_zeros(1, ch, kt - 1, h, w))
            h, w, ch = oh, ow, channels
        return caches

    def convs(self, frame: Tensor, caches: list[Tensor]) -> tuple[list[Tensor], list[Tensor]]:
        """Newest output slice of every ST-Conv layer and the updated caches."""
        x, acts, new_caches = frame[:, :, None], [], []
        for layer, cache in zip(self.model.stconv, caches, strict=True):
            window = torch.cat([cache, x], dim=2)
            new_caches.append(window[:, :, 1:])
            x = layer(window)
            acts.append(x[:, :, 0])
        return acts, new_caches

    def recurrent(self, acts: list[Tensor], state: State, prev_si: Tensor, prev_valid: Tensor
                  ) -> tuple[Tensor, State]:
        """Aggregate the scales, step the ConvLSTM and the steering LSTM once."""
        m, total = self.model, None
        for scale, act in enumerate(acts):
            part = m.scale_feature(scale, act)
            total = part if total is None else total if part is None else total + part
        conv_h, conv_c = state.conv_h, state.conv_c
        if m.convlstm is not None:
            conv_h, conv_c = m.convlstm(acts[-1], (conv_h, conv_c))
            part = m.scale_feature(len(acts), conv_h)
            total = part if total is None else total + part
        feature = m.feature_dropout(total)
        prev = torch.nan_to_num((prev_si - self.mean) / self.std)
        fb = torch.where(prev_valid, prev, state.y)
        y, h, c = m.steer_step(feature, fb, state.lstm_h, state.lstm_c)
        return y, State(conv_h, conv_c, h, c, y)

    def forward(self, frame: Tensor, prev_si: Tensor, prev_valid: Tensor,
                caches: list[Tensor], state: State) -> tuple[Tensor, list[Tensor], State]:
        acts, caches = self.convs(frame, caches)
        y, state = self.recurrent(acts, state, prev_si, prev_valid)
        return y * self.std + self.mean, caches, state


class _Base:
    """Bookkeeping shared by the streaming and the recompute predictor."""

    def __init__(self, model: nn.Module, norm: Normaliser, device: str = "cpu",
                 dtype: torch.dtype = torch.float32) -> None:
        self.device = torch.device(device)
        self.dtype = dtype  # float64 only for exactness tests
        self.model = model.to(self.device, dtype).eval()
        self.norm = norm
        self.preprocess = preprocess_of(model)
        self.input_size = (self.preprocess.width, self.preprocess.height)
        cfg = model.config
        self.receptive_frames = cfg.receptive_frames
        self.feedback_mode = getattr(cfg, "feedback_mode", "none")
        self._labelled = np.asarray(norm.labelled)
        self.reset()

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str = "cpu"):
        model, ckpt = load_model(path)
        return cls(model, ckpt.norm, device)

    def reset(self) -> None:
        """Forget all context (call after a gap in frames or a change of drive)."""
        self.frames_seen = 0
        self._prev_si = torch.zeros(1, 3, device=self.device, dtype=self.dtype)
        self._prev_valid = torch.zeros(1, 1, dtype=torch.bool, device=self.device)

    def _frame_tensor(self, image_bgr: np.ndarray) -> Tensor:
        return to_tensor(self.preprocess.apply(image_bgr))[None].to(self.device, self.dtype)

    def _remember(self, prev_state: tuple[float, float, float] | None) -> None:
        ok = prev_state is not None and len(prev_state) == 3 and \
            all(math.isfinite(float(v)) for v in prev_state)
        if ok:
            self._prev_si = torch.tensor([[float(v) for v in prev_state]], device=self.device,
                                         dtype=self.dtype)
        self._prev_valid = torch.tensor([[ok]], device=self.device)

    def _prediction(self, y_si: Tensor | None) -> Prediction:
        if y_si is None:
            return Prediction(math.nan, math.nan, math.nan, False)
        vals = y_si[0].double().cpu().numpy()
        vals[~self._labelled] = np.nan
        speed, torque, angle = (float(v) for v in vals)
        return Prediction(angle, speed, torque, True)


class StreamingPredictor(_Base):
    """Per-frame Deep Steering (or PilotNet) inference with cached ST-Conv slices."""

    def reset(self) -> None:
        super().reset()
        if isinstance(self.model, DeepSteering):
            self._step = StreamStep(self.model, self.norm).to(self.device, self.dtype).eval()
            like = self._step.mean
            self._caches = self._step.initial_caches(like)
            self._state = self.model.initial_state(1, like)

    @torch.inference_mode()
    def step(self, image_bgr: np.ndarray, prev_state: tuple[float, float, float] | None = None
             ) -> Prediction:
        frame = self._frame_tensor(image_bgr)
        self.frames_seen += 1
        if isinstance(self.model, PilotNet):
            angle = self.model(frame)[0, 0] * self.norm.std[2] + self.norm.mean[2]
            return Prediction(float(angle), math.nan, math.nan, True)
        if self.frames_seen < self.receptive_frames:  # warm-up: only fill the conv caches
            _acts, self._caches = self._step.convs(frame, self._caches)
            self._remember(prev_state)
            return self._prediction(None)
        y_si, self._caches, self._state = self._step(frame, self._prev_si, self._prev_valid,
                                                     self._caches, self._state)
        self._remember(prev_state)
        return self._prediction(y_si)


class ConvRecomputePredictor(_Base):
    """Half-naive, for benchmarks and tests: re-run the ST-Conv stack over the last
    ``clip_frames`` frames at every frame, then step the recurrences once. Same outputs."""

    def reset(self) -> None:
        super().reset()
        self._frames: deque[Tensor] = deque(maxlen=self.model.config.clip_frames)
        self._step = StreamStep(self.model, self.norm).to(self.device, self.dtype).eval()
        self._state = self.model.initial_state(1, self._step.mean)

    @torch.inference_mode()
    def step(self, image_bgr: np.ndarray, prev_state: tuple[float, float, float] | None = None
             ) -> Prediction:
        self._frames.append(self._frame_tensor(image_bgr))
        self.frames_seen += 1
        if self.frames_seen < self.receptive_frames:
            self._remember(prev_state)
            return self._prediction(None)
        clip = torch.stack(list(self._frames), dim=2)
        acts = [a[:, :, -1] for a in self.model.stconv_outputs(clip)]
        y, self._state = self._step.recurrent(acts, self._state, self._prev_si, self._prev_valid)
        self._remember(prev_state)
        return self._prediction(y * self._step.std + self._step.mean)


class ClipRecomputePredictor(_Base):
    """The naive runtime, for benchmarks and tests: at every frame run the whole network
    (:meth:`DeepSteering.forward`) over the last ``clip_frames`` frames, i.e. ST-Conv stack,
    aggregation FCs, ConvLSTM and LSTM over all ``P`` predicted slices of the clip, starting
    from the recurrent state saved ``P`` frames earlier, and keep the last output. Same outputs
    as streaming; about a whole clip of work per frame."""

    def reset(self) -> None:
        super().reset()
        cfg = self.model.config
        self._frames: deque[Tensor] = deque(maxlen=cfg.clip_frames)
        self._states: deque[State] = deque(maxlen=cfg.predicted_per_clip)
        self._feedback: deque[tuple[Tensor, Tensor]] = deque(maxlen=cfg.predicted_per_clip)
        self._step = StreamStep(self.model, self.norm).to(self.device, self.dtype).eval()

    @torch.inference_mode()
    def step(self, image_bgr: np.ndarray, prev_state: tuple[float, float, float] | None = None
             ) -> Prediction:
        self._frames.append(self._frame_tensor(image_bgr))
        self.frames_seen += 1
        r = self.receptive_frames
        if self.frames_seen == max(r - 1, 1):  # the state before the first predicted frame
            self._states.append(self.model.initial_state(1, self._step.mean))
        if self.frames_seen < r:
            self._remember(prev_state)
            return self._prediction(None)
        prev = torch.nan_to_num((self._prev_si - self._step.mean) / self._step.std)
        self._feedback.append((prev, self._prev_valid))
        p = len(self._frames) - r + 1
        fb = list(self._feedback)[-p:]
        out, state = self.model(torch.stack(list(self._frames), dim=2), self._states[-p],
                                torch.stack([f[0][0] for f in fb])[None],
                                torch.stack([f[1][0, 0] for f in fb])[None])
        self._states.append(state)
        self._remember(prev_state)
        return self._prediction(out[:, -1] * self._step.std + self._step.mean)
