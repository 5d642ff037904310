"""Training end to end on small synthetic data: CLI, resume, eval, the autoregressive rule."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from invehicle.cli import main
from invehicle.model.checkpoint import load_checkpoint, load_model
from invehicle.model.deep_steering import DeepSteering
from invehicle.model.norm import Normaliser
from invehicle.train.evaluate import ModelUnderTest, predict_sequence
from invehicle.train.loop import TrainConfig
from invehicle.train.session import TrainRequest, train

from .helpers import TINY, random_sequence, tiny_config, write_udacity_dir

T0 = 1_479_425_441_182_877_835


@pytest.fixture(scope="module")
def udacity_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """120 frames of a synthetic "drive" in the HMB_3 layout: a bright bar whose horizontal
    position is the steering angle, so a model can actually learn something."""
    root = tmp_path_factory.mktemp("udacity")
    rng = np.random.default_rng(0)
    angles = np.cumsum(rng.normal(0, 0.05, 120))
    images = []
    for a in angles:
        image = np.full((60, 80, 3), 40, np.uint8)
        x = int(np.clip(40 + 60 * a, 2, 77))
        image[20:, x - 2:x + 2] = 255
        images.append(image)
    ids = [T0 + k * 50_000_000 for k in range(120)]
    return write_udacity_dir(root, images, ids, angles.tolist())


def _request(data: Path, out: Path, epochs: int, **kw) -> TrainRequest:
    return TrainRequest(data=[f"udacity:{data}"], out=out, overrides=dict(TINY), val_fraction=0.3,
                        recipe=TrainConfig(epochs=epochs, lr=1e-3, batch=2, run_windows=2), **kw)


def test_resume_continues_exactly(udacity_dir: Path, tmp_path: Path) -> None:
    """2 epochs straight == 1 epoch, stop, resume for the 2nd: same weights, optimizer state,
    step count and log (batches depend on (seed, epoch) only and the RNG state is restored)."""
    straight = train(_request(udacity_dir, tmp_path / "a", 2))
    train(_request(udacity_dir, tmp_path / "b", 1))
    resumed = train(replace(_request(udacity_dir, tmp_path / "b", 2),
                            resume=tmp_path / "b" / "last.pt"))
    assert straight["steps"] == resumed["steps"] > 0
    a, b = load_checkpoint(tmp_path / "a/last.pt"), load_checkpoint(tmp_path / "b/last.pt")
    for k, v in a.state_dict.items():
        assert torch.allclose(v, b.state_dict[k], atol=1e-6, rtol=0), k
    sa, sb = a.train_state["optimizer"]["state"], b.train_state["optimizer"]["state"]
    assert [s["step"] for s in sa.values()] == [s["step"] for s in sb.values()]
    assert a.train_state["epoch"] == b.train_state["epoch"] == 2
    rows = list(csv.DictReader((tmp_path / "b/log.csv").open()))
    assert [r["epoch"] for r in rows] == ["1", "2"]
    assert float(rows[1]["val_rmse"]) == pytest.approx(straight["best_val_rmse"], abs=1e-5) \
        or straight["best_epoch"] == 1


def test_resume_refuses_a_released_model(udacity_dir: Path, tmp_path: Path) -> None:
    from invehicle.errors import ModelError

    train(_request(udacity_dir, tmp_path / "a", 1))
    with pytest.raises(ModelError, match="no training state"):
        train(replace(_request(udacity_dir, tmp_path / "a", 2),
                      resume=tmp_path / "a" / "best.pt"))


def test_cli_train_then_eval(udacity_dir: Path, tmp_path: Path,
                             capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run"
    args = ["train", "--data", f"udacity:{udacity_dir}", "-o", str(out), "--val-fraction", "0.3",
            "--epochs", "2", "--lr", "1e-3", "--batch", "2", "--input-size", "48x32",
            "--crop-top", "0.25", "--mirror", "mix", "--json"]
    # the cpu preset's layers do not fit 48x32; the CLI reports that in one line
    assert main(args) == 2
    assert "too small" in capsys.readouterr().err
    assert main(["train", "--data", f"udacity:{udacity_dir}", "-o", str(out), "--model",
                 "pilotnet", "--val-fraction", "0.3", "--epochs", "1", "--frame-batch", "8",
                 "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["epochs"] == 1 and (out / "loss.png").is_file()
    assert (out / "steps.csv").is_file() and (out / "log.csv").is_file()
    ckpt = out / "best.pt"
    report = tmp_path / "eval.json"
    assert main(["eval", "--checkpoint", str(ckpt), "--data", f"udacity:{udacity_dir}",
                 "--format", "json", "-o", str(report), "--plot", str(tmp_path / "c.png")]) == 0
    result = json.loads(report.read_text())
    names = [m["name"] for m in result["models"]]
    assert names == ["best", "Zero", "Mean", "Hold"]
    assert all(m["frames"] == 119 for m in result["models"])  # Hold needs a previous frame
    hold = result["models"][3]
    assert "oracle" in hold["note"]
    assert (tmp_path / "c.png").stat().st_size > 10_000


def test_cli_trains_the_papers_200x88_pilotnet_and_refuses_other_sizes(
        udacity_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    base = ["train", "--data", f"udacity:{udacity_dir}", "--model", "pilotnet",
            "--val-fraction", "0.3", "--epochs", "1", "--frame-batch", "8", "--json"]
    assert main([*base, "-o", str(tmp_path / "bad"), "--input-size", "160x80"]) == 2
    err = capsys.readouterr().err.strip()
    assert "200x66" in err and "200x88" in err and "\n" not in err
    assert not (tmp_path / "bad").exists()
    assert main([*base, "-o", str(tmp_path / "p88"), "--input-size", "200x88"]) == 0
    capsys.readouterr()
    ckpt = load_checkpoint(tmp_path / "p88" / "best.pt")
    assert (ckpt.config.width, ckpt.config.height) == (200, 88)
    assert main(["eval", "--checkpoint", str(tmp_path / "p88" / "best.pt"), "--data",
                 f"udacity:{udacity_dir}", "--format", "json", "--no-plot"]) == 0
    assert json.loads(capsys.readouterr().out)["models"][0]["frames"] == 119


def test_eval_on_a_subrange_in_markdown(udacity_dir: Path, tiny_ckpt: Path,
                                        capsys: pytest.CaptureFixture) -> None:
    assert main(["eval", "--checkpoint", str(tiny_ckpt), "--data", f"udacity:{udacity_dir}",
                 "--frames", "30:90", "--format", "md", "--no-plot"]) == 0
    out = capsys.readouterr().out
    r = tiny_config().receptive_frames
    assert "| tiny | " in out and f"| {60 - (r - 1)} |" in out and "| Hold |" in out


@pytest.mark.parametrize("mode", ["autoregressive", "measured"])
def test_no_true_angle_reaches_the_input_on_camera_only_data(mode: str) -> None:
    """Perturb every label: predictions must not move by one bit. The control (a measured-mode
    model on bus data) shows the same check does catch a model that is fed the labels."""
    torch.manual_seed(0)
    model = DeepSteering(tiny_config(feedback_mode=mode)).eval()
    norm = Normaliser((10.0, 0.0, 0.0), (1.0, 1.0, 0.2), (True, True, True))
    mut = ModelUnderTest("m", model, norm, mode)
    seq = random_sequence(50, model.config, camera_only=True)
    other = replace(seq, labels=seq.labels + np.random.default_rng(1).normal(0, 5, (50, 3)))
    a, b = predict_sequence(mut, seq), predict_sequence(mut, other)
    assert np.isfinite(a[model.config.receptive_frames - 1:, 2]).all()
    assert np.array_equal(a, b, equal_nan=True)
    if mode == "measured":  # control: on bus data the measured state is fed back
        bus, bus_other = replace(seq, camera_only=False), replace(other, camera_only=False)
        assert not np.array_equal(predict_sequence(mut, bus), predict_sequence(mut, bus_other),
                                  equal_nan=True)


def test_predict_sequence_matches_streaming(tmp_path: Path) -> None:
    """Evaluation's windowed pass == the runtime's streaming predictor (measured feedback)."""
    from invehicle.model.streaming import StreamingPredictor

    torch.manual_seed(2)
    cfg = tiny_config(feedback_mode="measured", crop_top=0.0)
    model = DeepSteering(cfg).eval()
    norm = Normaliser((10.0, 0.0, 0.0), (1.0, 1.0, 0.2), (True, True, True))
    seq = random_sequence(150, cfg)   # > 64 predicted frames: several windows
    ref = predict_sequence(ModelUnderTest("m", model, norm, "measured"), seq)
    predictor = StreamingPredictor(model, norm)
    got = []
    for image, state in zip(seq.frames, seq.labels, strict=True):
        p = predictor.step(np.ascontiguousarray(image[:, :, ::-1]), tuple(state))  # RGB->BGR
        got.append((p.speed_mps, p.torque, p.angle_rad))
    np.testing.assert_allclose(np.array(got), ref, atol=1e-5, equal_nan=True)
    loaded, _ = load_model(_save(tmp_path, model, norm))
    assert isinstance(loaded, DeepSteering)


def _save(tmp_path: Path, model, norm) -> Path:
    from invehicle.model.checkpoint import save_checkpoint
    return save_checkpoint(tmp_path / "m.pt", model, norm)


def test_mirror_three_phase_schedule() -> None:
    """original -> mirrored only -> original, as in the paper's mirroring experiment."""
    from invehicle.train.loop import Trainer

    seq = random_sequence(40, tiny_config())
    cfg = TrainConfig(mirror="phases", mirror_phases=(2, 1, 3))
    assert cfg.epochs == 6
    trainer = Trainer(DeepSteering(tiny_config()), Normaliser(), [seq], [], cfg, Path("unused"))
    phases = [trainer.epoch_data(e)[1] for e in range(6)]
    assert phases == ["original"] * 2 + ["mirrored"] + ["original"] * 3
    mirrored_seq = trainer.epoch_data(2)[0][0]
    assert np.array_equal(mirrored_seq.frames, seq.frames[:, :, ::-1])
    both = Trainer(DeepSteering(tiny_config()), Normaliser(), [seq], [],
                   TrainConfig(mirror="mix"), Path("unused")).epoch_data(0)
    assert both[1] == "mix" and len(both[0]) == 2


