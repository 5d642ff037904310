"""Checkpoints reload to identical outputs; foreign or broken files are one-line ModelErrors."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from invehicle.errors import ModelError
from invehicle.model.checkpoint import load_checkpoint, load_model, save_checkpoint
from invehicle.model.deep_steering import DeepSteering
from invehicle.model.norm import Normaliser
from invehicle.model.pilotnet import PilotNet

from .helpers import tiny_config


def test_reload_gives_identical_outputs(tmp_path: Path) -> None:
    torch.manual_seed(1)
    for model in (DeepSteering(tiny_config(feedback_mode="measured")), PilotNet()):
        model.eval()
        norm = Normaliser((1.0, 2.0, 0.1), (2.0, 3.0, 0.2), (True, False, True))
        path = save_checkpoint(tmp_path / f"{model.kind}.pt", model, norm,
                               provenance={"data": "x"}, metrics={"val_rmse": 0.1})
        again, ckpt = load_model(path)
        assert ckpt.norm == norm and ckpt.provenance["data"] == "x"
        assert ckpt.config == model.config
        if isinstance(model, DeepSteering):
            assert ckpt.feedback_mode == "measured"
            x = torch.rand(2, 3, 15, model.config.height, model.config.width)
        else:
            x = torch.rand(2, 3, 66, 200)
        with torch.no_grad():
            a, b = model(x), again(x)
        a, b = (a[0], b[0]) if isinstance(a, tuple) else (a, b)
        assert torch.equal(a, b)


def _one_line_error(path: Path, match: str) -> None:
    with pytest.raises(ModelError, match=match) as info:
        load_model(path)
    assert "\n" not in str(info.value)


def test_bad_files(tmp_path: Path, tiny_ckpt: Path) -> None:
    _one_line_error(tmp_path / "missing.pt", "not found")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00garbage" * 100)
    _one_line_error(junk, "not a readable PyTorch checkpoint")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(tiny_ckpt.read_bytes()[:2000])
    _one_line_error(truncated, "not a readable PyTorch checkpoint")
    foreign = tmp_path / "foreign.pt"
    torch.save({"model": torch.zeros(3)}, foreign)
    _one_line_error(foreign, "not an invehicle model checkpoint")
    payload = torch.load(tiny_ckpt, weights_only=True)
    payload["config"]["lstm_hidden"] = 12
    torch.save(payload, tmp_path / "mismatch.pt")
    _one_line_error(tmp_path / "mismatch.pt", "weights do not fit")
    payload = torch.load(tiny_ckpt, weights_only=True)
    payload["version"] = 99
    torch.save(payload, tmp_path / "future.pt")
    _one_line_error(tmp_path / "future.pt", "format version 99")
    payload = torch.load(tiny_ckpt, weights_only=True)
    payload["config"]["feedback_mode"] = "telepathic"
    torch.save(payload, tmp_path / "badcfg.pt")
    _one_line_error(tmp_path / "badcfg.pt", "feedback_mode")


def test_pickled_code_is_refused(tmp_path: Path) -> None:
    """weights_only loading: a checkpoint that would run code when unpickled is refused."""
    evil = tmp_path / "evil.pt"
    torch.save({"format": "invehicle-model", "payload": Path("/etc/passwd")}, evil)
    with pytest.raises(ModelError, match="not a readable"):
        load_checkpoint(evil)


def test_cli_prints_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from invehicle.cli import main

    junk = tmp_path / "junk.pt"
    junk.write_text("hello")
    assert main(["eval", "--checkpoint", str(junk), "--data", f"udacity:{tmp_path}"]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0
    assert err.startswith("invehicle eval: error:") and "junk.pt" in err
