"""The lock-step closed-loop evaluator (`invehicle sim drive`): scores, determinism, recorded
drives with expert labels, the CLI's one-line errors, and agreement with the bus loop."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from invehicle.cli import main
from invehicle.sim.expert import read_expert_labels
from invehicle.sim.lockstep import LockstepConfig, run_lockstep
from invehicle.sim.sweep import aggregate, parse_seeds, run_seeds, table_lines

REPO = Path(__file__).resolve().parents[2]
MODEL = REPO / "models" / "deep_steering_sim.pt"
needs_model = pytest.mark.skipif(not MODEL.is_file(), reason="models/deep_steering_sim.pt absent")


def _without_timing(result: dict) -> dict:
    return {k: v for k, v in result.items() if k != "timing"}


def test_reference_controller_drives_a_short_seed_with_full_autonomy():
    r = run_lockstep(LockstepConfig(seed=1000, duration_s=30.0, controller="reference"))
    assert r["interventions"] == 0 and r["autonomy_pct"] == 100.0, r["intervention_times_s"]
    assert r["lateral_offset_m"]["p95_abs"] < 0.3
    assert r["scored_distance_m"] > 300 and r["interventions_per_10km"] == 0.0
    assert r["km_per_intervention"] is None  # no intervention: no distance between them
    # every command went through the kit's rules and every report through the reader's
    assert r["bad_crc"] == r["bad_rc"] == r["timeouts"] == 0
    assert r["kit"]["valid"] >= 1490  # 50 Hz for 30 s
    assert r["runtime"]["reader"]["rejected"] == {} and r["runtime"]["e2e_rejections"] == 0
    assert r["runtime"]["frames"]["predictions"] == 600  # 20 FPS through the runtime path
    assert r["runtime"]["engaged_pct"] > 95


def test_zigzag_controller_gets_interventions():
    r = run_lockstep(LockstepConfig(seed=1000, duration_s=20.0, controller="zigzag"))
    assert r["interventions"] >= 2, r
    assert r["interventions_by_reason"].get("off_centre", 0) == r["interventions"]
    assert r["autonomy_pct"] < 50
    assert r["lateral_offset_m"]["max_abs"] > 0.9


@needs_model
def test_same_seed_and_checkpoint_give_identical_results():
    cfg = LockstepConfig(seed=1001, duration_s=4.0, checkpoint=str(MODEL))
    first, second = run_lockstep(cfg), run_lockstep(cfg)
    assert first["runtime"]["frames"]["predictions"] > 50  # the model did drive
    assert _without_timing(first) == _without_timing(second)


@needs_model
def test_recorded_drive_loads_with_the_drive_loader_and_has_expert_labels(tmp_path):
    from invehicle.data.drive import open_drive
    from invehicle.data.drives import load_drive
    from invehicle.model.preprocess import Preprocess
    from invehicle.vehicle.profile import load_profile
    from invehicle.vehicle.stream import StateStream, decode_log

    root = tmp_path / "drive"
    cfg = LockstepConfig(seed=1002, duration_s=4.0, checkpoint=str(MODEL), beta=0.5,
                         beta_window_s=0.5, record=str(root))
    result = run_lockstep(cfg)
    drive = open_drive(root)
    assert drive.vehicle == "dbw" and drive.info["provenance"]["beta"] == 0.5
    times = np.asarray(drive.frame_times_ns())
    assert len(times) == 80  # 4 s at 20 FPS
    labels = read_expert_labels(root)
    assert np.array_equal(labels.times_ns, times)
    assert np.isfinite(labels.expert_deg).all()
    assert {"model", "expert"} <= set(labels.policy)  # beta mixed the expert in
    assert result["lockstep"]["expert_frames"] == labels.policy.count("expert")
    seqs = load_drive(root, Preprocess(64, 32))
    # the first frame is captured before the first SteerReport1 (causal labels: none yet)
    assert sum(len(s) for s in seqs) == 80 and np.isfinite(seqs[0].labels[1:, 2]).all()
    stream = StateStream(load_profile("dbw"))
    for _ in decode_log(drive.can_log, stream):
        pass
    stats = stream.stats()
    assert stats["rejected"] == {} and stats["accepted"] > 4 * 150  # reports and commands
    assert (root / "pose.csv").read_text().count("\n") == 401  # header + 100 Hz


def test_generate_writes_expert_labels_beside_the_humans_angle(tmp_path):
    from invehicle.camera.calib import load_camera_calib
    from invehicle.sim.expert import Expert
    from invehicle.sim.generate import generate_drive
    from invehicle.sim.world import Truth, World

    root = tmp_path / "drive"
    generate_drive(root, minutes=0.1, seed=5, calib=load_camera_calib().scaled(160, 120),
                   progress=False, labels=("expert",))
    labels = read_expert_labels(root)
    frames = sorted(int(p.stem) for p in (root / "frames").glob("*.jpg"))
    assert labels.times_ns.tolist() == frames and set(labels.policy) == {"human"}
    assert not labels.engaged.any()
    # each label is the reference controller's command for the ground truth at that frame's
    # capture time: recompute it from the pose.csv row nearest each capture
    pose = np.loadtxt(root / "pose.csv", delimiter=",", skiprows=1)
    expert = Expert(World(5, 6.0))
    for capture_ns, label in zip(labels.times_ns[::7], labels.expert_deg[::7], strict=True):
        row = pose[np.argmin(np.abs(pose[:, 0] - capture_ns / 1e9))]
        truth = Truth(0.0, row[1], row[2], row[3], row[4], row[5], row[9], row[6], row[7], row[8])
        assert label == pytest.approx(expert.angle_deg(truth), abs=0.05)
    # beside the human's angle, which wanders around it
    assert np.abs(labels.expert_deg - labels.wheel_deg).mean() < 6.0


def test_generate_command_line_takes_labels_expert(tmp_path):
    out = tmp_path / "drive"
    code = main(["sim", "generate", "-o", str(out), "--minutes", "0.02", "--seed", "3",
                 "--size", "64x48", "-q", "--labels", "expert"])
    assert code == 0
    assert len(read_expert_labels(out)) == len(list((out / "frames").glob("*.jpg"))) == 24


def test_seed_lists_table_and_fan_out(tmp_path):
    assert parse_seeds("1000-1002,7,1001") == [1000, 1001, 1002, 7]
    base = LockstepConfig(seed=0, duration_s=3.0, controller="reference")
    runs = run_seeds(base, [1003, 1004], jobs=2, out=tmp_path, plots=True, progress=False)
    alone = run_lockstep(LockstepConfig(seed=1004, duration_s=3.0, controller="reference"))
    # a worker process gives what this process gives (only the run folder option differs)
    assert _without_timing(runs[1]) | {"plots": None} == _without_timing(alone) | {"plots": None}
    assert [r["seed"] for r in runs] == [1003, 1004]
    assert (tmp_path / "seed_1003" / "road.png").is_file()
    assert (tmp_path / "seed_1004" / "angles.png").is_file()
    lines = table_lines(runs, aggregate(runs))
    assert lines[-1].split()[:2] == ["all", "100.0%"]


def _cli(*args: str) -> tuple[int, str]:
    """Run the CLI in this process; (exit status, stderr) - argparse errors exit too."""
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            code = main(["sim", "drive", *args])
        except SystemExit as exc:
            code = int(exc.code or 0)
    return code, err.getvalue()


@pytest.mark.parametrize("args, words", [
    ([], "one of the arguments --checkpoint --controller is required"),
    (["--controller", "reference", "--checkpoint", "x.pt"], "not allowed with"),
    (["--controller", "sideways"], "invalid choice"),
    (["--controller", "reference", "--seeds", "10-5"], "not a range"),
    (["--controller", "reference", "--seeds", "a,b"], "expected seeds like"),
    (["--controller", "reference", "--duration", "0"], "positive"),
    (["--controller", "reference", "--jobs", "0"], "at least 1"),
    (["--controller", "reference", "--beta", "1.5"], "at most 1"),
    (["--controller", "reference", "--beta", "0.5"], "needs --checkpoint"),
    (["--controller", "reference", "--model-latency", "80"], "at most 45"),
    (["--controller", "reference", "--plots"], "--plots needs -o"),
    (["--checkpoint", "no/such/model.pt"], "checkpoint not found"),
    (["--controller", "reference", "--safety", "no/such.toml"], "not found"),
])
def test_bad_inputs_are_one_line_errors(args, words):
    code, err = _cli(*args)
    assert code == 2, err
    assert words in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_output_folders_are_not_overwritten(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "old.json").write_text("{}")
    code, err = _cli("--controller", "reference", "-o", str(tmp_path / "out"), "-q",
                     "--duration", "1")
    assert code == 2 and "not empty" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "x").write_text("x")
    code, err = _cli("--controller", "reference", "--record", str(tmp_path / "rec"), "-q")
    assert code == 2 and "--record" in err and "not empty" in err


def test_command_line_writes_results_json(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["sim", "drive", "--controller", "reference", "--seeds", "1005",
                 "--duration", "2", "-o", str(out), "-q"]) == 0
    table = capsys.readouterr().out
    assert "1005" in table and "100.0%" in table
    data = json.loads((out / "results.json").read_text())
    assert data["seeds"] == [1005] and data["aggregate"]["mean_autonomy_pct"] == 100.0
    # --force replaces the files of an existing -o folder
    assert main(["sim", "drive", "--controller", "reference", "--seeds", "1005",
                 "--duration", "2", "-o", str(out), "-q", "--force"]) == 0


# -- agreement with the bus loop --------------------------------------------------------------
# One 60 s `invehicle demo` (plant and runtime as processes over a host-local udp_multicast
# bus, in real time) against the lock-step evaluator on the same seed and model. The bus loop
# is not repeatable: the phase of the camera and command grids, scheduling and the machine's
# load move it, and the same model on the same seed scored 59.4 / 59.5 / 49.3% in three runs
# (docs/results.md): one intervention either way, about 10 points of autonomy per 60 s run.
# The lock-step run is one fixed draw of that spread, so the two may differ by the demo's own
# spread on each side: at most 2 interventions (about 20 points). Lateral offsets while
# engaged are averages over thousands of ticks and move less: the demo's mean |offset| was
# 0.30-0.34 m over seeds 1000-1002; 0.12 m on the mean and 0.3 m on the p95 is about that
# spread plus one intervention's worth of drift.
AGREE_INTERVENTIONS = 2
AGREE_MEAN_M = 0.12
AGREE_P95_M = 0.3


@pytest.mark.slow
@pytest.mark.hil
@needs_model
def test_lockstep_agrees_with_the_bus_loop_demo(tmp_path):
    seed = 1000
    demo = subprocess.run([sys.executable, "-m", "invehicle.cli", "demo", "--seed", str(seed),
                           "--checkpoint", str(MODEL), "--out", str(tmp_path / "demo")],
                          capture_output=True, text=True, timeout=400)
    assert demo.returncode == 0, demo.stderr[-2000:]
    bus = json.loads((tmp_path / "demo" / "demo_summary.json").read_text())
    lock = run_lockstep(LockstepConfig(seed=seed, duration_s=60.0, checkpoint=str(MODEL)))
    detail = (f"bus {bus['interventions']} interventions {bus['autonomy_pct']}% "
              f"{bus['lateral_offset_m']}; lock-step {lock['interventions']} "
              f"{lock['autonomy_pct']}% {lock['lateral_offset_m']}")
    assert abs(bus["interventions"] - lock["interventions"]) <= AGREE_INTERVENTIONS, detail
    assert math.isclose(bus["lateral_offset_m"]["mean_abs"], lock["lateral_offset_m"]["mean_abs"],
                        abs_tol=AGREE_MEAN_M), detail
    assert math.isclose(bus["lateral_offset_m"]["p95_abs"], lock["lateral_offset_m"]["p95_abs"],
                        abs_tol=AGREE_P95_M), detail
