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

Label file ``DRIVE/expert.csv``, one row per frame (:data:`LABEL_COLUMNS`): ``capture_ns`` (the
frame's file name), ``t_s`` (since the drive's first tick), ``wheel_deg`` (the steering wheel at
capture, whoever steered), ``expert_angle_deg`` (the expert's steering-wheel command, + left),
``policy`` (whose command the runtime was given for this frame: ``human`` in a generated
drive, ``model``, ``expert`` or ``controller`` in a recorded one) and ``engaged`` (1 if the
kit steered at capture).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import DataError
from .controller import Controller, ControllerConfig
from .world import Truth, World

__all__ = ["LABEL_FILE", "LABEL_COLUMNS", "Expert", "ExpertPrediction", "ExpertPredictor",
           "MixedPredictor", "ExpertLabelWriter", "ExpertLabels", "read_expert_labels"]

LABEL_FILE = "expert.csv"
LABEL_COLUMNS = ("capture_ns", "t_s", "wheel_deg", "expert_angle_deg", "policy", "engaged")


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


class ExpertLabelWriter:
    """Writes ``DRIVE/expert.csv`` row by row (see the module docstring)."""

    def __init__(self, root: str | Path) -> None:
        self.path = Path(root) / LABEL_FILE
        self._fh = open(self.path, "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._csv = csv.writer(self._fh)
        self._csv.writerow(LABEL_COLUMNS)
        self.rows = 0

    def add(self, capture_ns: int, t_s: float, wheel_deg: float, expert_deg: float,
            policy: str, engaged: bool) -> None:
        self._csv.writerow([capture_ns, f"{t_s:.3f}", f"{wheel_deg:.3f}", f"{expert_deg:.3f}",
                            policy, int(engaged)])
        self.rows += 1

    def close(self) -> None:
        self._fh.close()


@dataclass(frozen=True)
class ExpertLabels:
    """The columns of an ``expert.csv``; angles in degrees (steering wheel, + left)."""

    times_ns: np.ndarray
    t_s: np.ndarray
    wheel_deg: np.ndarray
    expert_deg: np.ndarray
    policy: list[str]
    engaged: np.ndarray

    def __len__(self) -> int:
        return len(self.times_ns)

    @property
    def expert_rad(self) -> np.ndarray:
        """The labels in the training data's unit (rad, like the CAN angle field)."""
        return np.radians(self.expert_deg)


def read_expert_labels(root: str | Path) -> ExpertLabels:
    """The expert labels of the drive at ``root``; one line naming the file and row if bad."""
    path = Path(root) / LABEL_FILE
    if not path.is_file():
        raise DataError(f"{root}: no {LABEL_FILE} (generate with --labels expert, or record "
                        "with sim drive --record)")
    cols: dict[str, list] = {c: [] for c in LABEL_COLUMNS}
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        if tuple(next(reader, ())) != LABEL_COLUMNS:
            raise DataError(f"{path}: header must be {','.join(LABEL_COLUMNS)}")
        for line, row in enumerate(reader, start=2):
            if len(row) != len(LABEL_COLUMNS):
                raise DataError(f"{path}:{line}: expected {len(LABEL_COLUMNS)} fields")
            try:
                cols["capture_ns"].append(int(row[0]))
                for name, cell in zip(LABEL_COLUMNS[1:4], row[1:4], strict=True):
                    cols[name].append(float(cell))
                cols["engaged"].append(int(row[5]))
            except ValueError as exc:
                raise DataError(f"{path}:{line}: {exc}") from None
            cols["policy"].append(row[4])
    return ExpertLabels(np.asarray(cols["capture_ns"], np.int64), np.asarray(cols["t_s"]),
                        np.asarray(cols["wheel_deg"]), np.asarray(cols["expert_angle_deg"]),
                        cols["policy"], np.asarray(cols["engaged"], bool))
