"""The released models on real HMB_3 frames: eval works on any contiguous part of the drive."""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import pytest

from invehicle.cli import main
from invehicle.model.checkpoint import load_checkpoint
from invehicle.paths import models_dir

RELEASED = ["deep_steering_hmb3.pt", "pilotnet_hmb3.pt", "deep_steering_sim.pt"]


def _copy_range(hmb3: Path, dest: Path, start: int, stop: int) -> Path:
    """Frames [start, stop) of HMB_3 with their labels.csv rows, as a user would copy them."""
    with (hmb3 / "labels.csv").open(newline="") as fh:
        rows = list(csv.reader(fh))
    (dest / "frames").mkdir(parents=True)
    with (dest / "labels.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(rows[0])
        for row in rows[1 + start:1 + stop]:
            writer.writerow(row)
            shutil.copyfile(hmb3 / "frames" / f"{row[0]}.jpg", dest / "frames" / f"{row[0]}.jpg")
    return dest


@pytest.mark.data
@pytest.mark.parametrize("name", RELEASED)
@pytest.mark.parametrize("start, stop", [(0, 40), (2500, 2800)])
def test_eval_on_a_contiguous_part(name: str, start: int, stop: int, hmb3_dir: Path,
                                   tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    ckpt = models_dir() / name
    assert ckpt.is_file(), f"released model {ckpt} is missing"
    assert ckpt.stat().st_size < 25e6
    part = _copy_range(hmb3_dir, tmp_path / "part", start, stop)
    assert main(["eval", "--checkpoint", str(ckpt), "--data", f"udacity:{part}",
                 "--format", "json", "--no-plot"]) == 0
    result = json.loads(capsys.readouterr().out)
    rows = {m["name"]: m for m in result["models"]}
    assert list(rows) == [ckpt.stem, "Zero", "Mean", "Hold"]
    cfg = load_checkpoint(ckpt).config
    expected = (stop - start) - max(getattr(cfg, "receptive_frames", 1) - 1, 1)
    assert {m["frames"] for m in rows.values()} == {expected}
    assert all(math.isfinite(m["rmse"]) for m in rows.values())
    assert result["feedback"] in ("autoregressive", "none")   # never fed the true angle
    assert "oracle" in rows["Hold"]["note"]
    assert rows["Zero"]["rmse_speed"] is None                  # HMB_3 has no speed labels
