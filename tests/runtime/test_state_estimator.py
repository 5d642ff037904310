"""The Kalman state estimator on synthetic signals with known truth, and on real Toyota CAN."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from invehicle.errors import ConfigError
from invehicle.vehicle.fields import FieldUpdate
from invehicle.vehicle.profile import load_profile
from invehicle.vehicle.state import EstimatorParams, StateEstimator, UpdateVerdict
from invehicle.vehicle.stream import StateStream, decode_log

DEG = math.pi / 180.0


def upd(t: float, name: str, value: float) -> FieldUpdate:
    return FieldUpdate(t, name, value, "test", None)


def samples(seconds: float, seed: int = 0, angle=None, speed=None, noise_deg: float = 0.1,
            noise_speed: float = 0.1, jitter: float = 0.001):
    """Angle+torque at ~100 Hz and speed at ~50 Hz with noise; returns (updates, truth)."""
    rng = np.random.default_rng(seed)
    angle = angle or (lambda t: 30 * DEG * math.sin(2 * math.pi * 0.3 * t))
    speed = speed or (lambda t: 10.0 + 0.5 * t)
    t, k, updates, truth = 0.0, 0, [], []
    while t < seconds:
        t += 0.01 + rng.uniform(-jitter, jitter)
        k += 1
        updates.append(upd(t, "angle", angle(t) + rng.normal(0, noise_deg * DEG)))
        updates.append(upd(t, "torque", 0.5 + rng.normal(0, 0.05)))
        if k % 2 == 0:
            updates.append(upd(t, "speed", speed(t) + rng.normal(0, noise_speed)))
        truth.append((t, angle(t), speed(t)))
    return updates, truth


def drive(est: StateEstimator, seconds: float, **kwargs):
    """Feed :func:`samples` into ``est``; returns the truth."""
    updates, truth = samples(seconds, **kwargs)
    for update in updates:
        est.update(update)
    return truth


def test_converges_on_known_truth() -> None:
    est = StateEstimator()
    updates, _ = samples(8.0)
    errors = []
    for update in updates:
        est.update(update)
        t = update.t
        if update.field == "speed" and t > 2.0:
            s = est.state_at(t)
            rate = 30 * DEG * 2 * math.pi * 0.3 * math.cos(2 * math.pi * 0.3 * t)
            angle = 30 * DEG * math.sin(2 * math.pi * 0.3 * t)
            errors.append((s.angle - angle, s.angle_rate - rate, s.speed - (10 + 0.5 * t),
                           s.accel - 0.5))
    e = np.sqrt(np.mean(np.square(errors), axis=0))
    assert len(errors) > 250
    assert e[0] < 0.1 * DEG  # better than the 0.1 deg measurement noise
    assert e[1] < 15 * DEG  # rate (never measured): 0.1 deg noise at 100 Hz, 57 deg/s peak
    assert e[2] < 0.07  # m/s, below the 0.1 m/s noise
    assert e[3] < 0.4  # m/s^2 (never measured)
    assert set(est.stats()) == {"accepted"}  # nothing gated on clean data


def test_variable_dt_converges_and_q_is_exact_for_split_steps() -> None:
    est = StateEstimator()
    rng = np.random.default_rng(3)
    t = 0.0
    while t < 6.0:
        t += rng.uniform(0.002, 0.04)  # 2..40 ms between samples
        est.update(upd(t, "angle", 10 * DEG + rng.normal(0, 0.1 * DEG)))
        est.update(upd(t, "speed", 20.0 + rng.normal(0, 0.1)))
    s = est.state_at(t)
    assert abs(s.angle - 10 * DEG) < 0.1 * DEG and abs(s.speed - 20.0) < 0.1
    # Continuous white noise: one step of a+b is two steps of a and b.
    f_a, q_a = est.transition(0.013)
    f_b, q_b = est.transition(0.027)
    f_ab, q_ab = est.transition(0.040)
    np.testing.assert_allclose(f_b @ f_a, f_ab)
    np.testing.assert_allclose(f_b @ q_a @ f_b.T + q_b, q_ab, rtol=1e-9, atol=1e-15)



@pytest.mark.parametrize("dt", [1e-6, 0.0037, 0.01, 0.02, 0.0501, 0.25, 1.7, 30.0])
def test_transition_q_is_filterpys_bit_for_bit(dt: float) -> None:
    """Q is written without filterpy's call (150 us a frame); it must be filterpy's Q."""
    from filterpy.common import Q_continuous_white_noise
    from scipy.linalg import block_diag

    est = StateEstimator(EstimatorParams(angle_psd=0.7, speed_psd=3.1, torque_psd=0.013))
    p = est.params
    f, q = est.transition(dt)
    expected = block_diag(Q_continuous_white_noise(2, dt, p.angle_psd),
                          Q_continuous_white_noise(2, dt, p.speed_psd), [[p.torque_psd * dt]])
    assert q.dtype == expected.dtype and np.array_equal(q, expected)
    assert f[0, 1] == f[2, 3] == dt and np.count_nonzero(f - np.eye(5)) == 2

def test_spike_is_rejected_counted_and_not_followed() -> None:
    est = StateEstimator()
    drive(est, 2.0, angle=lambda t: 5 * DEG)
    t = est.time + 0.01
    before = est.state_at(est.time).angle
    assert est.update(upd(t, "angle", 25 * DEG)) is UpdateVerdict.GATED
    assert est.update(upd(t + 0.0005, "speed", 60.0)) is UpdateVerdict.GATED
    assert est.counts["gated"] == {"angle": 1, "speed": 1}
    after = est.state_at(t + 0.001)
    assert abs(after.angle - before) < 0.05 * DEG
    assert abs(after.speed - 11.0) < 0.2
    # the next genuine sample is accepted and the run of outliers is over
    assert est.update(upd(t + 0.01, "angle", 5 * DEG)) is UpdateVerdict.ACCEPTED
    assert after.age["angle"] == pytest.approx(0.011, abs=1e-9)  # the spike did not refresh it


def test_genuine_step_is_reacquired_after_consecutive_outliers() -> None:
    est = StateEstimator(EstimatorParams(reacquire_after=4))
    drive(est, 2.0, angle=lambda t: 0.0)
    t = est.time
    verdicts = [est.update(upd(t + 0.01 * (i + 1), "angle", 40 * DEG)) for i in range(8)]
    assert verdicts[:3] == [UpdateVerdict.GATED] * 3
    assert verdicts[3] is UpdateVerdict.REACQUIRED
    assert verdicts[4:] == [UpdateVerdict.ACCEPTED] * 4
    s = est.state_at(t + 0.08)
    assert abs(s.angle - 40 * DEG) < 0.5 * DEG
    assert est.counts["reacquired"]["angle"] == 1 and est.counts["gated"]["angle"] == 3


def test_covariance_grows_while_a_field_is_stale() -> None:
    est = StateEstimator()
    updates, _ = samples(2.0)
    for update in updates:
        est.update(update)
    t_speed = max(u.t for u in updates if u.field == "speed")
    rng = np.random.default_rng(9)
    t = t_speed
    stds, ages = [], []
    for _ in range(5):  # angle keeps coming, speed has stopped
        for _ in range(20):
            t += 0.01
            est.update(upd(t, "angle", rng.normal(0, 0.1 * DEG)))
        s = est.state_at(t)
        stds.append((s.std["speed"], s.std["accel"], s.std["angle"]))
        ages.append(s.age["speed"])
    speed_std = [x[0] for x in stds]
    assert all(b > a for a, b in zip(speed_std, speed_std[1:], strict=False))
    assert speed_std[-1] > 3 * speed_std[0]
    assert max(x[2] for x in stds) < 0.2 * DEG  # the fresh field stays tight
    assert np.diff(ages) == pytest.approx([0.2] * 4, abs=1e-9)
    assert ages[0] == pytest.approx(est.time - 0.8 - t_speed)
    later = est.state_at(t + 1.0)  # querying ahead grows every component
    assert all(later.std[c] > est.state_at(t).std[c] for c in later.std)
    assert later.max_age == pytest.approx(t + 1.0 - t_speed)


def test_state_at_does_not_mutate_and_is_causal() -> None:
    updates, truth = samples(3.0, seed=5)
    full = StateEstimator()
    for update in updates:
        full.update(update)
    x, p, t_end = full.kf.x.copy(), full.kf.P.copy(), full.time
    t_mid = truth[len(truth) // 2][0] + 0.004  # between two samples
    for _ in range(3):
        full.state_at(t_mid)
        full.state_at(t_end + 0.5)
    np.testing.assert_array_equal(full.kf.x, x)
    np.testing.assert_array_equal(full.kf.P, p)
    assert full.time == t_end
    # Causal: the same answer as an estimator that has only seen the samples up to t_mid.
    partial = StateEstimator()
    for update in updates:
        if update.t <= t_mid:
            partial.update(update)
    assert partial.time < t_mid < full.time
    assert full.state_at(t_mid) == partial.state_at(t_mid)


def test_out_of_order_invalid_and_unknown_are_counted_and_dropped() -> None:
    est = StateEstimator()
    assert est.state_at(1.0) is None  # nothing measured yet
    assert est.update(upd(1.0, "angle", 0.1)) is UpdateVerdict.ACCEPTED
    assert est.update(upd(0.99, "speed", 10.0)) is UpdateVerdict.OUT_OF_ORDER
    assert est.update(upd(1.01, "angle", math.nan)) is UpdateVerdict.INVALID
    assert est.update(upd(1.01, "speed", math.inf)) is UpdateVerdict.INVALID
    assert est.update(upd(1.01, "yaw", 0.0)) is UpdateVerdict.IGNORED
    assert est.time == 1.0
    assert est.stats() == {"accepted": {"angle": 1}, "out_of_order": {"speed": 1},
                           "invalid": {"angle": 1, "speed": 1}, "ignored": {"yaw": 1}}
    s = est.state_at(1.0)
    assert s.age == {"angle": 0.0, "speed": math.inf, "torque": math.inf}
    assert s.angle == pytest.approx(0.1, abs=1e-4)  # R is tiny against the prior
    assert est.state_at(0.5) is None  # before the first sample


def test_history_is_bounded_and_old_queries_say_so() -> None:
    est = StateEstimator(EstimatorParams(history_s=0.5))
    drive(est, 3.0)
    assert est.state_at(est.time - 0.4) is not None
    assert est.state_at(0.5) is None
    assert len(est._history.times) < 0.5 * 2 * 100 + 70


def test_concurrent_updates_and_queries() -> None:
    est = StateEstimator()
    errors: list[BaseException] = []
    stop = threading.Event()

    def query() -> None:
        try:
            while not stop.is_set():
                t = est.time
                if t is not None:
                    s = est.state_at(t)
                    assert s is not None and math.isfinite(s.angle)
        except BaseException as exc:  # surfaced below
            errors.append(exc)

    thread = threading.Thread(target=query)
    thread.start()
    updates, _ = samples(2.0)
    for update in updates:
        est.update(update)
    stop.set()
    thread.join()
    assert not errors
    assert sum(est.counts["accepted"].values()) == len(updates)


def test_params_are_checked_and_scaled_per_profile() -> None:
    with pytest.raises(ConfigError, match="angle_std"):
        EstimatorParams(angle_std=0.0)
    with pytest.raises(ConfigError, match="gate_probability"):
        EstimatorParams(gate_probability=1.0)
    with pytest.raises(ConfigError, match="reacquire_after"):
        EstimatorParams(reacquire_after=0)
    with pytest.raises(ConfigError, match="prior_std"):
        EstimatorParams(prior_std=(1.0,))
    assert 20 < EstimatorParams().gate_chi2 < 30
    dbw = EstimatorParams.for_profile(load_profile("dbw"))
    toyota = EstimatorParams.for_profile(load_profile("toyota_rav4"), speed_std=0.2)
    assert dbw.torque_std == EstimatorParams().torque_std  # 2 Nm threshold: the reference
    assert toyota.torque_std == pytest.approx(50 * dbw.torque_std)  # threshold 100 raw
    assert toyota.speed_std == 0.2
    assert isinstance(StateEstimator(load_profile("dbw")).params, EstimatorParams)


@pytest.mark.data
def test_real_toyota_log_is_tracked_without_gating(rav4_log) -> None:
    profile = load_profile("toyota_rav4")
    est = StateEstimator(profile)
    raw: list[tuple[float, float]] = []
    for _msg, _verdict, updates in decode_log(rav4_log, StateStream(profile)):
        for update in updates:
            est.update(update)
            if update.field == "angle":
                raw.append((update.t, update.value))
                s = est.state_at(update.t)
                raw[-1] = (update.value, s.angle)
    assert len(raw) == 4974
    diff = np.array([a - b for a, b in raw[50:]])
    assert np.sqrt(np.mean(diff**2)) < 0.1 * DEG
    assert np.max(np.abs(diff)) < 0.3 * DEG
    stats = est.stats()
    assert set(stats) == {"accepted"}  # no real sample gated, re-acquired or out of order
    assert stats["accepted"] == {"angle": 4974, "speed": 4974, "torque": 3000}
    last = est.latest()
    assert 7.0 < last.speed < 21.0 and abs(last.accel) < 3.0
