"""The vehicle-state estimator: a Kalman filter over angle, angle rate, speed, acceleration, torque.

Field updates (angle, speed, torque in SI, see :mod:`.fields`) arrive at their own rates and
with real, jittery timestamps; the filter predicts to each update's time with F and Q built
for that dt, and applies the update as its own one-row measurement. What the rest of the
pipeline needs from it:

- **Outliers are not followed.** Each update is gated by its Mahalanobis distance against a
  chi-square threshold; a rejected sample is counted per field. A genuine step change (the
  sensor really is somewhere else now) would be gated forever, so after ``reacquire_after``
  consecutive rejections of one field its part of the covariance is reset to the prior and the
  sample is applied: the filter re-acquires the signal, and that is counted too.
- **Staleness shows.** Prediction adds process noise over the elapsed time, so a field that
  stops arriving gets a growing standard deviation, and :class:`VehicleState` carries the age of
  each field's last accepted sample for the safety layer's timeouts.
- **Queries are causal and side-effect free.** :meth:`StateEstimator.state_at` predicts from
  the last posterior at or before ``t`` (a short history is kept), so asking for the state at a
  camera frame's capture time never uses CAN data from after that frame and never changes the
  filter.

The bus reader calls :meth:`StateEstimator.update` from its Notifier thread while the camera
and commander threads query; one lock serialises them (each call takes tens of microseconds).
"""

from __future__ import annotations

import bisect
import logging
import math
import threading
from collections import Counter
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import NamedTuple

import numpy as np
from scipy.special import chdtri

from ..errors import ConfigError
from .fields import FieldUpdate
from .kalman import KalmanFilter, kf_predict
from .profile import VehicleProfile

__all__ = ["COMPONENTS", "MEASURED", "EstimatorParams", "VehicleState", "UpdateVerdict",
           "StateEstimator", "Posteriors", "state_from"]

log = logging.getLogger(__name__)

COMPONENTS = ("angle", "angle_rate", "speed", "accel", "torque")
# measured field -> index of the state component it observes (one H row each)
MEASURED = {"angle": 0, "speed": 2, "torque": 4}
_BLOCKS = {"angle": slice(0, 2), "speed": slice(2, 4), "torque": slice(4, 5)}


