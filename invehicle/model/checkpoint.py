"""Checkpoints: weights + config + normalisation statistics + provenance, in one torch file.

Everything is stored as plain tensors, numbers, strings, lists and dicts, so loading uses
``torch.load(weights_only=True)`` (no arbitrary code runs from a downloaded file). A file that is
not ours, truncated, or whose weights do not fit its own config is one line of ModelError.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .. import __version__
from ..errors import ModelError
from .config import ModelConfig
from .deep_steering import DeepSteering
from .norm import Normaliser
from .pilotnet import PilotNet, PilotNetConfig

__all__ = ["FORMAT", "VERSION", "Checkpoint", "save_checkpoint", "load_checkpoint",
           "build_model", "load_model", "provenance"]

FORMAT = "invehicle-model"
VERSION = 1
_KINDS: dict[str, tuple[Any, Any]] = {
    "deep_steering": (ModelConfig, DeepSteering),
    "pilotnet": (PilotNetConfig, PilotNet),
}


@dataclass
class Checkpoint:
    kind: str
    config: ModelConfig | PilotNetConfig
    norm: Normaliser
    state_dict: dict[str, torch.Tensor]
    provenance: dict[str, Any] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    train_state: dict[str, Any] | None = None
    path: Path | None = None

    @property
    def feedback_mode(self) -> str:
        return getattr(self.config, "feedback_mode", "none")


def provenance(**extra: Any) -> dict[str, Any]:
    """Who made a checkpoint, when and where (strings only)."""
    return {"created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "invehicle": __version__, "torch": str(torch.__version__),
            "machine": f"{platform.machine()} {os.cpu_count()} cores, {platform.system()}",
            **{k: str(v) for k, v in extra.items()}}


def save_checkpoint(path: str | Path, model: nn.Module, norm: Normaliser, *,
                    provenance: dict[str, Any] | None = None, metrics: dict[str, Any] | None = None,
                    train_state: dict[str, Any] | None = None) -> Path:
    """Write atomically (temp file + rename) so an interrupted save never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT, "version": VERSION, "kind": model.kind,
        "config": model.config.to_dict(), "norm": norm.to_dict(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        "provenance": dict(provenance or {}), "metrics": dict(metrics or {}),
    }
    if train_state is not None:
        payload["train_state"] = train_state
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path) -> Checkpoint:
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: checkpoint not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for foreign or truncated files
        first = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else ""
        raise ModelError(f"{path}: not a readable PyTorch checkpoint "
                         f"({type(exc).__name__}: {first})") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ModelError(f"{path}: not an invehicle model checkpoint")
    if payload.get("version") != VERSION:
        raise ModelError(f"{path}: checkpoint format version {payload.get('version')!r}, "
                         f"this build reads {VERSION}")
    kind = payload.get("kind")
    if kind not in _KINDS:
        raise ModelError(f"{path}: unknown model kind {kind!r}")
    try:
        config = _KINDS[kind][0].from_dict(payload.get("config"))
        norm = Normaliser.from_dict(payload.get("norm") or {})
    except ModelError as exc:
        raise ModelError(f"{path}: {exc}") from exc
    state = payload.get("state_dict")
    if not isinstance(state, dict):
        raise ModelError(f"{path}: checkpoint has no state_dict")
    return Checkpoint(kind, config, norm, state, dict(payload.get("provenance") or {}),
                      dict(payload.get("metrics") or {}), payload.get("train_state"), path)


def build_model(ckpt: Checkpoint) -> nn.Module:
    """The network of ``ckpt`` with its weights, in eval mode."""
    model = _KINDS[ckpt.kind][1](ckpt.config)
    result = model.load_state_dict(ckpt.state_dict, strict=False)
    if result.missing_keys or result.unexpected_keys:
        raise ModelError(f"{ckpt.path}: weights do not fit the stored config (missing "
                         f"{result.missing_keys[:3]}, unexpected {result.unexpected_keys[:3]})")
    return model.eval()


def load_model(path: str | Path) -> tuple[nn.Module, Checkpoint]:
    """Load ``path`` and build its network; shape mismatches are ModelError too."""
    ckpt = load_checkpoint(path)
    try:
        return build_model(ckpt), ckpt
    except RuntimeError as exc:  # size mismatch between tensors and the config
        first = str(exc).strip().splitlines()
        raise ModelError(f"{ckpt.path}: weights do not fit the stored config "
                         f"({first[1].strip() if len(first) > 1 else first[0]})") from exc
