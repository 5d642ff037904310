"""Small models and synthetic data for the model tests (real-data tests are marked data)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from invehicle.data.clips import Sequence
from invehicle.model.config import ModelConfig, preset

TINY = dict(width=48, height=32, crop_top=0.25, layers=((4, 3, 8, 4), (6, 2, 3, 2), (8, 2, 3, 1)),
            convlstm_channels=4, feature_dim=16, lstm_hidden=8)


def tiny_config(**changes) -> ModelConfig:
    """Same structure as the cpu preset (3-D convs, residual FCs, ConvLSTM, LSTM), a few
    thousand parameters, so a test trains or streams in well under a second."""
    return preset("cpu", **{**TINY, **changes})


def random_sequence(n: int, cfg: ModelConfig, seed: int = 0, camera_only: bool = False,
                    smooth: bool = True) -> Sequence:
    """A random "drive": frames already at the model's input size, smooth random labels."""
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 256, (n, cfg.height, cfg.width, 3), dtype=np.uint8)
    walk = np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0) if smooth else rng.normal(size=(n, 3))
    labels = walk + np.array([10.0, 0.0, 0.0])
    times = 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 50_000_000
    return Sequence(f"random{seed}", frames, labels, times, camera_only)


def write_udacity_dir(root: Path, frames: list[np.ndarray], ids: list[int],
                      angles: list[float], extra_rows: list[str] = ()) -> Path:
    """frames/<id>.jpg + labels.csv in the HMB_3 layout."""
    (root / "frames").mkdir(parents=True, exist_ok=True)
    for image, i in zip(frames, ids, strict=True):
        cv2.imwrite(str(root / "frames" / f"{i}.jpg"), image)
    rows = ["frame_id,steering_angle"] + [f"{i},{a!r}" for i, a in zip(ids, angles,
                                                                        strict=True)]
    (root / "labels.csv").write_text("\n".join([*rows, *extra_rows]) + "\n")
    return root
