"""The model stage of the runtime, as a protocol: anything with ``reset`` and ``step``.

The runtime never imports torch itself; :func:`load_predictor` does, when a checkpoint is
opened. :class:`~invehicle.model.streaming.StreamingPredictor` (the default),
:class:`~invehicle.model.streaming.ClipRecomputePredictor` (the whole network over the last
clip at every frame, the bench's baseline) and ``ConvRecomputePredictor`` satisfy
:class:`Predictor`; so can a test's fault-injecting model.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..errors import ConfigError, ModelError

__all__ = ["Predictor", "PREDICTORS", "load_predictor", "file_sha256"]

# streaming: cached ST-Conv slices (the runtime's); recompute: the whole network over the
# last clip at every frame (the naive runtime, the bench's baseline); conv-recompute: only
# the ST-Conv stack over the clip, the recurrences stepped once (in between)
PREDICTORS = {"streaming": "StreamingPredictor", "recompute": "ClipRecomputePredictor",
              "conv-recompute": "ConvRecomputePredictor"}


@runtime_checkable
class Predictor(Protocol):
    """One camera frame in, one prediction out (``Prediction``-like: ``angle_rad``,
    ``speed_mps``, ``torque``, ``ready``).

    ``receptive_frames``: frames needed after a reset before ``ready``; ``feedback_mode``:
    "measured" (feed the bus state back), "autoregressive" or "none" (feed nothing).
    """

    receptive_frames: int
    feedback_mode: str

    def reset(self) -> None: ...

    def step(self, image_bgr: np.ndarray,
             prev_state: tuple[float, float, float] | None = None) -> Any: ...


def load_predictor(path: str | Path, kind: str = "streaming", *, device: str = "cpu",
                   threads: int | None = 1) -> Predictor:
    """Open a checkpoint as a predictor; ``threads`` sets torch's intra-op threads (one is
    best in a loaded process: the tensors are small, a second thread only adds syncing)."""
    if kind not in PREDICTORS:
        raise ConfigError(f"predictor {kind!r}: expected one of {', '.join(PREDICTORS)}")
    if not Path(path).is_file():
        raise ModelError(f"{path}: checkpoint not found")
    import torch

    from ..model import streaming

    if threads is not None:
        if threads < 1:
            raise ConfigError(f"torch threads must be at least 1, got {threads}")
        torch.set_num_threads(threads)
    try:
        return getattr(streaming, PREDICTORS[kind]).from_checkpoint(path, device=device)
    except RuntimeError as exc:  # e.g. an unknown device string
        raise ModelError(f"{path}: cannot load on {device!r}: {exc}") from exc


def file_sha256(path: str | Path) -> str:
    """The checkpoint's SHA-256, for run.toml (which model drove this run)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
