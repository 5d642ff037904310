"""One training run from a declarative request: data, split, reductions, model, recipe.

Shared by ``invehicle train`` and the results command, so the table in docs/results.md is made
by exactly the code path a user runs.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..data.clips import (
    Sequence,
    load_data,
    salient_only,
    split_sequences,
    split_timeline,
    temporal_subsample,
)
from ..errors import ConfigError, DataError, ModelError
from ..model.checkpoint import build_model as build_checkpoint_model
from ..model.checkpoint import load_checkpoint, provenance
from ..model.config import preset
from ..model.deep_steering import DeepSteering
from ..model.norm import Normaliser
from ..model.pilotnet import PilotNet, PilotNetConfig
from ..model.preprocess import Preprocess
from ..model.streaming import preprocess_of
from .ddp import DDPContext
from .loop import TrainConfig, Trainer

__all__ = ["TrainRequest", "build_model", "load_split", "load_test_part", "split_description",
           "train", "cached_data", "RUN_FILES",
           "prepare_out"]

# What a training run writes into its folder (the trainer appends to the CSVs)
RUN_FILES = ("best.pt", "last.pt", "log.csv", "steps.csv", "loss.png")

log = logging.getLogger(__name__)


@dataclass
class TrainRequest:
    data: list[str]
    out: Path
    model: str = "deep_steering"              # deep_steering | pilotnet
    preset: str = "cpu"
    ablation: str | None = None
    feedback: str = "autoregressive"
    overrides: dict[str, Any] = field(default_factory=dict)   # ModelConfig fields
    val_fraction: float = 0.05
    val_chunks: int = 1
    # > 0: a three-part protocol on the data's timeline, train | validation | test, each one
    # block of time (clips.split_timeline); the test part is never loaded for training or for
    # choosing epochs, only by load_test_part. val_chunks must then be 1.
    test_fraction: float = 0.0
    val_data: list[str] = field(default_factory=list)
    temporal_subsample: int = 1
    salient_deg: float | None = None
    salient_neighbours: int = 10
    recipe: TrainConfig = field(default_factory=TrainConfig)
    resume: Path | None = None
    init: Path | None = None  # start from this checkpoint's network, weights and statistics


def build_model(req: TrainRequest) -> torch.nn.Module:
    if req.resume is not None:  # the run's model is whatever the checkpoint holds
        ckpt = load_checkpoint(req.resume)
        if ckpt.train_state is None:  # before any data is read
            raise ModelError(f"{req.resume}: no training state to resume from (a released "
                             "model?)")
        return build_checkpoint_model(ckpt).train()  # its weights fit its config
    if req.init is not None:  # fine-tuning (DAgger's later rounds): its network, a new recipe
        return build_checkpoint_model(load_checkpoint(req.init)).train()
    if req.model == "pilotnet":
        return PilotNet(PilotNetConfig(**{k: v for k, v in req.overrides.items()
                                          if k in ("crop_top", "crop_bottom", "dropout",
                                                   "width", "height")}))
    if req.model != "deep_steering":
        raise DataError(f"train: unknown model {req.model!r} (deep_steering, pilotnet)")
    return DeepSteering(preset(req.preset, ablation=req.ablation, feedback_mode=req.feedback,
                               **req.overrides))


def prepare_out(out: Path, *, resume: Path | None, force: bool) -> None:
    """Refuse to start a run over an earlier one in ``out`` (before any data is read).

    Continuing it is ``--resume``; starting over is ``--force``, which removes the earlier
    run's logs (they are appended to, and would mix two runs) and lets its checkpoints be
    replaced. Without either, nothing of the earlier run is touched.
    """
    from ..outputs import check_output_folder

    if out.exists() and not out.is_dir():
        raise ConfigError(f"-o {out}: exists and is not a folder")
    if not out.exists():
        check_output_folder(out, option="-o")  # refuses a path below a file
        return
    if resume is not None:
        return
    earlier = [name for name in RUN_FILES if (out / name).exists()]
    if not earlier:
        return
    if not force:
        raise ConfigError(f"-o {out}: holds {', '.join(earlier)} of an earlier run; pass "
                          "--resume to continue it, --force to start over (replacing them), "
                          "or choose a new folder")
    for name in ("log.csv", "steps.csv"):
        (out / name).unlink(missing_ok=True)


@functools.lru_cache(maxsize=8)
def _cached(spec: str, pre: Preprocess) -> tuple[Sequence, ...]:
    return tuple(load_data(spec, pre))


def cached_data(specs: list[str], pre: Preprocess) -> list[Sequence]:
    """Sequences of every spec (decoded once per process and preprocessing)."""
    return [s for spec in specs for s in _cached(spec, pre)]


def _three_parts(req: TrainRequest, seqs: list[Sequence]) -> list[list[Sequence]]:
    v, t = req.val_fraction, req.test_fraction
    if req.val_data or req.val_chunks != 1 or not (0 < v and 0 < t and v + t < 1):
        raise DataError(f"train: a test fraction ({t:g}) needs a validation fraction "
                        f"({v:g}) of the same data, one chunk, and both together below 1")
    return split_timeline(seqs, (1.0 - v - t, v, t), ("", ":val", ":test"))


def split_description(req: TrainRequest) -> str:
    """How the validation part was chosen, for the checkpoint's provenance and model cards."""
    if req.val_data:
        return ",".join(req.val_data)
    if req.test_fraction > 0:
        return (f"the next {req.val_fraction:g} of the timeline (train | val | test = "
                f"{1 - req.val_fraction - req.test_fraction:g} | {req.val_fraction:g} | "
                f"{req.test_fraction:g}; the test part never used for training or selection)")
    return f"last {req.val_fraction:g} of {req.val_chunks} chunk(s)"


