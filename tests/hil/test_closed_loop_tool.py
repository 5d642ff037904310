"""tools/closed_loop.py: one real short demo per cell, a table row per model, failures kept."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from invehicle.paths import project_root

TOOL = project_root() / "tools" / "closed_loop.py"


def _tool(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("args, message", [
    (["nameonly"], "expected NAME=CHECKPOINT"),
    (["m=/nonexistent.pt"], "checkpoint not found"),
    (["--seeds", "5x", "m=pyproject.toml"], "comma-separated integers"),
])
def test_bad_arguments_are_one_line_errors(args, message):
    proc = _tool(*args, timeout=60)
    assert proc.returncode == 2 and message in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.hil
@pytest.mark.slow
def test_one_short_run_per_cell_and_a_failed_one_is_reported(checkpoint: Path, tmp_path: Path):
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not a checkpoint")
    proc = _tool("--seeds", "500", "--duration", "12", "--out", str(tmp_path / "out"), "--json",
                 f"good={checkpoint}", f"broken={broken}")
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    result = json.loads(lines[-1])
    good, bad = result["good"], result["broken"]
    pct = good["autonomy_pct"]["500"]
    assert 0.0 <= pct <= 100.0 and not good["errors"]
    assert bad["autonomy_pct"]["500"] is None and "demo exited" in bad["errors"]["500"]
    assert any(line.startswith("| good | ") and f"{pct:.1f}%" in line for line in lines)
    assert any(line.startswith("| broken | failed |") for line in lines)
    saved = json.loads((tmp_path / "out" / "closed_loop.json").read_text())
    assert saved["good"]["autonomy_pct"]["500"] == pct
