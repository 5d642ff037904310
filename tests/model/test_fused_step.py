"""The fused streaming step: the frozen TorchScript graph equals eager execution, and a
predictor whose model was trained further picks the new weights up at its next reset."""

from __future__ import annotations

import numpy as np
import torch

from invehicle.model.deep_steering import DeepSteering
from invehicle.model.norm import Normaliser
from invehicle.model.streaming import StreamingPredictor

from .helpers import tiny_config

NORM = Normaliser((8.0, 0.5, 0.02), (3.0, 2.0, 0.3), (True, True, True))


def _angles(predictor, n: int = 30, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        p = predictor.step(rng.integers(0, 256, (48, 72, 3), dtype=np.uint8),
                           (8.0 + 0.1 * k, 0.2, 0.01 * k) if k % 3 else None)
        out.append(p.angle_rad if p.ready else np.nan)
    return np.array(out)


def test_jit_equals_eager() -> None:
    torch.manual_seed(0)
    model = DeepSteering(tiny_config(delta_output=True)).eval()
    jit, eager = StreamingPredictor(model, NORM), StreamingPredictor(model, NORM, jit=False)
    a, b = _angles(jit), _angles(eager)
    assert np.isnan(a).sum() == model.config.receptive_frames - 1
    np.testing.assert_allclose(a, b, atol=1e-6, equal_nan=True)


def test_new_weights_are_used_after_a_reset() -> None:
    torch.manual_seed(1)
    model = DeepSteering(tiny_config()).eval()
    predictor = StreamingPredictor(model, NORM)
    before = _angles(predictor)
    with torch.no_grad():  # as an optimiser step would, in place
        for p in model.parameters():
            p.add_(0.01)
    predictor.reset()
    after = _angles(predictor)
    fresh = _angles(StreamingPredictor(model, NORM))
    np.testing.assert_allclose(after, fresh, atol=1e-7, equal_nan=True)
    assert not np.allclose(before, after, equal_nan=True)
