"""The expert: the reference controller's command for any state of the world, from ground truth.

Behaviour cloning from the simulated human learns a wandering, noisy, delayed driver, and
never sees the states its own errors lead to (covariate shift). The reference controller of
:mod:`invehicle.sim.controller` (pure pursuit on the lane centre) can say what to steer in
*any* state, so it is used three ways:

* as a label beside the human's angle in a generated drive (``sim generate --labels expert``),
  computed from the ground truth at each frame's capture time;
* as the label of what the lock-step evaluator drove (``sim drive --record``), for DAgger;
* as a predictor in the runtime's decision path (``sim drive --controller reference|zigzag``),
  so the evaluator and its tests have baselines without a model.

:class:`Expert` wraps :class:`~invehicle.sim.controller.Controller` itself (its road is rebuilt
from the seed and checked against the world's road digest, and its ``angle`` is the one the
bus-loop controller sends), so the expert here and ``sim controller`` cannot drift apart.

The label file ``DRIVE/expert.csv`` is :mod:`invehicle.data.expert_labels` (the training data
loader reads it too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..data.expert_labels import (
    LABEL_COLUMNS,
    LABEL_FILE,
    ExpertLabels,
    ExpertLabelWriter,
    read_expert_labels,
)
from .controller import Controller, ControllerConfig
from .world import Truth, World

__all__ = ["LABEL_FILE", "LABEL_COLUMNS", "Expert", "ExpertPrediction", "ExpertPredictor",
           "MixedPredictor", "ExpertLabelWriter", "ExpertLabels", "read_expert_labels"]



class Expert:
    """The reference (or zig-zag) controller's steering-wheel angle for a world's states."""

    def __init__(self, world: World, mode: str = "reference") -> None:
        cfg = ControllerConfig(seed=world.seed, mode=mode, duration_s=world.duration_s)
        # bus and truth stream are never used here: only the controller's road and law are
        self.controller = Controller(cfg, bus=None, truth=None)  # type: ignore[arg-type]
        self.controller.prepare({"seed": world.seed, "duration_s": world.duration_s,
                                 "road": world.scene.road.digest()})
        self.mode = mode

    def angle_deg(self, truth: Truth, t: float | None = None) -> float:
        """The command (deg, + left) for the state ``truth``; ``t`` (s since the start, default
        the truth's own time) only moves the zig-zag's sinusoid."""
        record = {"x": truth.x, "y": truth.y, "yaw": truth.yaw, "s": truth.s,
                  "speed": truth.speed}
        return self.controller.angle(record, truth.t if t is None else t)


@dataclass(frozen=True)
class ExpertPrediction:
    """What :class:`ExpertPredictor` returns (the fields the runtime reads of a Prediction)."""

    angle_rad: float
    speed_mps: float
    torque: float
    ready: bool


class ExpertPredictor:
    """The expert as the runtime's model stage (the ``Predictor`` protocol): at each frame it
    returns the expert's command for the ground truth :meth:`observe` gave it at that frame's
    capture time, and ignores the image. Needs no warm-up and no feedback."""

    receptive_frames = 1
    feedback_mode = "none"

    def __init__(self, expert: Expert) -> None:
        self.expert = expert
        self._truth: Truth | None = None

    def observe(self, truth: Truth) -> None:
        """The ground truth at the capture time of the frame about to be stepped."""
        self._truth = truth

    def reset(self) -> None:
        """Nothing to forget: the expert has no memory."""

    def step(self, image_bgr: np.ndarray | None,  # noqa: ARG002 - the protocol's signature
             prev_state: tuple[float, float, float] | None = None) -> ExpertPrediction:  # noqa: ARG002
        truth = self._truth
        if truth is None:
            return ExpertPrediction(math.nan, math.nan, math.nan, False)
        return ExpertPrediction(math.radians(self.expert.angle_deg(truth)), truth.speed,
                                math.nan, True)


class MixedPredictor:
    """A model with the expert mixed in (DAgger's ``beta``): for a frame the caller marked with
    :meth:`use_expert`, the model still steps (its recurrent state follows the drive) but the
    expert's command is returned in place of a ready prediction. Same ``receptive_frames`` and
    ``feedback_mode`` as the model, so the runtime feeds and resets it as it would the model."""

    def __init__(self, model) -> None:
        self.model = model
        self.receptive_frames = int(getattr(model, "receptive_frames", 1))
        self.feedback_mode = str(getattr(model, "feedback_mode", "none"))
        self._expert_rad: float | None = None
        self.last_source = "model"

    def use_expert(self, angle_rad: float | None) -> None:
        """The next step returns ``angle_rad`` (the expert's) instead; None: the model's."""
        self._expert_rad = angle_rad

    def reset(self) -> None:
        self.model.reset()

    def step(self, image_bgr: np.ndarray, prev_state: tuple[float, float, float] | None = None):
        pred = self.model.step(image_bgr, prev_state)
        expert, self._expert_rad = self._expert_rad, None
        if expert is None or not pred.ready:
            self.last_source = "model"
            return pred
        self.last_source = "expert"
        return ExpertPrediction(expert, float(pred.speed_mps), float(pred.torque), True)


