"""Checkpoints: weights + config + normalisation statistics + provenance, in one torch file.

Everything is stored as plain tensors, numbers, strings, lists and dicts, so loading uses
``torch.load(weights_only=True)`` (no arbitrary code runs from a downloaded file). A file that is
not ours, truncated, or whose weights do not fit its own config is one line of ModelError.

``weights_only`` keeps code out, but not damage: torch's zip container has no checksum that
it verifies, so a checkpoint with flipped bytes in its tensors loads and drives. Each
checkpoint therefore carries ``weights_sha256``, the SHA-256 of its weights (see
:func:`weights_sha256` for the exact bytes), checked on every load; a model whose weights or
normalisation statistics are not finite is refused as well. Files written before the hash
existed are stamped, after checking them, with ``python tools/stamp_checkpoints.py FILE...``.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import math
import os
import pickle
import platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .. import __version__
from ..errors import ModelError
from ..outputs import atomic_path
from .config import ModelConfig
from .deep_steering import DeepSteering
from .norm import Normaliser
from .pilotnet import PilotNet, PilotNetConfig

__all__ = ["FORMAT", "VERSION", "Checkpoint", "save_checkpoint", "load_checkpoint",
           "build_model", "load_model", "provenance", "weights_sha256", "stamp_checkpoint"]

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


def weights_sha256(state_dict: dict[str, torch.Tensor]) -> str:
    """SHA-256 of a state dict: for each entry in sorted key order, the key (UTF-8), a NUL,
    the dtype and shape as text (``float32[16, 3, 3]``), a NUL, then the tensor's bytes in
    C order (native byte order: little-endian on every machine torch supports)."""
    digest = hashlib.sha256()
    for key in sorted(state_dict):
        tensor = state_dict[key]
        if not isinstance(tensor, torch.Tensor):
            raise ModelError(f"state_dict entry {key!r} is not a tensor")
        t = tensor.detach().cpu().contiguous()
        dtype = str(t.dtype).removeprefix("torch.")
        digest.update(f"{key}\0{dtype}{list(t.shape)}\0".encode())
        digest.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def _non_finite(state_dict: dict[str, torch.Tensor]) -> str | None:
    """The first weight tensor holding NaN or inf, if any."""
    for key, t in state_dict.items():
        if isinstance(t, torch.Tensor) and t.is_floating_point() and \
                not bool(torch.isfinite(t).all()):
            return key
    return None


def save_checkpoint(path: str | Path, model: nn.Module, norm: Normaliser, *,
                    provenance: dict[str, Any] | None = None, metrics: dict[str, Any] | None = None,
                    train_state: dict[str, Any] | None = None) -> Path:
    """Write atomically (temp file + rename) so an interrupted save never leaves half a file.

    Replaces ``path`` if it exists: the caller (the trainer) decides up front whether it may.
    A model with non-finite weights or statistics is refused, never written.
    """
    path = Path(path)
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    bad = _non_finite(state)
    if bad is not None:
        raise ModelError(f"{path}: not written: weight {bad} holds NaN or inf")
    _check_norm(path, norm)
    payload = {
        "format": FORMAT, "version": VERSION, "kind": model.kind,
        "config": model.config.to_dict(), "norm": norm.to_dict(),
        "state_dict": state, "weights_sha256": weights_sha256(state),
        "provenance": dict(provenance or {}), "metrics": dict(metrics or {}),
    }
    if train_state is not None:
        payload["train_state"] = train_state
    with atomic_path(path, force=True) as tmp:
        torch.save(payload, tmp)
    return path


def _check_norm(path: Path, norm: Normaliser) -> None:
    values = (*norm.mean, *norm.std)
    if not all(math.isfinite(v) for v in values):
        raise ModelError(f"{path}: normalisation statistics are not finite (mean "
                         f"{list(norm.mean)}, std {list(norm.std)})")


def _read_payload(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ModelError(f"{path}: checkpoint not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:  # weights_only refused it, or not a pickle at all
        raise ModelError(f"{path}: not a readable PyTorch checkpoint (not a torch file, or it "
                         "holds objects other than tensors and plain data, which are not "
                         "loaded)") from exc
    except Exception as exc:  # torch raises many types for foreign or truncated files
        first = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else ""
        raise ModelError(f"{path}: not a readable PyTorch checkpoint "
                         f"({type(exc).__name__}: {first})") from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ModelError(f"{path}: not an invehicle model checkpoint")
    return payload


def _checked_state(path: Path, payload: dict[str, Any]) -> dict[str, torch.Tensor]:
    """The state dict, after its hash and its values have been checked."""
    state = payload.get("state_dict")
    if not isinstance(state, dict) or not state:
        raise ModelError(f"{path}: checkpoint has no state_dict")
    stored = payload.get("weights_sha256")
    if stored is None:
        raise ModelError(f"{path}: has no weights_sha256 (written before checkpoints carried "
                         "one); if you trust the file, stamp it: python "
                         f"tools/stamp_checkpoints.py {path}")
    actual = weights_sha256(state)
    if stored != actual:
        raise ModelError(f"{path}: weights are damaged: their SHA-256 is {actual[:12]}..., "
                         f"the checkpoint says {str(stored)[:12]}...")
    bad = _non_finite(state)
    if bad is not None:
        raise ModelError(f"{path}: weight {bad} holds NaN or inf")
    return state


def load_checkpoint(path: str | Path) -> Checkpoint:
    path = Path(path)
    payload = _read_payload(path)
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
    _check_norm(path, norm)
    state = _checked_state(path, payload)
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


def stamp_checkpoint(path: str | Path) -> str:
    """Add ``weights_sha256`` to a checkpoint written before checkpoints carried it.

    Everything else in the file stays as it was (the payload is loaded and saved again, so
    the container's bytes change, its content does not). A file that already has a hash must
    match it; a file with non-finite weights is not stamped. Returns the hash.
    """
    path = Path(path)
    payload = _read_payload(path)
    state = payload.get("state_dict")
    if not isinstance(state, dict) or not state:
        raise ModelError(f"{path}: checkpoint has no state_dict")
    bad = _non_finite(state)
    if bad is not None:
        raise ModelError(f"{path}: not stamped: weight {bad} holds NaN or inf")
    digest = weights_sha256(state)
    stored = payload.get("weights_sha256")
    if stored is not None:
        if stored != digest:
            raise ModelError(f"{path}: not stamped: it has a weights_sha256 that does not "
                             "match its weights (damaged)")
        return digest
    payload["weights_sha256"] = digest
    with atomic_path(path, force=True) as tmp:
        torch.save(payload, tmp)
    return digest