@dataclass(frozen=True)
class EstimatorParams:
    """Noise model and gating, in SI units (torque in the profile's torque unit).

    Process noise is continuous white noise (filterpy's ``Q_continuous_white_noise``): its
    discretisation is exact for any dt, so the uncertainty after predicting 2 x 10 ms equals
    that of one 20 ms step; with variable real timestamps that consistency matters.
    """

    angle_std: float = math.radians(0.2)  # rad, sensor noise incl. 0.1 deg quantisation
    speed_std: float = 0.15  # m/s; wheel speeds are noisier than their 0.01 km/h LSB
    torque_std: float = 0.1  # torque unit (Nm for the dbw kit)
    angle_psd: float = 100.0  # rad^2/s^3, white angular acceleration (fast hand-over-hand)
    speed_psd: float = 4.0  # m^2/s^5, white jerk
    torque_psd: float = 200.0  # unit^2/s, random walk: a driver can apply torque in ~50 ms
    gate_probability: float = 1e-6  # chance that a genuine sample is gated (chi-square, 1 dof)
    reacquire_after: int = 5  # consecutive gated samples of one field -> accept it (a real step)
    history_s: float = 2.0  # s of posteriors kept for causal queries (inf: all, offline)
    prior_std: tuple[float, ...] = (math.radians(30.0), math.radians(100.0), 10.0, 3.0, 2.0)
    # the measured fields whose age the state reports (what the safety layer's freshness
    # check reads): angle and speed always; torque only where the car has a torque signal
    fields: tuple[str, ...] = tuple(MEASURED)

    def __post_init__(self) -> None:
        if not {"angle", "speed"} <= set(self.fields) <= set(MEASURED):
            raise ConfigError(f"estimator: fields must hold angle and speed, and only "
                              f"{', '.join(MEASURED)}; got {self.fields!r}")
        for name in ("angle_std", "speed_std", "torque_std", "angle_psd", "speed_psd",
                     "torque_psd", "history_s"):
            value = getattr(self, name)
            finite = math.isfinite(value) or (name == "history_s" and value == math.inf)
            if not (isinstance(value, (int, float)) and finite and value > 0):
                raise ConfigError(f"estimator: {name} must be a positive number, got {value!r}")
        if not 0.0 < self.gate_probability < 1.0:
            raise ConfigError("estimator: gate_probability must be in (0, 1)")
        if self.reacquire_after < 1:
            raise ConfigError("estimator: reacquire_after must be at least 1")
        if len(self.prior_std) != len(COMPONENTS) or min(self.prior_std) <= 0:
            raise ConfigError(f"estimator: prior_std needs {len(COMPONENTS)} positive values")

    @property
    def gate_chi2(self) -> float:
        """Squared Mahalanobis distance above which a sample is rejected (about 4.9 sigma)."""
        return float(chdtri(1, self.gate_probability))  # chi-square(1)'s inverse survival

    @classmethod
    def for_profile(cls, profile: VehicleProfile, **overrides: float) -> EstimatorParams:
        """Defaults for ``profile``: torque noise scaled to its override threshold.

        Torque is in the profile's unit, which may be raw (Toyota's driver torque has no physical
        unit in its DBC). The override threshold is the one torque scale every profile states,
        and what torque matters for, so the dbw defaults (threshold 2 Nm) are scaled by it.
        """
        params = cls(fields=tuple(f for f in MEASURED
                                  if f in ("angle", "speed") or f in profile.fields))
        threshold = profile.override_torque
        if threshold is not None and threshold > 0:
            scale = threshold / 2.0
            params = replace(params, torque_std=params.torque_std * scale,
                             torque_psd=params.torque_psd * scale**2,
                             prior_std=(*params.prior_std[:4], params.prior_std[4] * scale))
        return replace(params, **overrides) if overrides else params


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The estimate at time ``t`` (CAN clock, s): rad, rad/s, m/s, m/s^2, torque unit.

    ``std`` holds one standard deviation per component (keys of :data:`COMPONENTS`); ``age``
    holds, per measured field, seconds since its last accepted sample at or before ``t``
    (``inf`` if none yet) - what the safety layer's freshness checks read.
    """

    t: float
    angle: float
    angle_rate: float
    speed: float
    accel: float
    torque: float
    std: dict[str, float]
    age: dict[str, float]

    @property
    def max_age(self) -> float:
        """Age of the stalest field (s)."""
        return max(self.age.values())


class UpdateVerdict(StrEnum):
    """What :meth:`StateEstimator.update` did with one sample."""

    ACCEPTED = "accepted"
    GATED = "gated"  # outlier: rejected, counted
    REACQUIRED = "reacquired"  # accepted after reacquire_after consecutive gated samples
    OUT_OF_ORDER = "out_of_order"  # older than the filter's time: dropped, counted
    INVALID = "invalid"  # NaN or inf value: dropped, counted
    IGNORED = "ignored"  # not angle, speed or torque (a flag, say): not used, counted


@dataclass
class _History:
    """Posteriors by time, for causal queries; trimmed to ``span_s``."""

    span_s: float
    times: list[float] = field(default_factory=list)
    xs: list[np.ndarray] = field(default_factory=list)
    ps: list[np.ndarray] = field(default_factory=list)
    seen: list[tuple[float, ...]] = field(default_factory=list)  # last accepted t per field

    def add(self, t: float, x: np.ndarray, p: np.ndarray, seen: tuple[float, ...]) -> None:
        if self.times and self.times[-1] == t:  # several fields of one frame: keep the last
            self.xs[-1], self.ps[-1], self.seen[-1] = x.copy(), p.copy(), seen
            return
        self.times.append(t)
        self.xs.append(x.copy())
        self.ps.append(p.copy())
        self.seen.append(seen)
        if len(self.times) > 64 and t - self.times[0] > 2 * self.span_s:
            cut = bisect.bisect_left(self.times, t - self.span_s)
            for seq in (self.times, self.xs, self.ps, self.seen):
                del seq[:cut]

    def at_or_before(self, t: float) -> int:
        """Index of the last posterior with time <= t, or -1."""
        return bisect.bisect_right(self.times, t) - 1


class StateEstimator:
    """Kalman filter (filterpy) over :data:`COMPONENTS`, fed with FieldUpdates; thread-safe."""

    def __init__(self, params: EstimatorParams | VehicleProfile | None = None) -> None:
        if isinstance(params, VehicleProfile):
            params = EstimatorParams.for_profile(params)
        self.params = params or EstimatorParams()
        self._gate = self.params.gate_chi2
        self._r = {"angle": self.params.angle_std ** 2, "speed": self.params.speed_std ** 2,
                   "torque": self.params.torque_std ** 2}
        self._prior_var = np.square(np.asarray(self.params.prior_std, dtype=float))
        self._h = {f: np.eye(len(COMPONENTS))[[i]] for f, i in MEASURED.items()}
        self.kf = KalmanFilter(dim_x=len(COMPONENTS), dim_z=1)
        self.kf.P = np.diag(self._prior_var)
        self._t: float | None = None
        self._seen = {f: -math.inf for f in MEASURED}
        self._initialised: set[str] = set()
        self._gated_run: Counter = Counter()
        self.counts: dict[str, Counter] = {v.value: Counter() for v in UpdateVerdict}
        self._history = _History(self.params.history_s)
        self._lock = threading.Lock()

    # -- the model ---------------------------------------------------------------------------
    def transition(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """F and Q for a step of ``dt`` seconds: constant angle rate, constant acceleration,
        random-walk torque."""
        f = np.eye(len(COMPONENTS))
        f[0, 1] = f[2, 3] = dt
        # Q is filterpy's Q_continuous_white_noise(2, dt, psd) for the angle and the speed
        # block and psd * dt for the torque, written into one array here with the same float
        # operations as filterpy's (bit for bit: tests/runtime/test_state_estimator.py). Built
        # through filterpy and scipy's block_diag it took about 150 us, half of the reader's
        # CPU per CAN frame (a transition for every frame): under the vcan VM's emulation that
        # alone was more than the reader could afford at the bus's 150 frames/s.
        q = np.zeros((len(COMPONENTS), len(COMPONENTS)))
        third, half = (dt ** 3) / 3., (dt ** 2) / 2.
        for i, psd in ((0, self.params.angle_psd), (2, self.params.speed_psd)):
            q[i, i] = third * psd
            q[i, i + 1] = q[i + 1, i] = half * psd
            q[i + 1, i + 1] = dt * psd
        q[4, 4] = self.params.torque_psd * dt
        return f, q

    # -- feeding -----------------------------------------------------------------------------
    def update(self, upd: FieldUpdate) -> UpdateVerdict:
        """Apply one field update; every outcome is counted in :attr:`counts` per field."""
        with self._lock:
            verdict = self._update(upd)
            self.counts[verdict.value][upd.field] += 1
        return verdict

    def _update(self, upd: FieldUpdate) -> UpdateVerdict:
        if upd.field not in MEASURED:
            return UpdateVerdict.IGNORED
        if not (math.isfinite(upd.value) and math.isfinite(upd.t)):
            return UpdateVerdict.INVALID
        if self._t is not None and upd.t < self._t:
            return UpdateVerdict.OUT_OF_ORDER
        self._predict_to(upd.t)
        verdict = self._measure(upd.field, upd.value)
        if verdict is not UpdateVerdict.GATED:
            self._seen[upd.field] = upd.t
        self._history.add(upd.t, self.kf.x, self.kf.P, tuple(self._seen.values()))
        return verdict

    def _predict_to(self, t: float) -> None:
        if self._t is not None and t > self._t:
            f, q = self.transition(t - self._t)
            self.kf.predict(F=f, Q=q)
        self._t = t

    def _measure(self, name: str, z: float) -> UpdateVerdict:
        h, r = self._h[name], self._r[name]
        if name not in self._initialised:
            self._reset_block(name, z)
            self._initialised.add(name)
            return UpdateVerdict.ACCEPTED
        # filterpy computes the innovation only inside update(); the gate needs it before.
        innovation = z - (h @ self.kf.x).item()
        s = (h @ self.kf.P @ h.T).item() + r
        if innovation * innovation / s > self._gate:
            self._gated_run[name] += 1
            if self._gated_run[name] < self.params.reacquire_after:
                return UpdateVerdict.GATED
            log.warning("state: %s re-acquired at %.6g after %d consecutive outliers", name, z,
                        self._gated_run[name])
            self._reset_block(name, z)
            self._gated_run[name] = 0
            return UpdateVerdict.REACQUIRED
        self._gated_run[name] = 0
        self.kf.update(np.array([[z]]), R=r, H=h)
        return UpdateVerdict.ACCEPTED

    def _reset_block(self, name: str, z: float) -> None:
        """Forget what the filter believed about ``name``'s block; then measure ``z``."""
        block = _BLOCKS[name]
        self.kf.P[block, :] = 0.0
        self.kf.P[:, block] = 0.0
        self.kf.P[block, block] = np.diag(self._prior_var[block])
        self.kf.update(np.array([[z]]), R=self._r[name], H=self._h[name])

    # -- queries -----------------------------------------------------------------------------
    @property
    def time(self) -> float | None:
        """Time of the newest sample applied (CAN clock, s), None before the first."""
        return self._t

    def state_at(self, t: float) -> VehicleState | None:
        """The estimate at ``t`` from samples up to ``t`` only; the filter is not changed.

        None before the first sample, or when ``t`` is older than the kept history.
        """
        with self._lock:
            i = self._history.at_or_before(t)
            if i < 0:
                return None
            h = self._history
            x, p = h.xs[i], h.ps[i]
            if t > h.times[i]:
                f, q = self.transition(t - h.times[i])
                x, p = kf_predict(x, p, f, q)
            seen = h.seen[i]
        return state_from(t, x, p, seen, self.params.fields)

    def latest(self) -> VehicleState | None:
        """The current posterior (at :attr:`time`)."""
        return None if self._t is None else self.state_at(self._t)

    def posteriors(self) -> Posteriors:
        """A copy of the kept posteriors (one per sample time), e.g. for offline smoothing."""
        with self._lock:
            h = self._history
            return Posteriors(list(h.times), np.array(h.xs), np.array(h.ps), list(h.seen))

    def stats(self) -> dict:
        """Counts per verdict and field, for the run summary."""
        with self._lock:
            return {verdict: dict(counter) for verdict, counter in self.counts.items()
                    if counter}


class Posteriors(NamedTuple):
    """Filtered estimates by time: ``xs`` (n, 5, 1), ``ps`` (n, 5, 5), ``seen``: the last
    accepted sample time of each measured field at that point."""

    times: list[float]
    xs: np.ndarray
    ps: np.ndarray
    seen: list[tuple[float, ...]]


def state_from(t: float, x: np.ndarray, p: np.ndarray, seen: tuple[float, ...],
               fields: tuple[str, ...] = tuple(MEASURED)) -> VehicleState:
    """A VehicleState at ``t`` from a mean, a covariance and the fields' last sample times;
    ``age`` holds the ``fields`` the vehicle has (a car without a torque signal has no torque
    age, rather than one that is infinitely old and would keep the state stale for ever)."""
    values = [float(v) for v in np.ravel(x)]
    std = {c: math.sqrt(max(float(p[i, i]), 0.0)) for i, c in enumerate(COMPONENTS)}
    age = {f: t - s for f, s in zip(MEASURED, seen, strict=True) if f in fields}
    return VehicleState(t, *values, std=std, age=age)
