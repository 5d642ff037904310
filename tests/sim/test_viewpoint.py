"""Recovery viewpoints (`sim generate --view-offset`): the displaced path is bounded and smooth,
the camera heads along it, only the frames and the expert's labels move, and the labels are
the expert's correction for the displaced pose."""

from __future__ import annotations

import math

import numpy as np
import pytest

from invehicle.camera.calib import load_camera_calib
from invehicle.cli import main
from invehicle.errors import ConfigError
from invehicle.sim.expert import Expert, read_expert_labels
from invehicle.sim.generate import generate_drive
from invehicle.sim.viewpoint import MAX_VIEW_OFFSET_M, ViewWander
from invehicle.sim.world import Truth, World

SEED, MINUTES, PEAK = 5, 0.25, 0.7


def test_offset_is_bounded_smooth_and_the_heading_follows_the_path():
    wander = ViewWander(SEED, PEAK)
    s = np.arange(0.0, 5000.0, 0.5)
    d, psi = np.array([wander.at(v) for v in s]).T
    assert np.abs(d).max() <= PEAK + 1e-9
    assert np.abs(d).max() > 0.5 * PEAK  # it does wander, not stay near the path
    assert d.std() > 0.2 * PEAK
    slope = np.gradient(d, s)
    np.testing.assert_allclose(np.tan(psi), slope, atol=2e-4)  # heading along the path
    assert np.degrees(np.abs(psi)).max() < 5.0  # a drift, not a swerve
    # seeded: the same seed, the same path; another seed, another
    assert ViewWander(SEED, PEAK).at(123.4) == wander.at(123.4)
    assert ViewWander(SEED + 1, PEAK).at(123.4) != wander.at(123.4)


def test_displaced_truth_is_moved_sideways_by_the_offset():
    wander = ViewWander(SEED, PEAK)
    truth = Truth(1.0, 10.0, -3.0, 0.4, 20.0, 5.0, 321.0, 0.1, 0.0, 0.2)
    moved = wander.truth(truth)
    d, psi = wander.at(truth.s)
    # perpendicular to the heading, to the left for d > 0
    dx, dy = moved.x - truth.x, moved.y - truth.y
    assert math.hypot(dx, dy) == pytest.approx(abs(d))
    assert dx * math.cos(truth.yaw) + dy * math.sin(truth.yaw) == pytest.approx(0.0, abs=1e-12)
    assert -dx * math.sin(truth.yaw) + dy * math.cos(truth.yaw) == pytest.approx(d)
    assert moved.yaw == pytest.approx(truth.yaw + psi)
    assert (moved.s, moved.speed, moved.wheel_deg, moved.t) == (truth.s, truth.speed,
                                                                truth.wheel_deg, truth.t)


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    base = tmp_path_factory.mktemp("views")
    calib = load_camera_calib().scaled(160, 120)
    for name, offset in (("plain", None), ("views", PEAK)):
        generate_drive(base / name, minutes=MINUTES, seed=SEED, calib=calib, progress=False,
                       labels=("expert",), view_offset_m=offset)
    return base / "plain", base / "views"


def test_only_frames_and_labels_move(pair):
    plain, views = pair
    for name in ("can.log", "pose.csv"):  # what the car measured and did: untouched
        assert (plain / name).read_bytes() == (views / name).read_bytes()
    a, b = sorted((plain / "frames").iterdir()), sorted((views / "frames").iterdir())
    assert [p.name for p in a] == [p.name for p in b]
    differ = sum(pa.read_bytes() != pb.read_bytes() for pa, pb in zip(a, b, strict=True))
    assert differ > 0.9 * len(a)
    la, lb = read_expert_labels(plain), read_expert_labels(views)
    assert la.times_ns.tolist() == lb.times_ns.tolist()
    np.testing.assert_array_equal(la.wheel_deg, lb.wheel_deg)  # the human's, as driven
    assert "view_offset_m = 0.7" in (views / "drive.toml").read_text()


def test_labels_are_the_experts_correction_for_the_displaced_pose(pair):
    plain, views = pair
    labels = read_expert_labels(views)
    pose = np.loadtxt(views / "pose.csv", delimiter=",", skiprows=1)
    expert, wander = Expert(World(SEED, MINUTES * 60.0)), ViewWander(SEED, PEAK)
    offsets, corrections = [], []
    plain_deg = read_expert_labels(plain).expert_deg
    for k in range(0, len(labels), 5):
        row = pose[np.argmin(np.abs(pose[:, 0] - labels.times_ns[k] / 1e9))]
        truth = Truth(0.0, row[1], row[2], row[3], row[4], row[5], row[9], row[6], row[7],
                      row[8])
        assert labels.expert_deg[k] == pytest.approx(expert.angle_deg(wander.truth(truth)),
                                                     abs=0.05)
        offsets.append(wander.at(truth.s))
        corrections.append(labels.expert_deg[k] - plain_deg[k])
    # the correction is (nearly) linear in the displacement and the heading change, and turns
    # back in both: displaced or heading to the left (> 0), the expert steers more right
    design = np.column_stack([np.array(offsets), np.ones(len(offsets))])
    coef, *_ = np.linalg.lstsq(design, corrections, rcond=None)
    residual = np.asarray(corrections) - design @ coef
    assert coef[0] < 0 and coef[1] < 0
    assert 1.0 - residual.var() / np.var(corrections) > 0.9


def test_refusals_are_one_line_config_errors(tmp_path):
    calib = load_camera_calib().scaled(64, 48)
    with pytest.raises(ConfigError, match="needs --labels expert"):
        generate_drive(tmp_path / "a", minutes=0.02, seed=1, calib=calib, progress=False,
                       view_offset_m=0.5)
    for bad in (0.0, -0.2, MAX_VIEW_OFFSET_M + 0.1, math.nan):
        with pytest.raises(ConfigError, match="--view-offset"):
            generate_drive(tmp_path / "b", minutes=0.02, seed=1, calib=calib, progress=False,
                           labels=("expert",), view_offset_m=bad)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_command_line(tmp_path, capsys):
    out = tmp_path / "drive"
    assert main(["sim", "generate", "-o", str(out), "--minutes", "0.02", "--seed", "3",
                 "--size", "64x48", "-q", "--labels", "expert", "--view-offset", "0.5"]) == 0
    assert len(read_expert_labels(out)) == 24
    with pytest.raises(SystemExit) as exc:
        main(["sim", "generate", "-o", str(tmp_path / "x"), "--minutes", "0.02", "--seed", "3",
              "--labels", "expert", "--view-offset", "-1"])
    assert exc.value.code == 2
    assert "--view-offset" in capsys.readouterr().err
