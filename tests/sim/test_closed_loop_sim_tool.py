"""tools/closed_loop_sim.py: one lock-step ``sim drive`` per model, one table, no re-drive."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from invehicle.paths import project_root

TOOL = project_root() / "tools" / "closed_loop_sim.py"


def _tool(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("args, message", [
    (["-o", "x", "nameonly"], "expected NAME=CHECKPOINT"),
    (["-o", "x", "m=/nonexistent.pt"], "checkpoint not found"),
    (["-o", "x", "--seeds", "5x", "m=controller:reference"], "expected seeds like"),
    (["-o", "x", "--duration", "0", "m=controller:reference"], "--duration 0"),
])
def test_bad_arguments_are_one_line_errors(args, message):
    proc = _tool(*args, timeout=120)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def test_two_controllers_give_one_table_and_a_finished_model_is_not_driven_again(tmp_path):
    out = tmp_path / "cl"
    args = ["--seeds", "1000", "--duration", "8", "--jobs", "1", "-o", str(out),
            "reference=controller:reference", "zig zag=controller:zigzag"]
    proc = _tool(*args)
    assert proc.returncode == 0, proc.stderr[-2000:]
    table = json.loads((out / "table.json").read_text())
    assert table["seeds"] == [1000] and table["duration_s"] == 8
    ref, zig = table["rows"]["reference"], table["rows"]["zig zag"]
    assert ref["interventions"] == 0 and ref["mean_autonomy_pct"] == 100.0
    assert zig["interventions"] >= 1 and zig["mean_autonomy_pct"] < 100.0
    assert "| reference | 100.0% |" in proc.stdout and "| zig zag |" in proc.stdout
    stamp = (out / "reference" / "results.json").stat().st_mtime_ns
    again = _tool(*args)
    assert again.returncode == 0 and again.stdout.splitlines()[-2:] == proc.stdout.splitlines()[-2:]
    assert (out / "reference" / "results.json").stat().st_mtime_ns == stamp
