"""The model stage of the runtime, as a protocol: anything with ``reset`` and ``step``.

Two engines: ``onnx`` (:class:`~invehicle.runtime.onnx_predictor.OnnxStreamingPredictor`,
ONNX Runtime, no torch in the process) and ``torch``. ``auto`` (what ``invehicle run`` uses)
takes ONNX when the ``.onnx`` beside the checkpoint was exported from exactly that file (its
metadata holds the checkpoint's SHA-256) and the streaming predictor on the CPU was asked
for, else torch. The runtime never imports torch itself; :func:`load_predictor` does, on the
torch engine. :class:`~invehicle.model.streaming.StreamingPredictor` (the default),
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

__all__ = ["Predictor", "PREDICTORS", "ENGINES", "choose_engine", "load_predictor",
           "file_sha256"]

ENGINES = ("auto", "torch", "onnx")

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


def choose_engine(path: str | Path, kind: str = "streaming", engine: str = "auto",
                  device: str = "cpu") -> tuple[str, Path]:
    """(engine, model file) for checkpoint ``path``: see the module docstring. A ``.onnx``
    path is the ONNX engine's own file; ``onnx`` without a matching export is an error."""
    if engine not in ENGINES:
        raise ConfigError(f"engine {engine!r}: expected one of {', '.join(ENGINES)}")
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: checkpoint not found")
    if path.suffix == ".onnx":
        if engine == "torch":
            raise ConfigError(f"{path}: an ONNX file needs --engine onnx (or auto)")
        return "onnx", path
    if engine == "torch":
        return "torch", path
    from .onnx_predictor import onnx_for

    usable = kind == "streaming" and device == "cpu"
    found = onnx_for(path) if usable else None
    if found is not None:
        return "onnx", found
    if engine == "onnx":
        why = (f"--predictor {kind} and --device {device} run on torch only" if not usable
               else f"no {path.with_suffix('.onnx').name} exported from this checkpoint "
                    f"(invehicle export --checkpoint {path} --force, or "
                    f"python tools/export_models.py)")
        raise ConfigError(f"--engine onnx: {why}")
    return "torch", path


def load_predictor(path: str | Path, kind: str = "streaming", *, device: str = "cpu",
                   threads: int | None = 1, engine: str = "torch") -> Predictor:
    """Open a checkpoint as a predictor; ``threads`` sets the intra-op threads (one is best
    in a loaded process: the tensors are small, a second thread only adds syncing).
    ``engine``: ``torch`` (the default here), ``onnx`` or ``auto`` (:func:`choose_engine`)."""
    if kind not in PREDICTORS:
        raise ConfigError(f"predictor {kind!r}: expected one of {', '.join(PREDICTORS)}")
    if threads is not None and threads < 1:
        raise ConfigError(f"threads must be at least 1, got {threads}")
    engine, path = choose_engine(path, kind, engine, device)
    if engine == "onnx":
        from .onnx_predictor import OnnxStreamingPredictor

        return OnnxStreamingPredictor(path, threads=threads or 1)
    import torch

    from ..model import streaming

    if threads is not None:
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
