"""`invehicle sim generate`: the drive format, determinism, and a clean can.log."""

from __future__ import annotations

import csv
import hashlib
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from invehicle.bus.logio import LogReader
from invehicle.camera.calib import load_camera_calib
from invehicle.data.drive import open_drive
from invehicle.sim.generate import epoch_base, generate_drive

MINUTES = 0.15  # 9 s: 180 frames, 900 SteerReport1
SIZE = (320, 240)


def _hashes(root: Path) -> dict[str, str]:
    files = {"can.log": root / "can.log", "pose.csv": root / "pose.csv"}
    files.update({f"frames/{p.name}": p for p in sorted((root / "frames").glob("*.jpg"))})
    return {name: hashlib.sha256(path.read_bytes()).hexdigest() for name, path in files.items()}


@pytest.fixture(scope="module")
def drives(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("gen")
    calib = load_camera_calib().scaled(*SIZE)
    out = {}
    for name, seed in (("a", 11), ("b", 11), ("c", 12)):
        generate_drive(base / name, minutes=MINUTES, seed=seed, calib=calib, progress=False,
                       command="pytest")
        out[name] = base / name
    return out


def test_same_seed_same_bytes(drives):
    a, b = _hashes(drives["a"]), _hashes(drives["b"])
    assert len(a) == 2 + 180
    assert a == b


def test_other_seed_other_drive(drives):
    a, c = _hashes(drives["a"]), _hashes(drives["c"])
    assert a["can.log"] != c["can.log"]
    assert not set(a.values()) & set(c.values())


@pytest.mark.slow
def test_workers_render_the_same_bytes(drives, tmp_path):
    calib = load_camera_calib().scaled(*SIZE)
    generate_drive(tmp_path / "p", minutes=MINUTES, seed=11, calib=calib, jobs=2,
                   progress=False)
    assert _hashes(tmp_path / "p") == _hashes(drives["a"])


def test_drive_format_and_frames(drives):
    drive = open_drive(drives["a"])
    assert drive.vehicle == "dbw" and drive.source == "sim"
    assert (drive.calib.width, drive.calib.height) == SIZE
    assert drive.clock_offset_s == 0.0
    sim = drive.info["sim"]
    assert sim["seed"] == 11 and sim["frames"] == 180 and "lane_width_m" in sim
    assert drive.info["provenance"]["seed"] == 11
    times = drive.frame_times_ns()
    assert len(times) == 180
    gaps = np.diff(times) / 1e6
    assert np.all(np.abs(gaps - 50.0) < 0.5)  # 20 FPS, capture jitter well under a ms
    assert abs(times[0] / 1e9 - epoch_base(11)) < 0.1
    for t in times[::45]:
        image = cv2.imread(str(drive.frame_path(t)))
        assert image is not None and image.shape == (SIZE[1], SIZE[0], 3)
    for name in ("contact_sheet.png", "map.png"):
        assert cv2.imread(str(drives["a"] / name)) is not None


def test_can_log_rates_jitter_and_order(drives):
    frames = list(LogReader(drives["a"] / "can.log"))
    t = np.array([m.timestamp for m in frames])
    assert np.all(np.diff(t) >= 0)  # time order in the file
    by_id = {i: np.array([m.timestamp for m in frames if m.arbitration_id == i])
             for i in (0x100, 0x107)}
    assert len(by_id[0x100]) == 900 and len(by_id[0x107]) == 450
    for fid, period in ((0x100, 0.010), (0x107, 0.020)):
        gaps = np.diff(by_id[fid])
        assert np.median(gaps) == pytest.approx(period, abs=2e-4)
        assert gaps.std() > 5e-5  # jitter is there
        assert gaps.min() > period / 3
    assert {str(m.channel) for m in frames} == {"can0"}
    times = open_drive(drives["a"]).frame_times_ns()
    assert abs(times[0] / 1e9 - t[0]) < 0.02  # camera and CAN on one clock


def test_invehicle_decode_accepts_every_frame(drives, tmp_path):
    stats = tmp_path / "stats.json"
    result = subprocess.run(
        [sys.executable, "-m", "invehicle.cli", "decode", str(drives["a"] / "can.log"),
         "--vehicle", "dbw", "--stats", str(stats), "-o", str(tmp_path / "out.jsonl")],
        capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    summary = json.loads(stats.read_text())
    assert summary["rejected"] == {} and summary["anomalies"] == {}
    assert summary["accepted"] == 1350
    assert summary["updates"] == {"angle": 900, "speed": 450, "torque": 900}


def test_pose_track_agrees_with_the_can_log(drives):
    with open(drives["a"] / "pose.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 900
    angle = np.array([float(r["wheel_deg"]) for r in rows])
    speed = np.array([float(r["speed_ms"]) for r in rows])
    assert np.abs(np.array([float(r["offset_m"]) for r in rows])).max() < 1.0
    frames = [m for m in LogReader(drives["a"] / "can.log") if m.arbitration_id == 0x100]
    raw = np.array([int.from_bytes(bytes(m.data[0:2]), "little") & 0x3FFF for m in frames])
    logged = np.where(raw >= 0x2000, raw - 0x4000, raw) * 0.1
    assert np.abs(logged - angle).max() < 0.3  # 0.1 deg resolution plus sensor noise
    assert 5.0 < speed.mean() < 31.0


def test_refuses_to_overwrite(drives):
    from invehicle.errors import DataError

    with pytest.raises(DataError, match="not empty"):
        generate_drive(drives["a"], minutes=0.1, seed=1, calib=load_camera_calib(),
                       progress=False)
