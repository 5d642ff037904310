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


@pytest.mark.data
@pytest.mark.slow
def test_the_results_suite_reports_test_frames_no_training_or_choice_touched(
        hmb3_dir: Path, tmp_path: Path) -> None:
    """``python -m invehicle.train.results hmb3`` on 400 real frames, one epoch: the table's
    test column is the last 22.5% of the timeline, its validation column the 22.5% before."""
    from invehicle.train.results import HMB3_PARTS
    from invehicle.train.results import main as results_main

    n = 400
    part = _copy_range(hmb3_dir, tmp_path / "part", 1000, 1000 + n)
    doc = tmp_path / "results.md"
    assert results_main(["hmb3", "--data", str(part), "--out", str(tmp_path / "run"),
                         "--doc", str(doc), "--epochs", "1", "--jobs", "1",
                         "--only", "PilotNet", "--only", "deep_steering"]) == 0
    text = doc.read_text()
    table = [line for line in text.splitlines() if line.startswith("| ")]
    head = [c.strip() for c in table[0].strip("|").split("|")]
    assert head[:2] == ["model", "test angle RMSE (rad)"]
    assert {"test x Zero", "validation RMSE", "validation x Zero"} <= set(head)
    rows = {cells[0]: dict(zip(head, cells, strict=True)) for cells in
            ([c.strip() for c in line.strip("|").split("|")] for line in table[1:])}
    assert list(rows) == ["Zero", "Mean", "PilotNet", "deep_steering", "Hold"]
    # Zero's test RMSE, recomputed from labels.csv: the last frames of the timeline's last part
    with (part / "labels.csv").open(newline="") as fh:
        angles = [float(r["steering_angle"]) for r in csv.DictReader(fh)]
    test_frames = int(rows["Zero"]["frames"])
    test_len = n - int(n * (HMB3_PARTS[0] + HMB3_PARTS[1]) + 1e-9)
    assert test_frames <= test_len and test_frames >= test_len - 15
    tail = angles[-test_frames:]
    zero = math.sqrt(sum(a * a for a in tail) / len(tail))
    assert float(rows["Zero"]["test angle RMSE (rad)"]) == pytest.approx(zero, abs=1e-4)
    assert rows["Zero"]["test x Zero"] == "1.00"
    # validation is another block of frames: Zero differs there, and is reported beside test
    val_len = int(n * (HMB3_PARTS[0] + HMB3_PARTS[1]) + 1e-9) - int(n * HMB3_PARTS[0] + 1e-9)
    line = next(t for t in text.splitlines() if t.startswith("Frames: test "))
    assert line.startswith(f"Frames: test {test_frames}, validation ")
    val_frames = int(line.removesuffix(".").rsplit(" ", 1)[1])
    assert val_len - 15 <= val_frames <= val_len
    for name in ("PilotNet", "deep_steering"):
        assert math.isfinite(float(rows[name]["test angle RMSE (rad)"]))
        assert math.isfinite(float(rows[name]["validation RMSE"]))
        assert rows[name]["best epoch (on validation)"] == "1/1"
    assert "HMB3_PARTS" in text and "on validation, where its epoch was chosen" in text


def _levers(hmb3_dir: Path, tmp_path: Path, *options: str) -> tuple[Path, Path, Path]:
    """``python -m invehicle.train.levers`` on frames 1000-1400, one epoch, one job:
    (the frames' folder, the run folder, the results document)."""
    from invehicle.train.levers import main as levers_main

    part = _copy_range(hmb3_dir, tmp_path / "part", 1000, 1400)
    out, doc = tmp_path / "run", tmp_path / "results.md"
    assert levers_main(["--data", str(part), "--out", str(out), "--doc", str(doc),
                        "--epochs", "1", "--jobs", "1", *options]) == 0
    return part, out, doc


@pytest.mark.data
@pytest.mark.slow
def test_levers_are_chosen_on_validation_and_only_the_lowest_is_tested(
        hmb3_dir: Path, tmp_path: Path) -> None:
    """``python -m invehicle.train.levers`` on 400 real frames, one epoch, two levers."""
    from invehicle.train.levers import main as levers_main

    part, out, doc = _levers(hmb3_dir, tmp_path, "--only", "baseline",
                             "--only", "aggregate pool 4x8")
    record = json.loads((out / "levers.json").read_text())
    val = record["validation"]
    levers = ["baseline", "aggregate pool 4x8"]
    assert set(levers) <= set(val) and all(math.isfinite(val[n]) for n in levers)
    winner = min(levers, key=val.__getitem__)
    assert record["winner"] == winner
    # the test part holds the winner and the untrained baselines only: the other lever's test
    # figure is never computed
    assert set(record["test"]) == {"Zero", "Mean", winner, "Hold"}
    with (part / "labels.csv").open(newline="") as fh:
        angles = [float(r["steering_angle"]) for r in csv.DictReader(fh)]
    text = doc.read_text()
    assert "<!-- results:hmb3_levers -->" in text and "(lowest)" in text
    test_lines = text.split("Test part, read once", 1)[1]
    assert (set(levers) - {winner}).pop() not in test_lines
    # the test figure is of the last frames of the timeline: Zero recomputed from labels.csv
    zero = record["test"]["Zero"]
    tails = [math.sqrt(sum(a * a for a in angles[-k:]) / k) for k in range(70, 91)]
    assert any(abs(zero - z) < 1e-4 for z in tails), (zero, tails)
    # the paper's table: every row on both parts
    out = tmp_path / "paper"
    assert levers_main(["--table", "paper", "--data", str(part), "--out", str(out), "--doc",
                        str(doc), "--epochs", "1", "--jobs", "1",
                        "--only", "baseline", "--only", "temporal 1/4"]) == 0
    paper = json.loads((out / "paper_tables.json").read_text())
    rows = paper["rows"]
    assert set(paper["test"]) == {"Zero", "Mean", "baseline", "temporal 1/4", "Hold"}
    quarter = rows["temporal 1/4"]
    assert quarter["reference"] == "baseline"
    assert quarter["ratio"] == pytest.approx(quarter["test"] / rows["baseline"]["test"])
    assert quarter["paper_ratio"] == pytest.approx(0.1344 / 0.0652)
    assert "<!-- results:hmb3_paper_tables -->" in doc.read_text()
    assert "<!-- results:hmb3_levers -->" in doc.read_text()  # the other section is kept


@pytest.mark.data
@pytest.mark.slow
def test_inference_levers_choose_on_validation_and_read_the_winner_once(
        hmb3_dir: Path, tmp_path: Path) -> None:
    """``--table inference`` on 400 real frames, one epoch per seed."""
    part, out, doc = _levers(hmb3_dir, tmp_path, "--table", "inference")
    record = json.loads((out / "inference_levers.json").read_text())
    val = record["validation"]
    assert {"single model (seed 0)", "mean of 3 seeds"} <= set(val)
    assert record["winner"] == min(val, key=val.__getitem__)
    assert list(record["test"]) == [record["winner"]]  # only the lowest is read on test
    with (part / "labels.csv").open(newline="") as fh:
        angles = [abs(float(r["steering_angle"])) for r in csv.DictReader(fh)]
    largest = record["largest_abs_angle"]
    assert largest["train"] == pytest.approx(max(angles[:220]), abs=1e-6)
    assert max(largest.values()) == pytest.approx(max(angles), abs=1e-6)
    assert "<!-- results:hmb3_inference_levers -->" in doc.read_text()
