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


# -- integrity: the weights hash, finite weights and statistics ---------------------------------
def test_the_weights_hash_is_checked_on_every_load(tmp_path: Path, tiny_ckpt: Path) -> None:
    from invehicle.model.checkpoint import weights_sha256

    payload = torch.load(tiny_ckpt, weights_only=True)
    assert payload["weights_sha256"] == weights_sha256(payload["state_dict"])
    reordered = dict(reversed(list(payload["state_dict"].items())))
    assert weights_sha256(reordered) == payload["weights_sha256"]  # key order does not matter
    # one weight changed by one ulp, the hash left as it was: refused
    weight = next(v for k, v in payload["state_dict"].items() if k.endswith(".weight"))
    weight.view(-1)[0] = torch.nextafter(weight.view(-1)[0], torch.tensor(1e9))
    torch.save(payload, tmp_path / "edited.pt")
    _one_line_error(tmp_path / "edited.pt", "weights are damaged")
    del payload["weights_sha256"]
    torch.save(payload, tmp_path / "unstamped.pt")
    _one_line_error(tmp_path / "unstamped.pt", "has no weights_sha256.*stamp")


def test_flipped_bytes_in_the_file_are_refused(tmp_path: Path, tiny_ckpt: Path) -> None:
    """torch's zip container checks no CRC: the hash is what notices."""
    import zipfile

    data = bytearray(tiny_ckpt.read_bytes())
    with zipfile.ZipFile(tiny_ckpt) as zf:
        info = max((i for i in zf.infolist() if "/data/" in i.filename),
                   key=lambda i: i.file_size)
    extra = int.from_bytes(data[info.header_offset + 28:info.header_offset + 30], "little")
    start = info.header_offset + 30 + len(info.filename.encode()) + extra
    for k in range(start + 8, start + 8 + 256):
        data[k] ^= 0xFF
    (tmp_path / "flipped.pt").write_bytes(bytes(data))
    _one_line_error(tmp_path / "flipped.pt", "weights are damaged")


def test_non_finite_weights_and_statistics_are_refused(tmp_path: Path, tiny_ckpt: Path) -> None:
    from invehicle.model.checkpoint import weights_sha256

    for name, edit, match in (
            ("nan_weight", lambda p: next(v for k, v in p["state_dict"].items()
                                          if k.endswith(".weight")).fill_(float("nan")),
             "holds NaN or inf"),
            ("nan_mean", lambda p: p["norm"]["mean"].__setitem__(2, float("nan")), "not finite"),
            ("inf_std", lambda p: p["norm"]["std"].__setitem__(2, float("inf")), "not finite"),
    ):
        payload = torch.load(tiny_ckpt, weights_only=True)
        edit(payload)
        payload["weights_sha256"] = weights_sha256(payload["state_dict"])  # a "valid" hash
        torch.save(payload, tmp_path / f"{name}.pt")
        _one_line_error(tmp_path / f"{name}.pt", match)


def test_a_model_with_nan_weights_is_never_saved(tmp_path: Path) -> None:
    model = PilotNet()
    with torch.no_grad():
        next(model.parameters()).fill_(float("nan"))
    with pytest.raises(ModelError, match="not written"):
        save_checkpoint(tmp_path / "nan.pt", model, Normaliser())
    assert not list(tmp_path.iterdir())


def test_stamping_adds_the_hash_and_changes_nothing_else(tmp_path: Path, tiny_ckpt: Path) -> None:
    from invehicle.model.checkpoint import stamp_checkpoint

    payload = torch.load(tiny_ckpt, weights_only=True)
    digest = payload.pop("weights_sha256")
    torch.save(payload, tmp_path / "old.pt")
    assert stamp_checkpoint(tmp_path / "old.pt") == digest
    again = torch.load(tmp_path / "old.pt", weights_only=True)
    assert again.pop("weights_sha256") == digest
    assert again.keys() == payload.keys() and again["config"] == payload["config"]
    assert all(torch.equal(again["state_dict"][k], v) for k, v in payload["state_dict"].items())
    load_model(tmp_path / "old.pt")
    payload["weights_sha256"] = "0" * 64
    torch.save(payload, tmp_path / "bad.pt")
    with pytest.raises(ModelError, match="not stamped"):
        stamp_checkpoint(tmp_path / "bad.pt")


def test_the_released_models_carry_their_weights_hash() -> None:
    from invehicle.paths import models_dir

    released = sorted(models_dir().glob("*.pt"))
    assert released
    for path in released:
        ckpt = load_checkpoint(path)  # verifies the hash
        card = path.with_suffix(".md").read_text()
        assert torch.load(path, weights_only=True)["weights_sha256"] in card, path
        assert ckpt.state_dict
