"""Standardisation of (speed, torque, angle): statistics of the training labels, kept with a model.

The paper trains on standardised angles; a model is only usable with the statistics it was trained
with, so they travel inside the checkpoint. A field with no labels at all (HMB_3 has no speed or
torque) is marked unlabelled: it is masked out of the loss, out of the feedback, and reported as
NaN rather than as an untrained number.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..errors import ModelError
from .config import FIELDS

__all__ = ["Normaliser"]


@dataclass(frozen=True)
class Normaliser:
    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    std: tuple[float, float, float] = (1.0, 1.0, 1.0)
    labelled: tuple[bool, bool, bool] = (True, True, True)

    @classmethod
    def from_labels(cls, labels: np.ndarray) -> Normaliser:
        """Statistics of ``labels`` [N, 3] (FIELDS order, NaN = missing) over labelled rows."""
        mean, std, labelled = [], [], []
        for j in range(len(FIELDS)):
            col = labels[:, j]
            col = col[np.isfinite(col)]
            ok = col.size > 1
            labelled.append(bool(ok))
            mean.append(float(col.mean()) if ok else 0.0)
            s = float(col.std()) if ok else 1.0
            std.append(s if s > 1e-6 else 1.0)
        return cls(tuple(mean), tuple(std), tuple(labelled))  # type: ignore[arg-type]

    def standardise(self, labels: np.ndarray) -> np.ndarray:
        return ((labels - np.asarray(self.mean)) / np.asarray(self.std)).astype(np.float32)

    def unstandardise(self, values: np.ndarray) -> np.ndarray:
        out = np.asarray(values, dtype=np.float64) * np.asarray(self.std) + np.asarray(self.mean)
        out[..., ~np.asarray(self.labelled)] = np.nan
        return out

    def tensors(self, dtype: torch.dtype = torch.float32
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(mean, std, labelled mask) as tensors of shape [3]."""
        return (torch.tensor(self.mean, dtype=dtype), torch.tensor(self.std, dtype=dtype),
                torch.tensor([float(v) for v in self.labelled], dtype=dtype))

    def to_dict(self) -> dict:
        return {"fields": list(FIELDS), "mean": list(self.mean), "std": list(self.std),
                "labelled": list(self.labelled)}

    @classmethod
    def from_dict(cls, data: dict) -> Normaliser:
        try:
            if list(data["fields"]) != list(FIELDS):
                raise ModelError(f"normalisation: fields {data['fields']} != {list(FIELDS)}")
            mean = tuple(float(v) for v in data["mean"])
            std = tuple(float(v) for v in data["std"])
            labelled = tuple(bool(v) for v in data["labelled"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"normalisation statistics: malformed ({exc})") from exc
        if not (len(mean) == len(std) == len(labelled) == len(FIELDS)) or min(std) <= 0:
            raise ModelError("normalisation statistics: need 3 means, 3 positive stds")
        return cls(mean, std, labelled)  # type: ignore[arg-type]
