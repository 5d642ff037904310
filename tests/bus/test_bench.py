"""tools/bench/bus.py keeps its contract: a table, and a JSON object as the last line."""

from __future__ import annotations

import json
import subprocess
import sys

from invehicle.paths import project_root

from .helpers import EXCERPT

BENCH = project_root() / "tools" / "bench" / "bus.py"


def test_bench_prints_a_table_and_json_with_the_ratio_to_the_bus_limit(tmp_path):
    out = tmp_path / "bench.json"
    proc = subprocess.run([sys.executable, str(BENCH), "--log", str(EXCERPT), "--repeats", "2",
                           "--json", "--out", str(out)], capture_output=True, text=True,
                          timeout=300, check=True)
    lines = proc.stdout.strip().splitlines()
    result = json.loads(lines[-1])
    assert json.loads(out.read_text()) == result
    assert result["bus_limit_fps"] == 7407.0
    rows = result["rows"]
    assert rows["pipeline, decoded only"]["frames"] == 3061  # accepted frames of the excerpt
    assert rows["pipeline, vehicle-bus mix"]["frames"] == 4422  # its can0 frames
    assert result["ratio_to_bus_limit"] == rows["pipeline, decoded only"]["fps_median"] / 7407.0
    # the target is 10x on one core (measured ~20x, docs/bus.md); half of it guards regressions
    # while leaving room for a shared, busy test machine
    assert result["ratio_to_bus_limit"] >= 5
    assert any(line.startswith("pipeline, decoded only") for line in lines)
    assert "x the bus limit on one core" in proc.stdout
