"""Export the per-frame step as ONNX, to run under onnxruntime without torch.

The exported graph is :class:`~invehicle.model.streaming.StreamStep`, the function the PyTorch
streaming predictor itself runs, with every cache and recurrent state as an explicit input and
output, so a runtime without torch can stream frames exactly like ``StreamingPredictor``:

    inputs : frame [1, 3, H, W] float32 (preprocessed, RGB in [-1, 1]),
             prev_state [1, 3] (speed, torque, angle) SI, prev_valid [1, 1] bool,
             cache<l> per ST-Conv layer, then lstm_h, lstm_c, y_prev (and conv_h, conv_c)
    outputs: state [1, 3] SI prediction, then every cache/state input's next value (*_out)

Feed each output back as the matching input at the next frame; while fewer than
``receptive_frames`` frames have been seen, keep only the caches (the predictor's warm-up).
PilotNet exports as a plain ``frame [1, 3, 66, 200] -> angle [1, 1]`` (rad) graph.
"""

from __future__ import annotations

import logging
import math
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from ..errors import ModelError
from .checkpoint import load_model
from .deep_steering import DeepSteering, State
from .norm import Normaliser
from .streaming import StreamStep

__all__ = ["OnnxStep", "export_checkpoint", "example_inputs", "check_onnx"]

log = logging.getLogger(__name__)


class OnnxStep(nn.Module):
    """:class:`StreamStep` with flat tensor arguments, the form exporters need."""

    def __init__(self, model: DeepSteering, norm: Normaliser) -> None:
        super().__init__()
        self.step = StreamStep(model, norm)
        self.n_layers = len(model.stconv)
        self.convlstm = model.convlstm is not None

    def names(self) -> tuple[list[str], list[str]]:
        states = [f"cache{i}" for i in range(self.n_layers)]
        states += (["conv_h", "conv_c"] if self.convlstm else []) + ["lstm_h", "lstm_c", "y_prev"]
        return ["frame", "prev_state", "prev_valid", *states], \
            ["state", *(f"{n}_out" for n in states)]

    def forward(self, frame: Tensor, prev_si: Tensor, prev_valid: Tensor, *flat: Tensor
                ) -> tuple[Tensor, ...]:
        caches = list(flat[:self.n_layers])
        rest = list(flat[self.n_layers:])
        if self.convlstm:
            conv_h, conv_c = rest[0], rest[1]
            rest = rest[2:]
        else:
            conv_h = conv_c = frame.new_zeros(1, 0)
        state = State(conv_h, conv_c, rest[0], rest[1], rest[2])
        y_si, caches, state = self.step(frame, prev_si, prev_valid, caches, state)
        out = [y_si, *caches] + ([state.conv_h, state.conv_c] if self.convlstm else [])
        return tuple(out + [state.lstm_h, state.lstm_c, state.y])


class _PilotNetSI(nn.Module):
    def __init__(self, model: nn.Module, norm: Normaliser) -> None:
        super().__init__()
        self.model = model
        self.mean, self.std = float(norm.mean[2]), float(norm.std[2])

    def forward(self, frame: Tensor) -> Tensor:
        return self.model(frame) * self.std + self.mean


def example_inputs(module: nn.Module, seed: int = 0) -> tuple[Tensor, ...]:
    """Random but plausible inputs (non-zero caches and states) for export and parity checks."""
    g = torch.Generator().manual_seed(seed)
    if isinstance(module, _PilotNetSI):
        return (torch.rand(1, 3, 66, 200, generator=g) * 2 - 1,)
    m = module.step.model
    cfg = m.config
    frame = torch.rand(1, 3, cfg.height, cfg.width, generator=g) * 2 - 1
    caches = [torch.rand(c.shape, generator=g) for c in module.step.initial_caches(frame)]
    s = m.initial_state(1, frame)
    states = ([torch.randn(s.conv_h.shape, generator=g) * 0.5,
               torch.randn(s.conv_c.shape, generator=g) * 0.5] if module.convlstm else []) + \
        [torch.randn(s.lstm_h.shape, generator=g) * 0.5,
         torch.randn(s.lstm_c.shape, generator=g) * 0.5, torch.randn(1, 3, generator=g)]
    prev = torch.tensor([[10.0, 0.5, 0.1]])
    return (frame, prev, torch.tensor([[True]]), *caches, *states)


def _module_for(path: str | Path) -> nn.Module:
    model, ckpt = load_model(path)
    if isinstance(model, DeepSteering):
        return OnnxStep(model, ckpt.norm).eval()
    return _PilotNetSI(model, ckpt.norm).eval()


def export_checkpoint(path: str | Path, out: str | Path, fmt: str = "onnx") -> Path:
    """Write the step of checkpoint ``path`` to ``out`` as ONNX (opset 17)."""
    module = _module_for(path)
    args = example_inputs(module)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if fmt != "onnx":  # TorchScript (torch.jit) is deprecated in this torch; ONNX only
        raise ModelError(f"export: unknown format {fmt!r} (supported: onnx)")
    if isinstance(module, OnnxStep):
        inputs, outputs = module.names()
    else:
        inputs, outputs = ["frame"], ["angle"]
    with warnings.catch_warnings():
        # The TorchScript-based exporter (and its helpers) warn that they are deprecated in
        # favour of torch.export, which needs the onnxscript package; this graph is static and
        # exports exactly with the former. Only deprecation notices, only during this call.
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(module, args, str(out), input_names=inputs, output_names=outputs,
                          opset_version=17, dynamo=False)
    return out


def check_onnx(ckpt: str | Path, onnx_path: str | Path, seeds: int = 3) -> float:
    """Largest |onnxruntime - PyTorch| over ``seeds`` random inputs and every output.

    NaN anywhere (in either output, or in their difference) is ``nan``, never 0: Python's
    ``max()`` skips NaN, so a model whose outputs are all NaN would otherwise "match" exactly.
    Callers compare with ``not worst <= tolerance``, which is true for NaN.
    """
    import onnxruntime as ort

    module = _module_for(ckpt)
    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]
    worst = 0.0
    for seed in range(seeds):
        args = example_inputs(module, seed)
        with torch.no_grad():
            ref = module(*args)
        ref = ref if isinstance(ref, tuple) else (ref,)
        got = session.run(None, {n: a.numpy() for n, a in zip(names, args, strict=True)})
        for r, g in zip(ref, got, strict=True):
            if not r.numel():
                continue
            diff = float(np.max(np.abs(r.numpy().astype(np.float64) - g)))
            if not (np.isfinite(r.numpy()).all() and np.isfinite(g).all()) or math.isnan(diff):
                return math.nan
            worst = max(worst, diff)
    return worst
