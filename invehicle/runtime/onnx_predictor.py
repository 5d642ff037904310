"""The model stage on ONNX Runtime: a streaming predictor that imports no torch.

Why: torch is most of the runtime process (about 350 MB of its RSS, and minutes of start-up
under the vcan VM's emulation), while the network is a small static graph. ``invehicle
export`` writes that graph with everything the checkpoint adds to it (label statistics,
feedback mask, pixel scaling; :mod:`invehicle.model.export`), so this module needs only
onnxruntime, numpy and OpenCV. It is the same computation as
:class:`~invehicle.model.streaming.StreamingPredictor` (parity within 1e-5 over a whole drive,
tests/model/test_onnx_engine.py) and satisfies :class:`~invehicle.runtime.predictor
.Predictor`.

A ``.onnx`` file belongs to a checkpoint when its metadata's ``checkpoint_sha256`` is the
checkpoint file's SHA-256 (:func:`onnx_for`): a retrained ``.pt`` makes the old export stale,
and the runtime then falls back to torch rather than drive the old weights.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import ModelError

__all__ = ["OnnxPrediction", "OnnxStreamingPredictor", "onnx_for", "read_metadata",
           "FORMAT"]

FORMAT = "invehicle-onnx-step/2"  # == invehicle.model.export.FORMAT (no torch import here)
_COLOURS = {"rgb": cv2.COLOR_BGR2RGB, "yuv": cv2.COLOR_BGR2YUV}


@dataclass(frozen=True)
class OnnxPrediction:
    """One frame's outputs in SI units (NaN while not ready or where never labelled)."""

    angle_rad: float
    speed_mps: float
    torque: float
    ready: bool


def read_metadata(path: str | Path) -> dict[str, str]:
    """The export's ``metadata_props`` (ModelError if the file is not a readable model).

    Read through a session that optimises nothing, on one thread and without the memory arena:
    it only answers which checkpoint the file came from, and its allocations stay in the
    runtime's resident memory after it is gone (about 2 MB with the defaults)."""
    import onnxruntime as ort

    try:
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = opts.inter_op_num_threads = 1
        opts.enable_cpu_mem_arena = False
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
        meta = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"]) \
            .get_modelmeta().custom_metadata_map
    except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own exception types
        raise ModelError(f"{path}: not a readable ONNX model ({exc})") from exc
    return dict(meta)


def onnx_for(checkpoint: str | Path, file_sha256: str | None = None) -> Path | None:
    """The ``.onnx`` beside ``checkpoint`` if it was exported from exactly this file."""
    from .predictor import file_sha256 as sha

    onnx_path = Path(checkpoint).with_suffix(".onnx")
    if not onnx_path.is_file():
        return None
    try:
        meta = read_metadata(onnx_path)
    except ModelError:
        return None
    digest = file_sha256 or sha(checkpoint)
    if meta.get("format") != FORMAT or meta.get("checkpoint_sha256") != digest:
        return None
    return onnx_path


class OnnxStreamingPredictor:
    """Per-frame inference of an exported step (Deep Steering or PilotNet) on one thread."""

    def __init__(self, path: str | Path, threads: int = 1) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        try:
            self.session = ort.InferenceSession(str(path), opts,
                                                providers=["CPUExecutionProvider"])
        except Exception as exc:  # noqa: BLE001
            raise ModelError(f"{path}: not a readable ONNX model ({exc})") from exc
        meta = dict(self.session.get_modelmeta().custom_metadata_map)
        if meta.get("format") != FORMAT:
            raise ModelError(f"{path}: not an invehicle step export (format "
                             f"{meta.get('format')!r}; re-export with invehicle export)")
        self.metadata = meta
        pre = json.loads(meta["preprocess"])
        self.width, self.height = int(pre["width"]), int(pre["height"])
        self.input_size = (self.width, self.height)
        self._crop = (float(pre["crop_top"]), float(pre["crop_bottom"]))
        self._colour = _COLOURS[pre["colour"]]
        self.kind = meta["kind"]
        self.receptive_frames = int(meta["receptive_frames"])
        self.feedback_mode = meta["feedback_mode"]
        self._labelled = np.asarray(json.loads(meta["labelled"]), dtype=bool)
        inputs = self.session.get_inputs()
        self._state_names = [i.name for i in inputs[3:]]
        self._state_shapes = [tuple(i.shape) for i in inputs[3:]]
        self._n_caches = sum(n.startswith("cache") for n in self._state_names)
        self._outputs = [o.name for o in self.session.get_outputs()]
        self.reset()

    def reset(self) -> None:
        """Forget all context (after a gap in frames or a change of drive)."""
        self.frames_seen = 0
        self._states = [np.zeros(shape, np.float32) for shape in self._state_shapes]
        self._prev = np.zeros((1, 3), np.float32)
        self._valid = np.zeros((1, 1), bool)

    def preprocess(self, image_bgr: np.ndarray) -> np.ndarray:
        """Crop, resize and convert as :class:`~invehicle.model.preprocess.Preprocess`."""
        if (not isinstance(image_bgr, np.ndarray) or image_bgr.dtype != np.uint8
                or image_bgr.ndim != 3 or image_bgr.shape[2] != 3):
            raise ModelError(f"image: expected an HxWx3 uint8 BGR array, got "
                             f"{getattr(image_bgr, 'dtype', type(image_bgr).__name__)} "
                             f"{getattr(image_bgr, 'shape', None)}")
        rows = image_bgr.shape[0]
        top = int(round(rows * self._crop[0]))
        bottom = rows - int(round(rows * self._crop[1]))
        region = image_bgr[top:bottom]
        if region.shape[:2] != (self.height, self.width):
            region = cv2.resize(region, (self.width, self.height), interpolation=cv2.INTER_AREA)
        return cv2.cvtColor(np.ascontiguousarray(region), self._colour)

    def step(self, image_bgr: np.ndarray, prev_state: tuple[float, float, float] | None = None
             ) -> OnnxPrediction:
        image = self.preprocess(image_bgr)[None]
        self.frames_seen += 1
        if self.kind != "deep_steering":  # PilotNet: one frame, no state
            angle = float(self.session.run(None, {"image": image})[0][0, 0])
            return OnnxPrediction(angle, math.nan, math.nan, True)
        feeds = {"image": image, "prev_state": self._prev, "prev_valid": self._valid}
        feeds.update(zip(self._state_names, self._states, strict=True))
        out = self.session.run(None, feeds)
        if self.frames_seen < self.receptive_frames:  # warm-up: keep only the conv caches
            self._states[:self._n_caches] = out[1:1 + self._n_caches]
            self._remember(prev_state)
            return OnnxPrediction(math.nan, math.nan, math.nan, False)
        self._states = out[1:]
        self._remember(prev_state)
        vals = out[0][0].astype(np.float64)
        vals[~self._labelled] = np.nan
        return OnnxPrediction(float(vals[2]), float(vals[0]), float(vals[1]), True)

    def _remember(self, prev_state) -> None:
        ok = prev_state is not None and len(prev_state) == 3 and \
            all(math.isfinite(float(v)) for v in prev_state)
        if ok:
            self._prev = np.array([[float(v) for v in prev_state]], np.float32)
        self._valid = np.array([[ok]], bool)
