"""Data: the Udacity layout, drive folders (labels from can.log), splits, reductions, clips."""

from __future__ import annotations

import math
from pathlib import Path

import can
import numpy as np
import pytest

from invehicle.camera.calib import load_camera_calib
from invehicle.data.clips import (
    clip_streams,
    load_data,
    mirrored,
    salient_only,
    split_sequences,
    split_timeline,
    temporal_subsample,
)
from invehicle.data.drive import write_drive_toml
from invehicle.data.drives import align_causal
from invehicle.errors import DataError
from invehicle.model.preprocess import Preprocess
from invehicle.vehicle.profile import load_profile

from .helpers import random_sequence, tiny_config, write_udacity_dir

PRE = Preprocess(48, 32, 0.25)
T0 = 1_479_425_441_182_877_835


def _images(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (60, 80, 3), dtype=np.uint8) for _ in range(n)]


def test_udacity_layout_counts_bad_rows_and_splits_at_gaps(tmp_path: Path,
                                                         caplog: pytest.LogCaptureFixture):
    # 120 frames: one unreadable frame and one malformed row stay under the 1% refusal share
    ids = [T0 + k * 50_000_000 for k in range(120)]
    angles = [0.001 * k for k in range(120)]
    root = write_udacity_dir(tmp_path / "d", _images(120), ids, angles,
                             extra_rows=["notanumber,0.1", f"{T0 + 999 * 50_000_000},0.5"])
    (root / "frames" / f"{ids[10]}.jpg").write_bytes(b"not a jpeg")  # unreadable frame
    seqs = load_data(f"udacity:{root}", PRE)
    assert [len(s) for s in seqs] == [10, 109]          # split at the unreadable frame
    assert all(s.camera_only for s in seqs)
    assert np.isnan(seqs[0].labels[:, :2]).all()        # no speed/torque in this layout
    assert seqs[1].labels[0, 2] == pytest.approx(0.011)
    assert seqs[0].frames.shape == (10, 32, 48, 3)
    assert "rejected 1 malformed label rows" in caplog.text
    assert "1 rows without a frame file" in caplog.text
    assert "unreadable frame" in caplog.text


@pytest.mark.parametrize("damage, match", [
    ("two_unreadable_frames", "2 of 30 frames are unreadable or truncated"),
    ("truncated_jpeg", "1 of 30 frames are unreadable or truncated"),
    ("angle_1e308", "1 of 30 label rows are malformed or implausible"),
])
def test_damaged_data_sets_are_refused_above_one_percent(tmp_path: Path, damage: str,
                                                         match: str) -> None:
    """A truncated JPEG decodes (grey below the cut) and an angle of 1e308 is finite: both are
    counted as broken, and a data set with more than 1% broken is refused, not used."""
    ids = [T0 + k * 50_000_000 for k in range(30)]
    angles = ["1e308" if damage == "angle_1e308" and k == 3 else 0.01 * k for k in range(30)]
    root = write_udacity_dir(tmp_path / "d", _images(30), ids, [float(a) for a in angles])
    frames = sorted((root / "frames").glob("*.jpg"))
    if damage == "two_unreadable_frames":
        frames[3].write_bytes(b"not a jpeg")
        frames[20].write_bytes(b"")
    if damage == "truncated_jpeg":
        frames[5].write_bytes(frames[5].read_bytes()[:300])
    with pytest.raises(DataError, match=match):
        load_data(f"udacity:{root}", PRE)


@pytest.mark.parametrize("content, match", [
    (None, "label file not found"), ("a,b\n1,2\n", "frame_id,steering_angle"),
    ("frame_id,steering_angle\nx,y\n", "no valid label rows"),
])
def test_udacity_errors(tmp_path: Path, content: str | None, match: str) -> None:
    (tmp_path / "frames").mkdir()
    if content is not None:
        (tmp_path / "labels.csv").write_text(content)
    with pytest.raises(DataError, match=match):
        load_data(f"udacity:{tmp_path}", PRE)


def test_spec_errors(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="expected udacity:DIR or drive:DIR"):
        load_data(str(tmp_path), PRE)
    with pytest.raises(DataError, match="no folder matches"):
        load_data(f"drive:{tmp_path}/nothing*", PRE)


