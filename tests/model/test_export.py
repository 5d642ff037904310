"""ONNX export of the streaming step: onnxruntime equals PyTorch within 1e-4."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from invehicle.cli import main
from invehicle.model.checkpoint import save_checkpoint
from invehicle.model.deep_steering import DeepSteering
from invehicle.model.export import check_onnx, export_checkpoint
from invehicle.model.norm import Normaliser
from invehicle.model.pilotnet import PilotNet
from invehicle.model.streaming import FusedStep, StreamingPredictor, preprocess_of

from .helpers import tiny_config

NORM = Normaliser((8.0, 0.5, 0.02), (3.0, 2.0, 0.3), (True, True, True))


@pytest.mark.parametrize("ablation", [None, "no_convlstm", "pooled"])
def test_onnx_step_parity(tmp_path: Path, ablation: str | None) -> None:
    torch.manual_seed(0)
    cfg = tiny_config(aggregate_pool=(2, 2)) if ablation == "pooled" else \
        tiny_config(ablation=ablation)
    ckpt = save_checkpoint(tmp_path / "m.pt", DeepSteering(cfg), NORM)
    onnx_path = export_checkpoint(ckpt, tmp_path / "m.onnx")
    assert check_onnx(ckpt, onnx_path, seeds=3) < 1e-4


def test_onnx_streams_a_drive_like_the_predictor(tmp_path: Path) -> None:
    """Feeding outputs back as inputs frame by frame reproduces StreamingPredictor."""
    torch.manual_seed(1)
    model = DeepSteering(tiny_config()).eval()
    ckpt = save_checkpoint(tmp_path / "m.pt", model, NORM)
    session = ort.InferenceSession(str(export_checkpoint(ckpt, tmp_path / "m.onnx")),
                                   providers=["CPUExecutionProvider"])
    predictor = StreamingPredictor(model, NORM)
    fused = FusedStep(model, NORM, pixels=True)
    feeds = {n: t.numpy() for n, t in zip(fused.state_names(), fused.initial_states(),
                                         strict=True)}
    rng = np.random.default_rng(0)
    prev, valid = np.zeros((1, 3), np.float32), np.zeros((1, 1), bool)
    out_names = [o.name for o in session.get_outputs()]
    for k in range(20):
        image = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
        state = (9.0 + k * 0.1, 0.2, 0.01 * k)
        want = predictor.step(image, state)
        pixels = preprocess_of(model).apply(image)[None]
        got = dict(zip(out_names, session.run(None, {"image": pixels, "prev_state": prev,
                                                     "prev_valid": valid, **feeds}),
                       strict=True))
        ready = k + 1 >= model.config.receptive_frames
        for name in feeds:
            if ready or name.startswith("cache"):   # warm-up: keep only the caches
                feeds[name] = got[f"{name}_out"]
        prev, valid = np.array([state], np.float32), np.ones((1, 1), bool)
        if ready:
            np.testing.assert_allclose(got["state"][0, 2], want.angle_rad, atol=1e-5)
            np.testing.assert_allclose(got["state"][0, 0], want.speed_mps, atol=1e-5)


def test_pilotnet_and_cli(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "p.pt", PilotNet(), NORM)
    assert main(["export", "--checkpoint", str(ckpt)]) == 0
    assert (tmp_path / "p.onnx").is_file()
    assert "max |diff|" in capsys.readouterr().err
    assert check_onnx(ckpt, tmp_path / "p.onnx") < 1e-4


def test_a_model_whose_outputs_are_nan_fails_parity_and_writes_no_file(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """Finite weights (so it loads) so large that every output overflows to NaN: Python's max()
    skips NaN, so this used to report a perfect match and keep the file."""
    import math

    model = PilotNet()
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.where(torch.rand_like(p) < 0.5, -3e38, 3e38))
    ckpt = save_checkpoint(tmp_path / "overflow.pt", model, NORM)
    onnx_path = export_checkpoint(ckpt, tmp_path / "probe.onnx")
    assert math.isnan(check_onnx(ckpt, onnx_path))
    assert main(["export", "--checkpoint", str(ckpt), "-o", str(tmp_path / "m.onnx")]) == 2
    assert "not written" in capsys.readouterr().err
    assert not (tmp_path / "m.onnx").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp-")]


def test_export_refuses_to_replace_an_onnx_file_or_its_checkpoint(
        tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    ckpt = save_checkpoint(tmp_path / "p.pt", PilotNet(), NORM)
    (tmp_path / "p.onnx").write_text("an earlier export")
    assert main(["export", "--checkpoint", str(ckpt)]) == 2
    assert "p.onnx: exists; pass --force" in capsys.readouterr().err
    assert main(["export", "--checkpoint", str(ckpt), "-o", str(ckpt), "--force"]) == 2
    assert "is also an input" in capsys.readouterr().err
    assert (tmp_path / "p.onnx").read_text() == "an earlier export"
    assert main(["export", "--checkpoint", str(ckpt), "--force"]) == 0
    assert check_onnx(ckpt, tmp_path / "p.onnx") < 1e-4