def test_cli_model_switches() -> None:
    from invehicle.cli import build_parser
    from invehicle.cli.train import _overrides

    args = build_parser().parse_args(["train", "--data", "udacity:x", "-o", "y",
                                      "--aggregate-pool", "8x4", "--delta-output",
                                      "--input-size", "160x80", "--crop-top", "0.4"])
    assert _overrides(args) == {"width": 160, "height": 80, "crop_top": 0.4,
                                "aggregate_pool": (4, 8), "delta_output": True}


def test_fed_back_fields_leave_the_angle_out() -> None:
    """--fed-back speed,torque: after the Trainer sets the feedback mask, the measured angle
    fed back has no effect on any output (the model cannot copy it), while speed still does."""
    from invehicle.cli import build_parser
    from invehicle.cli.train import _overrides
    from invehicle.train.loop import Trainer

    args = build_parser().parse_args(["train", "--data", "udacity:x", "-o", "y",
                                      "--fed-back", "speed,torque"])
    assert _overrides(args) == {"fed_back": ("speed", "torque")}
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--data", "x", "-o", "y", "--fed-back", "yaw"])

    torch.manual_seed(0)
    cfg = tiny_config(feedback_mode="measured", delta_output=True, fed_back=("speed", "torque"))
    seq = random_sequence(40, cfg)
    model = DeepSteering(cfg)
    norm = Normaliser((10.0, 0.0, 0.0), (1.0, 1.0, 0.2), (True, True, True))
    Trainer(model, norm, [seq], [], TrainConfig(), Path("unused"))
    assert model.feedback_mask.tolist() == [1.0, 1.0, 0.0]
    with torch.no_grad():  # a trained-looking head: every input matters
        model.head.weight.normal_()
    model.eval()
    clip = torch.rand(1, 3, cfg.clip_frames, cfg.height, cfg.width) * 2 - 1
    valid = torch.ones(1, cfg.predicted_per_clip, dtype=torch.bool)
    prev = torch.zeros(1, cfg.predicted_per_clip, 3)
    with torch.no_grad():
        base, _ = model(clip, None, prev, valid)
        angle = prev.clone()
        angle[..., 2] = 3.0
        same, _ = model(clip, None, angle, valid)
        speed = prev.clone()
        speed[..., 0] = 3.0
        other, _ = model(clip, None, speed, valid)
    assert torch.equal(base, same)
    assert not torch.allclose(base, other)