def test_split_is_contiguous_in_time() -> None:
    seq = random_sequence(3930, tiny_config())
    train, val = split_sequences([seq], 0.45)
    assert len(train[0]) == 2161 and len(val[0]) == 1769        # HMB_3: first 55% / rest
    assert train[0].times_ns[-1] < val[0].times_ns[0]
    train, val = split_sequences([seq], 0.1, chunks=4)
    assert len(train) == len(val) == 4
    spans = sorted((s.times_ns[0], s.times_ns[-1]) for s in train + val)
    assert all(a[1] < b[0] for a, b in zip(spans, spans[1:], strict=False))  # disjoint
    assert sum(len(s) for s in train + val) == 3930


def test_timeline_split_makes_three_blocks_of_time_across_sequences() -> None:
    # two sequences with a gap between them: the cuts fall on the whole timeline, so the
    # second sequence's frames are all later than the first's, and the test part is one block
    first = random_sequence(600, tiny_config(), seed=1)
    second = random_sequence(400, tiny_config(), seed=2)
    second = type(second)(second.name, second.frames, second.labels,
                          second.times_ns + 100 * 10**9, second.camera_only)
    train, val, test = split_timeline([second, first], (0.55, 0.225, 0.225),
                                      ("", ":val", ":test"))
    counts = [sum(len(s) for s in part) for part in (train, val, test)]
    assert counts == [550, 225, 225] and sum(counts) == 1000
    assert [s.name for s in train] == ["random1"]
    assert [s.name for s in val] == ["random1:val", "random2:val"]   # straddles the gap
    assert [s.name for s in test] == ["random2:test"]
    ends = [(min(s.times_ns[0] for s in part), max(s.times_ns[-1] for s in part))
            for part in (train, val, test)]
    assert ends[0][1] < ends[1][0] and ends[1][1] < ends[2][0]    # disjoint, in time order
    seen = np.concatenate([s.times_ns for part in (train, val, test) for s in part])
    assert len(np.unique(seen)) == 1000                             # nothing lost or repeated
    for bad in ((0.5, 0.4), (0.0, 0.5, 0.5), (0.6, 0.3, 0.2), (1.1, -0.05, -0.05)):
        with pytest.raises(DataError, match="timeline split"):
            split_timeline([first], bad, ("",) * len(bad))


def test_a_three_part_request_never_trains_or_selects_on_its_test_part(monkeypatch) -> None:
    import invehicle.train.session as session

    seq = random_sequence(400, tiny_config(), seed=3)
    model = type("M", (), {"config": tiny_config()})()
    monkeypatch.setattr(session, "cached_data", lambda specs, pre: [seq])  # no files read
    monkeypatch.setattr(session, "preprocess_of", lambda m: PRE)
    req = session.TrainRequest(data=["x"], out=Path("unused"), val_fraction=0.25,
                               test_fraction=0.25)
    train, val = session.load_split(req, model)
    test = session.load_test_part(req, model)
    assert [len(s) for s in train] == [200] and [len(s) for s in val] == [100]
    assert [len(s) for s in test] == [100]
    assert test[0].times_ns[0] > val[0].times_ns[-1] > train[0].times_ns[-1]
    assert "the test part never used" in session.split_description(req)
    with pytest.raises(DataError, match="needs a validation fraction"):
        session.load_split(session.TrainRequest(data=["x"], out=Path("u"), val_fraction=0.5,
                                                test_fraction=0.5), model)
    with pytest.raises(DataError, match="no test part"):
        session.load_test_part(session.TrainRequest(data=["x"], out=Path("u")), model)


def test_reductions_and_mirroring() -> None:
    seq = random_sequence(100, tiny_config())
    assert len(temporal_subsample([seq], 4)[0]) == 25
    labels = seq.labels.copy()
    labels[:, 2] = 0.0
    labels[40:45, 2] = 0.5
    salient = salient_only([type(seq)(seq.name, seq.frames, labels, seq.times_ns)], 0.2, 5, 8)
    assert len(salient) == 1 and len(salient[0]) == 15          # 40..44 and 5 on each side
    m = mirrored(seq)
    assert np.array_equal(m.frames[3], seq.frames[3][:, ::-1])
    assert np.allclose(m.labels[:, 1:], -seq.labels[:, 1:]) and np.allclose(
        m.labels[:, 0], seq.labels[:, 0])


