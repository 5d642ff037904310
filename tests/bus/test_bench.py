"""tools/bench/bus.py keeps its contract: a table, and a JSON object as the last line."""

from __future__ import annotations

import gzip
import json
import subprocess
import sys

from invehicle.paths import project_root

from .helpers import EXCERPT

BENCH = project_root() / "tools" / "bench" / "bus.py"
SUBARU = project_root() / "tests" / "fixtures" / "subaru_motec"


def test_bench_prints_a_table_and_json_with_the_ratio_to_the_bus_limit(tmp_path):
    out = tmp_path / "bench.json"
    # the second end-to-end log: the first 3,000 frames of the Subaru log (the bench's default
    # is all 82,558 of them, too long for a test)
    subaru = tmp_path / "subaru.log"
    with gzip.open(SUBARU / "can.log.gz", "rt") as fh:
        subaru.write_text("".join(line for _, line in zip(range(3000), fh, strict=False)))
    dbc = SUBARU / "subaru_outback_2015_generated.dbc"
    proc = subprocess.run([sys.executable, str(BENCH), "--log", str(EXCERPT), "--repeats", "2",
                           "--e2e-log", str(subaru), str(dbc), "--json", "--out", str(out)],
                          capture_output=True, text=True, timeout=300, check=True)
    lines = proc.stdout.strip().splitlines()
    result = json.loads(lines[-1])
    assert json.loads(out.read_text()) == result
    assert result["bus_limit_fps"] == 7407.0
    rows = result["rows"]
    assert rows["pipeline, decoded only"]["frames"] == 3061  # accepted frames of the excerpt
    assert rows["pipeline, vehicle-bus mix"]["frames"] == 4422  # its can0 frames
    assert result["ratio_to_bus_limit"] == rows["pipeline, decoded only"]["fps_median"] / 7407.0
    # the speed itself (target 10x the bus limit on one core, docs/bus.md) is the bench's to
    # report, not a test's to assert: a busy CI machine would fail it for nothing
    assert result["ratio_to_bus_limit"] > 0
    assert any(line.startswith("pipeline, decoded only") for line in lines)
    assert "x the bus limit on one core" in proc.stdout
    # end to end, file in, text out, against python -m cantools decode in the same run (the
    # ratio is reported; on a 9,036-frame excerpt start-up dominates, the bench's full log
    # is where the ratio means something)
    e2e = result["end_to_end"]
    assert set(e2e["rows"]) == {"invehicle decode --dbc", "python -m cantools decode"}
    assert all(row["frames"] == 9036 for row in e2e["rows"].values())
    assert e2e["ratio_to_cantools"] > 0, e2e
    assert "ratio to cantools:" in proc.stdout
    assert e2e["log"] == str(EXCERPT)
    [other] = result["end_to_end_logs"]
    assert (other["log"], other["dbc"]) == (str(subaru), str(dbc))
    assert set(other["rows"]) == set(e2e["rows"])
    assert all(row["frames"] == 3000 for row in other["rows"].values())
    assert other["ratio_to_cantools"] > 0, other
    assert proc.stdout.count("ratio to cantools:") == 2
    assert f"({subaru}, subaru_outback_2015_generated.dbc;" in proc.stdout