def test_a_non_finite_recipe_is_refused_before_training() -> None:
    from invehicle.errors import ModelError

    for bad in ({"aux_weight": float("nan")}, {"clip_grad": float("nan")},
                {"lr": float("nan")}, {"lr": float("inf")}, {"weight_decay": -1.0}):
        with pytest.raises(ModelError):
            TrainConfig(**bad)


def test_training_stops_at_the_first_non_finite_loss(udacity_dir: Path, tmp_path: Path) -> None:
    """An lr of 1e30 blows the weights up within a step or two: the run stops there, and no
    NaN checkpoint is written."""
    from invehicle.errors import ModelError

    req = TrainRequest(data=[f"udacity:{udacity_dir}"], out=tmp_path / "run", model="pilotnet",
                       recipe=TrainConfig(epochs=2, lr=1e30, frame_batch=8, clip_grad=1e30),
                       val_fraction=0.3)
    with pytest.raises(ModelError, match="not finite|stopped before the weights are spoilt"):
        train(req)
    assert not (tmp_path / "run" / "best.pt").exists()


def test_train_refuses_a_folder_holding_an_earlier_run(udacity_dir: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "best.pt").write_bytes(b"an earlier best model")
    args = ["train", "--data", f"udacity:{udacity_dir}", "-o", str(out), "--model", "pilotnet",
            "--epochs", "1", "--frame-batch", "8", "--val-fraction", "0.3"]
    assert main(args) == 2
    assert "holds best.pt of an earlier run" in capsys.readouterr().err
    assert (out / "best.pt").read_bytes() == b"an earlier best model"
    (out / "log.csv").write_text("epoch\n99\n")
    assert main([*args, "--force"]) == 0  # starting over: replaced, and the old log is gone
    assert load_checkpoint(out / "best.pt").kind == "pilotnet"
    assert "99" not in (out / "log.csv").read_text().split()
