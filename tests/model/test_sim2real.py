"""Sim-to-real pretraining (``python -m invehicle.train.sim2real``) on real HMB_3 frames."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from invehicle.data.drive import open_drive
from invehicle.data.drives import drive_labels
from invehicle.errors import ConfigError
from invehicle.model.checkpoint import load_checkpoint
from invehicle.train.sim2real import (
    FINE_TUNED,
    FINE_TUNED_RC,
    SCRATCH,
    SIM_ONLY,
    SIM_ONLY_RC,
    VIEW_SIZE,
    main,
    udacity_view,
)

from .test_hmb3 import _copy_range


@pytest.mark.data
@pytest.mark.slow
def test_pretrained_and_from_scratch_on_the_same_parts(hmb3_dir: Path, tmp_path: Path) -> None:
    """Two 6 s generated drives, one epoch each way, on 400 real frames."""
    part = _copy_range(hmb3_dir, tmp_path / "part", 1000, 1400)
    out, doc = tmp_path / "run", tmp_path / "results.md"
    args = ["--data", str(part), "--seeds", "7,8", "--minutes", "0.1", "--pretrain-epochs", "1",
            "--epochs", "1", "--out", str(out), "--doc", str(doc), "--jobs", "1"]
    assert main(args) == 0
    record = json.loads((out / "sim_to_real.json").read_text())
    rows = {"Zero", "Mean", SCRATCH, FINE_TUNED, SIM_ONLY, FINE_TUNED_RC, SIM_ONLY_RC, "Hold"}
    assert set(record["validation"]) == rows and set(record["test"]) == rows
    assert all(math.isfinite(v) for v in record["test"].values())
    # the test part is the last frames of the timeline: Zero recomputed from labels.csv
    with (part / "labels.csv").open(newline="") as fh:
        angles = [float(r["steering_angle"]) for r in csv.DictReader(fh)]
    tails = [math.sqrt(sum(a * a for a in angles[-k:]) / k) for k in range(70, 91)]
    assert any(abs(record["test"]["Zero"] - z) < 1e-4 for z in tails)

    # the views are the drives at the shared frames' size, labelled with the measured angle
    for seed in (7, 8):
        drive, view = out / "drives" / f"seed_{seed}", out / "views" / f"seed_{seed}"
        with (view / "labels.csv").open(newline="") as fh:
            labels = {int(r["frame_id"]): float(r["steering_angle"]) for r in csv.DictReader(fh)}
        times = np.asarray(open_drive(drive).frame_times_ns(), np.int64)
        measured = drive_labels(drive, times)[:, 2]
        assert len(labels) == int(np.isfinite(measured).sum()) > 100
        for t, angle in zip(times, measured, strict=True):
            if math.isfinite(angle):
                assert labels[int(t)] == angle
        image = cv2.imread(str(view / "frames" / f"{next(iter(labels))}.jpg"))
        assert (image.shape[1], image.shape[0]) == VIEW_SIZE
        # the randomised-camera view: the same frames and labels, other pixels, a record
        rc = out / "views_randomised_camera" / f"seed_{seed}"
        assert (rc / "labels.csv").read_bytes() == (view / "labels.csv").read_bytes()
        record_rc = json.loads((rc / "camera.json").read_text())
        assert record_rc["seed"] == seed and len(record_rc["responses"]) == 1  # 6 s: 1 stretch
        other = cv2.imread(str(rc / "frames" / f"{next(iter(labels))}.jpg"))
        assert other.shape == image.shape
        assert np.abs(other.astype(int) - image.astype(int)).mean() > 2.0

    # the fine-tuned run started from the pretrained network: it keeps its output statistics
    pretrained = load_checkpoint(out / "pretrain" / "best.pt").norm
    assert load_checkpoint(out / "hmb3" / "sim-pretrained,_fine-tuned" / "best.pt").norm == \
        pretrained
    assert load_checkpoint(out / "hmb3" / "from_scratch" / "best.pt").norm != pretrained
    assert load_checkpoint(
        out / "hmb3" / "sim-pretrained_with_randomised_camera,_fine-tuned" / "best.pt").norm \
        == load_checkpoint(out / "pretrain_randomised_camera" / "best.pt").norm
    assert pretrained.labelled == (False, False, True)  # the angle only, as HMB_3 has
    text = doc.read_text()
    assert "<!-- results:hmb3_sim_to_real -->" in text and "sim-pretrained, fine-tuned" in text
    assert FINE_TUNED_RC in text and "a randomised camera" in text

    # --reuse trains nothing again and gives the same figures
    assert main([*args, "--reuse"]) == 0
    again = json.loads((out / "sim_to_real.json").read_text())
    assert again["test"] == record["test"] and again["validation"] == record["validation"]


@pytest.mark.parametrize("name", ["notes.txt", "labels.csv"])
def test_a_view_never_replaces_a_folder_it_did_not_write(tmp_path: Path, name: str) -> None:
    """Not even a Udacity-layout folder of the user's own (labels.csv, no marker)."""
    out = tmp_path / "view"
    out.mkdir()
    (out / name).write_text("mine")
    with pytest.raises(ConfigError, match="not a view this command wrote"):
        udacity_view(tmp_path / "no-drive", out)
    assert (out / name).read_text() == "mine"


@pytest.mark.parametrize("argv, message", [
    (["--seeds", "x"], "--seeds"),
    (["--minutes", "0"], "--minutes"),
    (["--data", "/nonexistent"], "no labels.csv"),
])
def test_bad_arguments_get_one_line(argv: list[str], message: str, tmp_path: Path,
                                    capsys: pytest.CaptureFixture) -> None:
    assert main([*argv, "--out", str(tmp_path / "run"), "--doc", str(tmp_path / "r.md")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "run").exists() and not (tmp_path / "r.md").exists()
