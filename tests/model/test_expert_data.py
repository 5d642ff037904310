"""Expert-labelled drives (``expert:DIR``): the label is the expert's, the feedback the car's.

A short drive is generated with the real simulator (``sim generate --labels expert``); the
tests check that every transform keeps labels and feedback aligned, that training and
evaluation feed back the measured state (never the expert's answer), and the DAgger and
copycat tools' own logic.
"""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import torch

from invehicle.data.clips import clip_streams, load_data, mirrored, temporal_subsample
from invehicle.data.expert_labels import read_expert_labels
from invehicle.model.checkpoint import load_model
from invehicle.model.preprocess import Preprocess
from invehicle.paths import models_dir
from invehicle.train.copycat import copycat_measures
from invehicle.train.dagger import DaggerConfig, best_round, round_table
from invehicle.train.evaluate import ModelUnderTest, baseline_predictions, predict_sequence

PRE = Preprocess(128, 64, 0.35)


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("expert") / "drive"
    subprocess.run([sys.executable, "-m", "invehicle.cli", "sim", "generate", "-o", str(root),
                    "--minutes", "0.15", "--seed", "11", "--size", "320x240", "--labels",
                    "expert", "-q"], check=True, capture_output=True, timeout=600)
    return root


def test_expert_labels_and_measured_feedback_are_kept_apart(drive):
    (expert,) = load_data(f"expert:{drive}", PRE)
    (human,) = load_data(f"drive:{drive}", PRE)
    labels = read_expert_labels(drive)
    by_time = dict(zip(labels.times_ns.tolist(), labels.expert_rad.tolist(), strict=True))
    assert np.allclose(expert.labels[:, 2], [by_time[int(t)] for t in expert.times_ns])
    np.testing.assert_array_equal(expert.feedback, human.labels)  # what the wheel did
    np.testing.assert_array_equal(expert.labels[:, :2], human.labels[:, :2])
    assert np.nanmax(np.abs(expert.labels[:, 2] - expert.feedback[:, 2])) > math.radians(1)
    assert human.feedback is None and human.fed_back is human.labels


def test_transforms_keep_labels_and_feedback_aligned(drive):
    (seq,) = load_data(f"expert:{drive}", PRE)
    part = seq.part(10, 50)
    np.testing.assert_array_equal(part.feedback, seq.feedback[10:50])
    sub = temporal_subsample([seq], 3)[0]
    np.testing.assert_array_equal(sub.feedback, seq.feedback[::3])
    flip = mirrored(seq)
    np.testing.assert_array_equal(flip.feedback[:, 2], -seq.feedback[:, 2])
    np.testing.assert_array_equal(flip.labels[:, 2], -seq.labels[:, 2])
    batch = next(clip_streams([seq], 15, 6, 2, 4, np.random.default_rng(0)))
    assert batch.feedback is not None and batch.feedback.shape == batch.labels.shape
    starts = [int(np.flatnonzero((seq.labels[:, 2] == batch.labels[b, 0, 2])
                                 & (seq.feedback[:, 2] == batch.feedback[b, 0, 2]))[0])
              for b in range(2)]
    for b, s in enumerate(starts):
        np.testing.assert_array_equal(batch.feedback[b], seq.feedback[s:s + 15])


def test_evaluation_feeds_back_the_measured_state_and_hold_holds_it(drive):
    model, ckpt = load_model(models_dir() / "deep_steering_sim.pt")
    m = ModelUnderTest("released", model, ckpt.norm, ckpt.feedback_mode)
    (seq,) = load_data(f"expert:{drive}", PRE)
    fed_measured = predict_sequence(m, seq)
    # the same frames with the expert's answer fed back instead: the predictions differ, so
    # the evaluation above really used the measured state
    fed_expert = predict_sequence(m, replace(seq, feedback=seq.labels))
    ok = np.isfinite(fed_measured[:, 2]) & np.isfinite(fed_expert[:, 2])
    assert np.abs(fed_measured[ok, 2] - fed_expert[ok, 2]).max() > 1e-3
    hold = baseline_predictions(seq, (0.0, 0.0, 0.0))["Hold"]
    np.testing.assert_array_equal(hold[1:, 2], seq.feedback[:-1, 2])


def test_training_batches_feed_back_the_measured_state(drive):
    from invehicle.model.config import preset
    from invehicle.model.deep_steering import DeepSteering
    from invehicle.model.norm import Normaliser
    from invehicle.train.tasks import ClipTask, _Shard

    (seq,) = load_data(f"expert:{drive}", PRE)
    model = DeepSteering(preset("cpu", feedback_mode="measured"))
    task = ClipTask(model, Normaliser.from_labels(seq.labels), 2, 4, 0.1, _Shard())
    seen = {}

    class Spy(torch.nn.Module):
        def forward(self, clip, target, states, fed_back=None):
            seen["fed"], seen["target"] = fed_back, target
            return task.module(clip, target, states, fed_back)

    frames, labels, reset, fed = next(task.batches([seq], np.random.default_rng(0)))
    task.loss(Spy(), (frames, labels, reset, fed))
    expected = torch.as_tensor(task.norm.standardise(fed))
    torch.testing.assert_close(seen["fed"], expected)
    assert not torch.allclose(seen["fed"][..., 2], seen["target"][..., 2])


