"""Fixtures for the model tests."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from invehicle.model.checkpoint import save_checkpoint
from invehicle.model.deep_steering import DeepSteering
from invehicle.model.norm import Normaliser

from .helpers import tiny_config


@pytest.fixture()
def tiny_ckpt(tmp_path: Path) -> Path:
    """An untrained tiny Deep Steering checkpoint (autoregressive, angle-only labels)."""
    torch.manual_seed(0)
    model = DeepSteering(tiny_config())
    norm = Normaliser((0.0, 0.0, 0.01), (1.0, 1.0, 0.2), (False, False, True))
    model.feedback_mask.copy_(norm.tensors()[2])
    return save_checkpoint(tmp_path / "tiny.pt", model, norm, provenance={"test": "tiny"})


@pytest.fixture(autouse=True)
def _one_thread():
    """One torch thread: these tests use tiny tensors, where a second thread only adds
    synchronisation (and, on a shared 2-core machine, waiting for the other core)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
