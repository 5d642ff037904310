"""The trivial baselines every steering result must be read against: Zero, Mean, Hold.

They act on a sequence's labels (``[N, 3]`` speed, torque, angle in SI) and return predictions
of the same shape, frame by frame and causally:

* Zero: always 0 (the paper's "Zero" row; for the angle, "drive straight").
* Mean: the training set's mean (stored with every checkpoint's normalisation statistics).
* Hold: the previous frame's TRUE value. On bus data that is the previous measured state, the
  same information a measured-mode model gets; on camera-only data (HMB_3) it is an oracle no
  camera-only model has, and reports label it so. Frame 0 has no previous value (NaN).
"""

from __future__ import annotations

from collections.abc import Sequence as Seq

import numpy as np

__all__ = ["BASELINES", "zero", "mean", "hold"]


def zero(labels: np.ndarray, train_mean: Seq[float]) -> np.ndarray:
    return np.zeros_like(labels, dtype=np.float64)


def mean(labels: np.ndarray, train_mean: Seq[float]) -> np.ndarray:
    return np.broadcast_to(np.asarray(train_mean, np.float64), labels.shape).copy()


def hold(labels: np.ndarray, train_mean: Seq[float]) -> np.ndarray:
    out = np.full(labels.shape, np.nan)
    out[1:] = labels[:-1]
    return out


BASELINES = {"Zero": zero, "Mean": mean, "Hold": hold}