def test_copycat_measures_a_feedback_gain_and_an_image_effect(drive):
    model, ckpt = load_model(models_dir() / "deep_steering_sim.pt")
    m = ModelUnderTest("released", model, ckpt.norm, ckpt.feedback_mode)
    seqs = load_data(f"drive:{drive}", PRE)
    out = copycat_measures(m, seqs, math.radians(5))
    assert out["frames"] > 100
    assert 0.0 < out["feedback_gain"] < 2.0 and out["image_effect_deg"] > 0.0


def test_dagger_rounds_betas_seeds_and_the_choice_on_validation():
    cfg = DaggerConfig(out=None, beta0=0.5, beta_decay=0.5, drive_seeds=3)  # type: ignore
    assert [cfg.beta_of(r) for r in (1, 2, 3)] == [0.5, 0.25, 0.125]
    assert cfg.seeds_of(1) == [2100, 2101, 2102] and set(cfg.seeds_of(2)).isdisjoint(
        cfg.seeds_of(1))
    assert not set(cfg.seeds_of(1)) & set(range(1000, 1020))  # never a test seed
    assert not set(cfg.val_seeds) & set(range(1000, 1020))
    row = {"beta": 0.5, "drives": 4, "train_frames": 100, "val_rmse_rad": 0.01,
           "driven_autonomy_pct": 80.0, "val_interventions": 2, "val_per_10km": 3.0,
           "val_offset_p95_m": 0.4, "checkpoint": "x"}
    rows = [{**row, "round": 0, "val_autonomy_pct": 90.0, "driven_autonomy_pct": None},
            {**row, "round": 1, "val_autonomy_pct": 97.0},
            {**row, "round": 2, "val_autonomy_pct": 97.0, "val_interventions": 1}]
    assert best_round(rows)["round"] == 2
    table = round_table(rows)
    assert len(table) == 5 and "| 1 | 0.50 |" in table[3] and "97.0%" in table[3]


def test_dagger_release_copies_the_chosen_checkpoint_and_writes_its_card(tmp_path):
    from invehicle.errors import ModelError
    from invehicle.model.checkpoint import load_checkpoint, weights_sha256
    from invehicle.train.dagger import release

    source = models_dir() / "deep_steering_sim.pt"
    row = {"beta": 0.0, "drives": 4, "train_frames": 100, "val_rmse_rad": 0.01,
           "driven_autonomy_pct": None, "val_interventions": 2, "val_per_10km": 3.0,
           "val_offset_p95_m": 0.4, "val_autonomy_pct": 90.0, "round": 0,
           "checkpoint": str(source)}
    target = tmp_path / "models" / "released.pt"
    release(row, [row], target, "python -m invehicle.train.dagger -o runs/dagger")
    assert target.read_bytes() == source.read_bytes()
    card = target.with_suffix(".md").read_text()
    sha = weights_sha256(load_checkpoint(source).state_dict)
    assert sha in card and "python -m invehicle.train.dagger -o runs/dagger" in card
    assert "| 0 | 0.00 | 4 | 100 |" in card and "expert" in card
    assert "recovery-view" not in card
    release(row, [row], target, "cmd", view_offset_m=0.7)  # the project's own file: replaced
    assert "recovery-view twins (frames rendered up to 0.7 m" in target.with_suffix(".md").read_text()
    damaged = tmp_path / "damaged.pt"
    damaged.write_bytes(source.read_bytes()[:1000])
    with pytest.raises(ModelError, match="not a readable PyTorch checkpoint"):
        release({**row, "checkpoint": str(damaged)}, [row], tmp_path / "x.pt", "cmd")
    assert not (tmp_path / "x.pt").exists()


def test_dagger_demos_with_recovery_view_twins(tmp_path):
    from invehicle.train.dagger import _demos

    cfg = DaggerConfig(out=tmp_path, demo_seeds=(7,), demo_minutes=0.02, size="64x48",
                       jobs=2, view_offset_m=0.5)
    data = _demos(cfg)
    assert data == [f"expert:{tmp_path}/demos/seed_7", f"expert:{tmp_path}/demos/views_seed_7"]
    plain, twin = tmp_path / "demos" / "seed_7", tmp_path / "demos" / "views_seed_7"
    assert "view_offset_m" not in (plain / "drive.toml").read_text()
    assert "view_offset_m = 0.5" in (twin / "drive.toml").read_text()
    assert (plain / "can.log").read_bytes() == (twin / "can.log").read_bytes()
    stamp = (twin / "map.png").stat().st_mtime_ns
    assert _demos(cfg) == data and (twin / "map.png").stat().st_mtime_ns == stamp  # reused
    assert _demos(DaggerConfig(out=tmp_path, demo_seeds=(7,), demo_minutes=0.02,
                               size="64x48")) == data[:1]  # no offset: no twins


@pytest.mark.parametrize("value", ["0", "-0.3", "1.6", "nan", "inf", "wide"])
def test_dagger_refuses_a_view_offset_outside_the_generators_range(value, tmp_path, capsys):
    from invehicle.train.dagger import main

    with pytest.raises(SystemExit) as exc:
        main(["-o", str(tmp_path / "d"), "--view-offset", value])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--view-offset" in err[-1] and "Traceback" not in "\n".join(err)
    assert not (tmp_path / "d").exists()  # refused before anything was written