def test_clip_streams_tile_the_predicted_frames() -> None:
    cfg = tiny_config()
    seqs = [random_sequence(200, cfg, seed=1), random_sequence(130, cfg, seed=2)]
    for i, seq in enumerate(seqs):
        seq.labels[:, 0] = 1000 * i + np.arange(len(seq))   # speed column = frame identity
    r, t, p = cfg.receptive_frames, cfg.clip_frames, cfg.predicted_per_clip
    seen: list[set] = [set(), set()]
    last_start: dict[int, int] = {}
    for batch in clip_streams(seqs, t, r, 2, 4, np.random.default_rng(0)):
        assert batch.frames.shape == (2, t, cfg.height, cfg.width, 3)
        for b in range(2):
            which, start = divmod(int(batch.labels[b, 0, 0]), 1000)
            assert np.array_equal(batch.frames[b], seqs[which].frames[start:start + t])
            if not batch.reset[b]:   # a continued stream moves on by exactly P frames
                assert start == last_start[b] + p
            last_start[b] = start
            predicted = set(range(start + r - 1, start + t))
            assert not predicted & seen[which]                   # no frame predicted twice
            seen[which] |= predicted
    assert len(seen[0]) > 100 and len(seen[1]) > 50


def test_align_causal_latest_value_at_or_before() -> None:
    t = np.array([1.00, 1.01, 1.02, 2.00])
    v = np.array([10.0, 11.0, 12.0, 20.0])
    q = np.array([0.99, 1.00, 1.015, 1.2, 1.9, 2.0])
    out = align_causal(t, v, q, max_age_s=0.25)
    assert out[1:4].tolist() == [10.0, 11.0, 12.0]
    assert math.isnan(out[0]) and math.isnan(out[4])            # before any value; stale
    assert out[5] == 20.0


def _write_drive(root: Path, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """A drive with real dbw CAN frames (CRC + counter by the project's encoder)."""
    from invehicle.bus.codec import FrameEncoder

    profile = load_profile("dbw")
    enc = FrameEncoder(profile.codec(), channel="can0")
    t0 = 1_767_229_200.0
    frame_t = t0 + 0.05 * np.arange(n_frames) + 0.003
    can_t = t0 + 0.01 * np.arange(n_frames * 5)
    angle_deg = 20.0 * np.sin(can_t - t0)
    with can.Logger(str(root / "can.log")) as log:
        for k, t in enumerate(can_t):
            log(enc.frame("SteerReport1", {
                "ANGLE": round(angle_deg[k], 1), "TORQUE": 0.5, "CMD_TYPE": 0,
                "LIMITING_VALUE": 0, "LIMITING_RATE": 0, "EXTERNAL_CONTROL": 0,
                "OVERRIDE_ACTIVE": 0, "OVERRIDE_OTHER": 0, "OVERRIDE_LATCHED": 0, "READY": 1,
                "ENABLED": 0, "FAULT": 0, "TIMEOUT": 0, "BAD_CRC": 0, "BAD_RC": 0}, t))
            if k % 2 == 0:
                log(enc.frame("VehicleVelocity", {"VEH_VEL_BRK": 36.0, "VEH_VEL_PRPL": 36.0,
                                                  "DIR_SRC": 1}, t + 0.001))
    (root / "frames").mkdir()
    for t, image in zip(frame_t, _images(n_frames), strict=True):
        import cv2
        cv2.imwrite(str(root / "frames" / f"{int(round(t * 1e9))}.jpg"), image)
    write_drive_toml(root, vehicle="dbw", calib=load_camera_calib(), source="test")
    return frame_t, np.round(angle_deg, 1)


def test_drive_labels_come_from_can_log(tmp_path: Path) -> None:
    frame_t, angle_deg = _write_drive(tmp_path, 20)
    seqs = load_data(str(tmp_path), PRE)   # recognised by its drive.toml
    assert len(seqs) == 1 and not seqs[0].camera_only
    labels = seqs[0].labels
    assert labels[:, 0] == pytest.approx(10.0)           # 36 km/h in m/s
    assert labels[:, 1] == pytest.approx(0.5)
    # frame k at t0 + 0.05k + 0.003: the latest SteerReport1 is the one at t0 + 0.05k
    expected = np.radians(angle_deg[::5][:20])
    np.testing.assert_allclose(labels[:, 2], expected, atol=1e-9)
