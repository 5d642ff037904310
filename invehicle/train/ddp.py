"""Multi-process training through torchrun: DistributedDataParallel on gloo (CPU) or nccl (GPU).

``torchrun --nproc_per_node N -m invehicle.cli train ...`` (or over several machines with
``--nnodes/--rdzv-endpoint``) sets RANK/WORLD_SIZE/MASTER_ADDR; the trainer then joins the group,
wraps its loss module in DDP (gradients are averaged across processes after every backward, so
every rank holds identical weights) and each rank trains on its own slice of every batch.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel

__all__ = ["DDPContext", "init_from_env", "wrap", "all_reduce_sum", "shutdown"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DDPContext:
    rank: int
    world: int
    backend: str

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_from_env(backend: str | None = None) -> DDPContext | None:
    """Join the process group torchrun describes; None when running as a single process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return None
    backend = backend or ("nccl" if torch.cuda.is_available() else "gloo")
    if not dist.is_initialized():
        dist.init_process_group(backend)
    ctx = DDPContext(dist.get_rank(), dist.get_world_size(), backend)
    log.info("DDP: rank %d of %d (%s)", ctx.rank, ctx.world, backend)
    return ctx


def wrap(module: nn.Module, ctx: DDPContext | None) -> nn.Module:
    """``module`` in DDP when distributed (CPU: no device ids), else unchanged."""
    if ctx is None:
        return module
    return DistributedDataParallel(module)


def all_reduce_sum(values: list[float], ctx: DDPContext | None) -> list[float]:
    """Sum ``values`` over all ranks (for honest epoch losses in the log)."""
    if ctx is None:
        return values
    t = torch.tensor(values, dtype=torch.float64)
    dist.all_reduce(t)
    return t.tolist()


def shutdown(ctx: DDPContext | None) -> None:
    if ctx is not None and dist.is_initialized():
        dist.destroy_process_group()
