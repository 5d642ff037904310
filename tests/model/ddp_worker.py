"""One rank of the DDP test, started by torchrun: train a few steps, save this rank's weights.

Each rank initialises its model from a different seed and trains on its own slice of every
batch; DistributedDataParallel must broadcast the start weights and average the gradients, so
both ranks end with identical weights.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from invehicle.model.deep_steering import DeepSteering
from invehicle.model.norm import Normaliser
from invehicle.train.ddp import init_from_env, shutdown
from invehicle.train.loop import TrainConfig, Trainer

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from tests.model.helpers import random_sequence, tiny_config  # noqa: E402


def main(out: Path, kind: str) -> None:
    torch.set_num_threads(1)
    ctx = init_from_env()
    assert ctx is not None and ctx.world == 2
    torch.manual_seed(100 + ctx.rank)   # different start weights on purpose
    cfg = tiny_config(fc_dropout=0.5, conv_dropout=0.1)
    if kind == "pilotnet":
        from invehicle.model.pilotnet import PilotNet
        model = PilotNet()
        seqs = [random_sequence(64, cfg.with_(width=200, height=66), seed=s) for s in (1, 2)]
    else:
        model = DeepSteering(cfg)
        seqs = [random_sequence(160, cfg, seed=s) for s in (1, 2)]
    start = {k: v.clone() for k, v in model.state_dict().items()}
    norm = Normaliser.from_labels(np.concatenate([s.labels for s in seqs]))
    trainer = Trainer(model, norm, seqs, [], TrainConfig(epochs=2, lr=1e-3, max_batches=3,
                                                          batch=2, frame_batch=4),
                      out / f"run{ctx.rank}", ddp=ctx)
    summary = trainer.run()
    torch.save({"state": model.state_dict(), "start": start, "steps": summary["steps"]},
               out / f"rank{ctx.rank}.pt")
    shutdown(ctx)


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2])
