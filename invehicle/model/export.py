"""Export a checkpoint's per-frame step as one ONNX file: the whole model for a runtime
without torch (:mod:`invehicle.runtime.onnx_predictor`).

The graph is :class:`~invehicle.model.streaming.FusedStep`, the very function the PyTorch
streaming predictor runs, with every cache and recurrent state as an explicit input and
output, and everything a checkpoint adds to the bare network inside it:

    inputs : image [1, H, W, 3] uint8 (the frame after the model's crop, resize and colour
             conversion: scaled to [-1, 1] in the graph), prev_state [1, 3] float32
             (speed, torque, angle) SI, prev_valid [1, 1] bool,
             cache<l> [1, (kt-1)*C, h, w] per ST-Conv layer, then conv_h, conv_c (with a
             ConvLSTM), lstm_h, lstm_c, y_prev
    outputs: state [1, 3] SI prediction, then every state input's next value (<name>_out)

The label standardisation and the feedback mask are constants of the graph. Feed each output
back as the matching input at the next frame; while fewer than ``receptive_frames`` frames
have been seen, keep only the caches (the predictor's warm-up). PilotNet exports as
``image [1, H, 200, 3] uint8 (YUV; H = 66, or 88 for the paper's baseline) -> angle [1, 1]`` (rad).

The crop/resize/colour step stays outside the graph: it is OpenCV's INTER_AREA resize, which
no ONNX operator reproduces bit for bit, and a model must see in the car exactly the pixels it
was trained on. Its parameters are in the metadata (``metadata_props``), with what a runtime
needs to check the file belongs to a checkpoint: ``checkpoint_sha256`` (the file's SHA-256,
what the runtime compares without torch) and ``weights_sha256`` (the checkpoint's own hash of
its weights).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from ..errors import ModelError
from .checkpoint import load_model, weights_sha256
from .deep_steering import DeepSteering
from .norm import Normaliser
from .streaming import FusedStep, preprocess_of

__all__ = ["export_checkpoint", "example_inputs", "check_onnx", "onnx_metadata", "FORMAT",
           "step_module"]

log = logging.getLogger(__name__)

FORMAT = "invehicle-onnx-step/2"  # metadata "format": what the runtime accepts


class _PilotNetSI(nn.Module):
    """PilotNet on uint8 pixels, output in radians."""

    def __init__(self, model: nn.Module, norm: Normaliser) -> None:
        super().__init__()
        self.model = model
        self.mean, self.std = float(norm.mean[2]), float(norm.std[2])

    def forward(self, image: Tensor) -> Tensor:
        x = (image.permute(0, 3, 1, 2).to(torch.float32) / 127.5) - 1.0
        return self.model(x) * self.std + self.mean


def step_module(model: nn.Module, norm: Normaliser) -> nn.Module:
    """The module that is exported for ``model``."""
    if isinstance(model, DeepSteering):
        return FusedStep(model, norm, pixels=True).eval()
    return _PilotNetSI(model, norm).eval()


def _names(module: nn.Module) -> tuple[list[str], list[str]]:
    if isinstance(module, FusedStep):
        states = module.state_names()
        return ["image", "prev_state", "prev_valid", *states], \
            ["state", *(f"{n}_out" for n in states)]
    return ["image"], ["angle"]


def example_inputs(module: nn.Module, seed: int = 0) -> tuple[Tensor, ...]:
    """Random but plausible inputs (non-zero caches and states) for export and parity checks."""
    g = torch.Generator().manual_seed(seed)
    if isinstance(module, _PilotNetSI):
        cfg = module.model.config
        return (torch.randint(0, 256, (1, cfg.height, cfg.width, 3), generator=g,
                              dtype=torch.uint8),)
    cfg = module.model.config
    image = torch.randint(0, 256, (1, cfg.height, cfg.width, 3), generator=g, dtype=torch.uint8)
    states = []
    for name, zero in zip(module.state_names(), module.initial_states(), strict=True):
        if name.startswith("cache"):
            states.append(torch.rand(zero.shape, generator=g) * 2 - 1)
        else:
            states.append(torch.randn(zero.shape, generator=g) * 0.5)
    prev = torch.tensor([[10.0, 0.5, 0.1]])
    return (image, prev, torch.tensor([[True]]), *states)


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def onnx_metadata(path: str | Path, model: nn.Module, ckpt) -> dict[str, str]:
    """What the runtime needs besides the graph (all strings, ONNX ``metadata_props``)."""
    pre = preprocess_of(model)
    cfg = model.config
    return {
        "format": FORMAT, "kind": getattr(model, "kind", type(model).__name__.lower()),
        "checkpoint_sha256": _sha256(Path(path)), "weights_sha256": weights_sha256(ckpt.state_dict),
        "checkpoint_name": Path(path).name,
        "preprocess": json.dumps({"width": pre.width, "height": pre.height,
                                  "crop_top": pre.crop_top, "crop_bottom": pre.crop_bottom,
                                  "colour": pre.colour}),
        "receptive_frames": str(getattr(cfg, "receptive_frames", 1)),
        "feedback_mode": getattr(cfg, "feedback_mode", "none"),
        "labelled": json.dumps([bool(v) for v in ckpt.norm.labelled]),
    }


def export_checkpoint(path: str | Path, out: str | Path, fmt: str = "onnx") -> Path:
    """Write the step of checkpoint ``path`` to ``out`` as ONNX (opset 17) with metadata."""
    import onnx

    if fmt != "onnx":  # TorchScript (torch.jit) is deprecated in this torch; ONNX only
        raise ModelError(f"export: unknown format {fmt!r} (supported: onnx)")
    model, ckpt = load_model(path)
    module = step_module(model, ckpt.norm)
    args = example_inputs(module)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    inputs, outputs = _names(module)
    with warnings.catch_warnings():
        # The TorchScript-based exporter (and its helpers) warn that they are deprecated in
        # favour of torch.export, which needs the onnxscript package; this graph is static and
        # exports exactly with the former. Only deprecation notices, only during this call.
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(module, args, str(out), input_names=inputs, output_names=outputs,
                          opset_version=17, dynamo=False)
    graph = onnx.load(str(out))
    for key, value in onnx_metadata(path, model, ckpt).items():
        graph.metadata_props.add(key=key, value=value)
    onnx.save(graph, str(out))
    return out


def check_onnx(ckpt: str | Path, onnx_path: str | Path, seeds: int = 3) -> float:
    """Largest |onnxruntime - PyTorch| over ``seeds`` random inputs and every output.

    NaN anywhere (in either output, or in their difference) is ``nan``, never 0: Python's
    ``max()`` skips NaN, so a model whose outputs are all NaN would otherwise "match" exactly.
    Callers compare with ``not worst <= tolerance``, which is true for NaN.
    """
    import onnxruntime as ort

    model, loaded = load_model(ckpt)
    module = step_module(model, loaded.norm)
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
