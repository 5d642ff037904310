"""Frame/state alignment: causal live mode, smoothed offline mode, bad frames counted."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from invehicle.camera.calib import load_camera_calib
from invehicle.camera.frame import Frame
from invehicle.errors import ConfigError
from invehicle.sync import FrameStateAligner, OfflineTrack, SyncMode
from invehicle.vehicle.fields import FieldUpdate
from invehicle.vehicle.state import StateEstimator

DEG = math.pi / 180
T0 = 1_700_000_000.0  # CAN clock: Unix-epoch seconds, like a live bus
IMAGE = np.zeros((4, 4, 3), np.uint8)


def truth(t: float) -> float:
    return 20 * DEG * math.sin(2 * math.pi * 0.5 * (t - T0))


def can_samples(seconds: float, seed: int = 1) -> list[FieldUpdate]:
    rng = np.random.default_rng(seed)
    out, t = [], T0
    while t < T0 + seconds:
        t += 0.01 + rng.uniform(-0.002, 0.002)
        out.append(FieldUpdate(t, "angle", truth(t) + rng.normal(0, 0.2 * DEG), "SteerReport1",
                               None))
        out.append(FieldUpdate(t, "speed", 15.0 + rng.normal(0, 0.1), "VehicleVelocity", None))
    return out


def frame_at(t: float, seq: int = 0) -> Frame:
    return Frame(round(t * 1e9), IMAGE, seq=seq, source="test")


def fed(samples: list[FieldUpdate], until: float = math.inf) -> StateEstimator:
    est = StateEstimator()
    for s in samples:
        if s.t <= until:
            est.update(s)
    return est


def test_live_mode_is_causal_with_the_clock_offset() -> None:
    samples = can_samples(3.0)
    est = fed(samples)  # the estimator has already seen everything up to T0 + 3 s
    aligner = FrameStateAligner(est, offset_s=0.25, max_late_s=2.0, clock=lambda: T0 + 3.0)
    capture = T0 + 1.2037  # camera clock; CAN time is 0.25 s later
    aligned = aligner.align(frame_at(capture))
    assert aligned.t == pytest.approx(capture + 0.25, abs=1e-9)
    only_past = fed(samples, until=aligned.t).state_at(aligned.t)
    assert aligned.state == only_past  # identical to never having seen the later samples
    assert aligned.latency_s == pytest.approx(3.0 - 1.2037 - 0.25, abs=1e-6)
    assert aligner.stats() == {"aligned": 1}


def test_live_mode_predicts_forward_without_waiting(monkeypatch) -> None:
    samples = can_samples(1.0)
    est = fed(samples)
    last = est.time
    aligner = FrameStateAligner(est, offset_s=0.0)
    t_frame = last + 0.04  # the newest CAN sample is 40 ms older than the frame

    def no_waiting(*_args, **_kwargs):
        raise AssertionError("the live aligner waited")
    # "without waiting" checked as such, not on the wall clock: every way to wait raises
    for owner, name in ((time, "sleep"), (threading.Event, "wait"), (threading.Condition, "wait"),
                        (threading.Condition, "wait_for")):
        monkeypatch.setattr(owner, name, no_waiting)
    aligned = aligner.align(frame_at(t_frame), now=t_frame + 0.01)
    monkeypatch.undo()
    s = aligned.state
    assert s.t == pytest.approx(t_frame) and s.age["angle"] == pytest.approx(0.04, abs=1e-6)
    at_last = est.state_at(last)
    assert s.std["angle"] > at_last.std["angle"]
    # ns timestamps near 1.7e18 carry ~0.2 us of float error in seconds: hence 1e-6 rad
    assert s.angle == pytest.approx(at_last.angle + 0.04 * at_last.angle_rate, abs=1e-6)


def test_late_duplicate_out_of_order_are_dropped_and_counted() -> None:
    est = fed(can_samples(1.0))
    aligner = FrameStateAligner(est, offset_s=0.0, max_late_s=0.2)
    base = T0 + 0.5
    assert aligner.align(frame_at(base), now=base + 0.01) is not None
    assert aligner.align(frame_at(base), now=base + 0.02) is None  # duplicate
    assert aligner.align(frame_at(base - 0.05), now=base + 0.02) is None  # out of order
    assert aligner.align(frame_at(base + 0.05), now=base + 0.3) is None  # 250 ms late
    assert aligner.align(frame_at(base + 0.10), now=base + 0.11).state is not None
    assert aligner.stats() == {"aligned": 2, "duplicate": 1, "late": 1, "out_of_order": 1}


def test_frames_before_any_state_pass_without_state() -> None:
    aligner = FrameStateAligner(StateEstimator(), offset_s=0.0)
    aligned = aligner.align(frame_at(T0), now=T0 + 0.01)
    assert aligned.state is None and aligner.stats() == {"aligned": 1, "no_state": 1}


def test_offline_smoothing_beats_the_causal_filter_and_ignores_lateness() -> None:
    samples = can_samples(6.0, seed=4)
    track = OfflineTrack.from_updates(samples)
    est = fed(samples)  # the default history is 2 s: query live states while feeding instead
    live_errors, offline_errors = [], []
    live = StateEstimator()
    frames = [T0 + 1.0 + 0.05 * k + 0.003 for k in range(90)]
    pending = list(frames)
    for s in samples:
        while pending and pending[0] < s.t:
            t = pending.pop(0)
            live_errors.append(live.state_at(t).angle - truth(t))
        live.update(s)
    offline = FrameStateAligner(track, mode="offline", offset_s=0.0, clock=lambda: 1e12)
    for k, t in enumerate(frames):
        aligned = offline.align(frame_at(t, k))
        assert aligned.latency_s is None
        offline_errors.append(aligned.state.angle - truth(t))
    rms = [float(np.sqrt(np.mean(np.square(e)))) for e in (live_errors, offline_errors)]
    assert len(live_errors) == len(offline_errors) == 90
    assert rms[1] < 0.2 * DEG  # below the 0.2 deg noise of each sample
    assert rms[1] < 0.7 * rms[0]  # and clearly better than the causal estimate
    assert offline.stats() == {"aligned": 90}
    assert track.state_at(T0 - 1.0) is None
    assert est.state_at(T0 + 5.0).speed == pytest.approx(track.state_at(T0 + 5.0).speed, abs=0.1)


def test_configuration_errors_and_calibrated_default_offset() -> None:
    with pytest.raises(ConfigError, match="sync mode 'later'"):
        FrameStateAligner(StateEstimator(), mode="later")
    with pytest.raises(ConfigError, match="max_late_s"):
        FrameStateAligner(StateEstimator(), max_late_s=0)
    aligner = FrameStateAligner(StateEstimator())
    assert aligner.mode is SyncMode.LIVE
    assert aligner.offset_s == load_camera_calib().camera_to_can_offset_s
    assert OfflineTrack.from_updates([]).state_at(T0) is None
