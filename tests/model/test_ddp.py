"""DDP: two CPU processes (gloo) started like torchrun end with identical weights."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

WORKER = Path(__file__).with_name("ddp_worker.py")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["deep_steering", "pilotnet"])
def test_two_ranks_hold_identical_weights(tmp_path: Path, kind: str) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
           "--master_addr", "127.0.0.1", "--master_port", str(_free_port()), str(WORKER),
           str(tmp_path), kind]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ranks = [torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1)]
    assert ranks[0]["steps"] == ranks[1]["steps"] == 6           # 2 epochs x 3 batches
    assert any(not torch.equal(ranks[0]["start"][k], ranks[1]["start"][k])
               for k in ranks[0]["start"])                       # they did start apart
    for key, value in ranks[0]["state"].items():
        assert torch.equal(value, ranks[1]["state"][key]), key
        assert ranks[0]["state"][key].dtype == value.dtype
    moved = [k for k in ranks[0]["state"] if not torch.equal(ranks[0]["state"][k],
                                                             ranks[0]["start"][k])]
    assert len(moved) > len(ranks[0]["state"]) // 2               # and they trained