def load_split(req: TrainRequest, model: torch.nn.Module
               ) -> tuple[list[Sequence], list[Sequence]]:
    """(train, val) sequences: a time split of ``data`` or separate ``val_data``."""
    pre = preprocess_of(model)
    seqs = cached_data(req.data, pre)
    if req.val_data:
        train, val = seqs, cached_data(req.val_data, pre)
    elif req.test_fraction > 0:
        train, val, _ = _three_parts(req, seqs)
    else:
        train, val = split_sequences(seqs, req.val_fraction, req.val_chunks)
    receptive = model.config.receptive_frames
    if req.temporal_subsample > 1:
        train = temporal_subsample(train, req.temporal_subsample)
    if req.salient_deg is not None:
        train = salient_only(train, math.radians(req.salient_deg), req.salient_neighbours,
                             model.config.clip_frames if receptive > 1 else 1)
    if not train or sum(len(s) for s in train) < getattr(model.config, "clip_frames", 1):
        raise DataError("train: not enough training frames after the split and reductions")
    return train, val


def load_test_part(req: TrainRequest, model: torch.nn.Module) -> list[Sequence]:
    """The test part of a three-part request (read once per released model, after training)."""
    if req.test_fraction <= 0:
        raise DataError("eval: this request has no test part (test_fraction is 0)")
    return _three_parts(req, cached_data(req.data, preprocess_of(model)))[2]


def train(req: TrainRequest, ddp: DDPContext | None = None) -> dict[str, Any]:
    """Run (or resume) one training; returns the summary and where the checkpoints are."""
    torch.manual_seed(req.recipe.seed)
    model = build_model(req)
    train_seqs, val_seqs = load_split(req, model)
    norm = Normaliser.from_labels(np.concatenate([s.labels for s in train_seqs]))
    if req.resume is not None or req.init is not None:  # the output scale the weights fit
        norm = load_checkpoint(req.resume or req.init).norm
    frames = sum(len(s) for s in train_seqs)
    log.info("train: %d frames in %d sequences, validate on %d frames", frames,
             len(train_seqs), sum(len(s) for s in val_seqs))
    prov = provenance(data=",".join(req.data), val=split_description(req),
                      train_frames=frames, seed=req.recipe.seed)
    trainer = Trainer(model, norm, train_seqs, val_seqs, req.recipe, req.out, ddp=ddp,
                      provenance=prov)
    if req.resume is not None:
        trainer.resume(req.resume)
    summary = trainer.run()
    summary.update(best=str(req.out / "best.pt"), last=str(req.out / "last.pt"),
                   train_frames=frames, val_frames=sum(len(s) for s in val_seqs))
    return summary
