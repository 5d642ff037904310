"""An abstract safety suite driven by constants (the opendbc pattern).

A subclass names a vehicle profile and a safety configuration and restates their limits as
constants; the suite checks the loaded configuration against those constants (a calib change
must be deliberate), sweeps commands from -1.5x to +1.5x every limit with dense samples around
each, and injects every disengage reason while engaged. Expected values are computed here
from the constants (the bicycle model written out again), never read back from the code.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from invehicle.control.limits import SafetyConfig, load_safety_config
from invehicle.control.safety import Check, EngageState, Safety, SafetyInputs, SteerCommand
from invehicle.vehicle.profile import load_profile
from invehicle.vehicle.state import COMPONENTS, VehicleState

EPS = 1e-9


@functools.cache
def _override_torque(profile: str) -> float | None:
    return load_profile(profile).override_torque  # loading the DBC each time would be slow


class SafetySuite:
    PROFILE: str
    CONFIG: Path | None = None  # None: calib/safety.toml
    MAX_ANGLE_DEG: float
    MAX_RATE_DEG_S: float
    MAX_LATERAL_ACCEL: float
    MODEL_OUTPUT_MAX_DEG: float
    WHEELBASE_M: float
    STEERING_RATIO: float
    OVERRIDE_TORQUE: float
    PERIOD_S: float
    STATE_TIMEOUT_S: float
    CAMERA_TIMEOUT_S: float
    PREDICTION_TIMEOUT_S: float
    E2E_FAILURES: int
    E2E_WINDOW: int
    E2E_WINDOW_FAILURES: int
    BUS_ERROR_HOLD_S: float
    RECOVER_HOLD_S: float
    SPEEDS = (0.0, 1.0, 4.0, 8.0, 15.0, 25.0, 40.0)  # m/s
    T0 = 1_700_000_000.0

    # -- builders ----------------------------------------------------------------------------
    def config(self, **overrides) -> SafetyConfig:
        return load_safety_config(self.CONFIG, **overrides)

    def safety(self, **overrides) -> Safety:
        return Safety(self.config(**overrides), _override_torque(self.PROFILE))

    def vstate(self, now: float, angle_deg: float = 0.0, speed: float = 15.0,
               age: float = 0.005) -> VehicleState:
        return VehicleState(now, math.radians(angle_deg), 0.0, speed, 0.0, 0.0,
                            std={c: 0.01 for c in COMPONENTS},
                            age={"angle": age, "speed": age, "torque": age})

    def good(self, now: float, target_deg: float = 0.0, speed: float = 15.0,
             wheel_deg: float = 0.0) -> SafetyInputs:
        """Every input fresh and valid at ``now``."""
        return SafetyInputs(state=self.vstate(now, wheel_deg, speed), driver_torque=0.0,
                            frame_t=now - 0.03, prediction_t=now - 0.04,
                            prediction_angle=math.radians(target_deg), e2e_failure_run=0)

    def engaged(self, safety: Safety, speed: float = 15.0, wheel_deg: float = 0.0) -> float:
        """Step ``safety`` with good inputs until READY, engage; returns the next step time."""
        t = self.T0
        while safety.state is not EngageState.READY:
            assert safety.step(t, self.good(t, wheel_deg, speed, wheel_deg)).enable is False
            t += self.PERIOD_S
        safety.request_engage()
        command = safety.step(t, self.good(t, wheel_deg, speed, wheel_deg))
        assert safety.state is EngageState.ENGAGED and command.enable
        return t + self.PERIOD_S

    def expected_cap(self, speed: float) -> float:
        road = math.atan(self.WHEELBASE_M * self.MAX_LATERAL_ACCEL / speed**2) if speed else math.pi / 2
        return min(self.MAX_ANGLE_DEG, self.STEERING_RATIO * math.degrees(road))

    def sweep(self, limit: float) -> list[float]:
        """-1.5x..+1.5x ``limit``, dense around +-limit and 0."""
        coarse = list(np.linspace(-1.5, 1.5, 31) * limit)
        near = [s * limit * (1 + d) for s in (-1, 1) for d in (-0.01, -1e-6, 0, 1e-6, 0.01)]
        return sorted(coarse + near + [0.0, 1e-6, -1e-6])

    # -- configuration -----------------------------------------------------------------------
    def test_config_matches_the_declared_constants(self) -> None:
        cfg = self.config()
        lim = cfg.limits
        assert (lim.max_angle_deg, lim.max_rate_deg_s, lim.max_lateral_accel,
                lim.model_output_max_deg, lim.wheelbase_m, lim.steering_ratio) == (
            self.MAX_ANGLE_DEG, self.MAX_RATE_DEG_S, self.MAX_LATERAL_ACCEL,
            self.MODEL_OUTPUT_MAX_DEG, self.WHEELBASE_M, self.STEERING_RATIO)
        assert (cfg.command_period_s, cfg.state_timeout_s, cfg.camera_timeout_s,
                cfg.prediction_timeout_s, cfg.e2e_failure_limit, cfg.e2e_window,
                cfg.e2e_window_failures, cfg.bus_error_hold_s,
                cfg.recover_hold_s) == pytest.approx((
                    self.PERIOD_S, self.STATE_TIMEOUT_S, self.CAMERA_TIMEOUT_S,
                    self.PREDICTION_TIMEOUT_S, self.E2E_FAILURES, self.E2E_WINDOW,
                    self.E2E_WINDOW_FAILURES, self.BUS_ERROR_HOLD_S, self.RECOVER_HOLD_S))
        assert load_profile(self.PROFILE).override_torque == self.OVERRIDE_TORQUE
        assert cfg.auto_engage is False  # a real car never engages by itself

    # -- deny by default ---------------------------------------------------------------------
    def test_disabled_until_ready_and_engaged(self) -> None:
        safety = self.safety()
        t = self.T0
        assert not safety.step(t, SafetyInputs()).enable
        t += 0.0011
        first_good = t
        while safety.state is EngageState.DISENGAGED:
            assert not safety.step(t, self.good(t, 5.0)).enable
            t += self.PERIOD_S
        ready = safety.transitions_copy()[-1]
        assert ready.to_state is EngageState.READY
        assert 0 <= ready.t - first_good - self.RECOVER_HOLD_S < self.PERIOD_S
        for _ in range(10):  # READY is not ENGAGED: still nothing without a request
            assert not safety.step(t, self.good(t, 5.0)).enable
            t += self.PERIOD_S
        safety.request_engage()
        assert safety.step(t, self.good(t, 5.0)).enable

    def test_engage_is_refused_unless_ready(self) -> None:
        safety = self.safety()
        safety.request_engage()
        assert not safety.step(self.T0, self.good(self.T0)).enable
        assert safety.state is EngageState.DISENGAGED and safety.denied == 1
        t = self.engaged(safety)
        safety.request_engage()  # already engaged: nothing happens
        safety.step(t, self.good(t))
        assert safety.denied == 1 and safety.state is EngageState.ENGAGED

    # -- limits ------------------------------------------------------------------------------
    def test_angle_sweep_respects_speed_and_absolute_limits(self) -> None:
        for speed in self.SPEEDS:
            cap = self.expected_cap(speed)
            for target in self.sweep(self.MAX_ANGLE_DEG) + self.sweep(cap):
                self.check_converges(speed, target, cap)

    def check_converges(self, speed: float, target: float, cap: float) -> None:
        safety = self.safety()
        t = self.engaged(safety, speed)
        previous = 0.0
        steps = int(abs(target) / (self.MAX_RATE_DEG_S * self.PERIOD_S)) + 3
        for _ in range(steps):
            cmd = safety.step(t, self.good(t, target, speed, previous))
            t += self.PERIOD_S
            if abs(target) > self.MODEL_OUTPUT_MAX_DEG:
                assert not cmd.enable and safety.state is EngageState.FAULT
                assert Check.MODEL_OUTPUT_RANGE.value in cmd.failed
                return
            self.check_command(cmd, previous, speed)
            previous = cmd.angle_deg
        assert cmd.enable and cmd.angle_deg == pytest.approx(min(max(target, -cap), cap), abs=EPS)

    def check_command(self, cmd: SteerCommand, previous: float, speed: float) -> None:
        assert cmd.enable
        assert abs(cmd.angle_deg) <= self.expected_cap(speed) + EPS
        assert abs(cmd.angle_deg - previous) <= self.MAX_RATE_DEG_S * self.PERIOD_S + EPS
        delta = math.radians(cmd.angle_deg / self.STEERING_RATIO)
        assert speed**2 * abs(math.tan(delta)) / self.WHEELBASE_M <= self.MAX_LATERAL_ACCEL + 1e-6

    def test_rate_sweep_around_the_rate_limit(self) -> None:
        step = self.MAX_RATE_DEG_S * self.PERIOD_S
        for jump in self.sweep(step) + [0.5 * self.MAX_ANGLE_DEG, -0.5 * self.MAX_ANGLE_DEG]:
            safety = self.safety()
            t = self.engaged(safety, speed=2.0, wheel_deg=10.0)
            cmd = safety.step(t, self.good(t, 10.0 + jump, 2.0, 10.0))
            expected = 10.0 + max(-step, min(step, jump))
            # dt between ticks at ~1.7e9 s has ~0.2 us float error: the rate limit uses the
            # measured dt (never more than one period), hence 1e-4 deg, not EPS, here
            assert cmd.enable and cmd.angle_deg == pytest.approx(expected, abs=1e-4)
            assert abs(cmd.angle_deg - 10.0) <= step + EPS
            # a late tick allows no more than one period's movement
            late = t + 5 * self.PERIOD_S
            cmd2 = safety.step(late, self.good(late, 10.0 + jump, 2.0, cmd.angle_deg))
            assert cmd2.enable and abs(cmd2.angle_deg - cmd.angle_deg) <= step + EPS

    def test_engaging_starts_from_the_wheel_not_the_model(self) -> None:
        safety = self.safety()
        t = self.T0
        while safety.state is not EngageState.READY:
            safety.step(t, self.good(t, 0.0, 2.0, wheel_deg=-30.0))
            t += self.PERIOD_S
        safety.request_engage()
        cmd = safety.step(t, self.good(t, 90.0, 2.0, wheel_deg=-30.0))
        assert cmd.enable and cmd.target_deg == pytest.approx(90.0)
        assert cmd.angle_deg == pytest.approx(-30.0 + self.MAX_RATE_DEG_S * self.PERIOD_S)

    def test_disabled_command_carries_the_measured_wheel_angle(self) -> None:
        safety = self.safety()
        cmd = safety.step(self.T0, self.good(self.T0, 5.0, wheel_deg=12.5))
        assert not cmd.enable and cmd.angle_deg == pytest.approx(12.5)
        far = self.good(self.T0, 5.0, wheel_deg=3 * self.MAX_ANGLE_DEG)
        assert safety.step(self.T0, far).angle_deg == self.MAX_ANGLE_DEG
        assert safety.step(self.T0, SafetyInputs()).angle_deg == 0.0

    def test_unknown_speed_allows_no_angle(self) -> None:
        lim = self.config().limits
        assert lim.max_angle_at(math.nan) == 0.0 and lim.max_angle_at(math.inf) == 0.0
        assert lim.max_angle_at(-20.0) == lim.max_angle_at(20.0)
        assert lim.limit(50.0, 0.0, math.nan, self.PERIOD_S) == 0.0

    # -- every disengage reason within one period, and recovery -------------------------------
    FAULTS = {
        # name: (check, expected state, how the inputs go bad at time t)
        "state_stale": (Check.STATE_STALE, EngageState.FAULT, "state"),
        "state_missing": (Check.STATE_STALE, EngageState.FAULT, "no_state"),
        "state_not_finite": (Check.STATE_STALE, EngageState.FAULT, "nan_state"),
        "camera": (Check.CAMERA_TIMEOUT, EngageState.FAULT, "camera"),
        "prediction": (Check.PREDICTION_TIMEOUT, EngageState.FAULT, "prediction"),
        "model_nan": (Check.MODEL_OUTPUT_INVALID, EngageState.FAULT, "nan"),
        "model_inf": (Check.MODEL_OUTPUT_INVALID, EngageState.FAULT, "inf"),
        "model_range": (Check.MODEL_OUTPUT_RANGE, EngageState.FAULT, "range"),
        "driver_torque": (Check.DRIVER_TORQUE, EngageState.DISENGAGED, "torque"),
        "driver_torque_negative": (Check.DRIVER_TORQUE, EngageState.DISENGAGED, "-torque"),
        "override_flag": (Check.DRIVER_OVERRIDE, EngageState.DISENGAGED, "flag"),
        "kit_fault": (Check.KIT_FAULT, EngageState.FAULT, "kit"),
        "e2e": (Check.E2E_FAILURES, EngageState.FAULT, "e2e"),
        "e2e_window": (Check.E2E_FAILURES, EngageState.FAULT, "e2e_window"),
        "bus_error": (Check.BUS_ERROR, EngageState.FAULT, "bus"),
        # times that are not finite or lie in the future are infinitely old: fail closed
        "camera_nan": (Check.CAMERA_TIMEOUT, EngageState.FAULT, "frame_nan"),
        "camera_future": (Check.CAMERA_TIMEOUT, EngageState.FAULT, "frame_future"),
        "prediction_nan": (Check.PREDICTION_TIMEOUT, EngageState.FAULT, "prediction_nan"),
        "prediction_future": (Check.PREDICTION_TIMEOUT, EngageState.FAULT, "prediction_future"),
        "state_future": (Check.STATE_STALE, EngageState.FAULT, "state_future"),
        "state_age_nan": (Check.STATE_STALE, EngageState.FAULT, "state_age_nan"),
        "bus_error_nan": (Check.BUS_ERROR, EngageState.FAULT, "bus_nan"),
        "bus_error_future": (Check.BUS_ERROR, EngageState.FAULT, "bus_future"),
    }

    def bad(self, how: str, now: float, onset: float) -> SafetyInputs:
        """Inputs at ``now`` for a fault that began at ``onset``: the input stopped being
        refreshed at ``onset``, or turned bad then."""
        good = self.good(now, 3.0)
        if how == "state":
            return replace(good, state=self.vstate(now, age=now - onset))
        if how == "no_state":
            return replace(good, state=None)
        if how == "nan_state":
            return replace(good, state=replace(self.vstate(now), speed=math.nan))
        if how == "camera":
            return replace(good, frame_t=onset)
        if how == "prediction":
            return replace(good, prediction_t=onset)
        future = now + 3600.0
        return replace(good, **{
            "frame_nan": {"frame_t": math.nan}, "frame_future": {"frame_t": future},
            "prediction_nan": {"prediction_t": math.nan},
            "prediction_future": {"prediction_t": future},
            "state_future": {"state": self.vstate(now, age=-3600.0)},
            "state_age_nan": {"state": self.vstate(now, age=math.nan)},
            "bus_nan": {"bus_error_t": math.nan}, "bus_future": {"bus_error_t": future},
            "e2e_window": {"e2e_window_failures": self.E2E_WINDOW_FAILURES},
            "nan": {"prediction_angle": math.nan}, "inf": {"prediction_angle": -math.inf},
            "range": {"prediction_angle": math.radians(self.MODEL_OUTPUT_MAX_DEG * 1.001)},
            "torque": {"driver_torque": self.OVERRIDE_TORQUE * 1.001},
            "-torque": {"driver_torque": -self.OVERRIDE_TORQUE * 1.001},
            "flag": {"override_flag": True}, "kit": {"kit_fault": True},
            "e2e": {"e2e_failure_run": self.E2E_FAILURES}, "bus": {"bus_error_t": onset},
        }[how])

    def timeout_of(self, how: str) -> float:
        return {"state": self.STATE_TIMEOUT_S, "camera": self.CAMERA_TIMEOUT_S,
                "prediction": self.PREDICTION_TIMEOUT_S}.get(how, 0.0)

    @pytest.mark.parametrize("name", list(FAULTS))
    def test_each_fault_disengages_within_one_period_and_recovers(self, name: str) -> None:
        check, expected, how = self.FAULTS[name]
        safety = self.safety()
        onset = self.engaged(safety) + 0.0037  # between ticks
        deadline = onset + self.timeout_of(how)  # the condition holds from here on
        t = onset - 0.0037
        while True:
            cmd = safety.step(t, self.bad(how, t, onset) if t >= onset else self.good(t, 3.0))
            if t <= deadline - 1e-6:
                assert cmd.enable, f"{name}: disengaged {deadline - t:.4f} s early"
            else:
                break
            t += self.PERIOD_S
        assert t - deadline <= self.PERIOD_S + EPS
        assert not cmd.enable and check.value in cmd.failed
        assert safety.state is expected
        last = safety.transitions_copy()[-1]
        assert last.to_state is expected and check.value in last.reason and last.t == t
        self.check_recovery(safety, t + self.PERIOD_S, how, onset, expected)

    def check_recovery(self, safety: Safety, t: float, how: str, onset: float,
                       expected: EngageState) -> None:
        for _ in range(5):  # still bad: stays down
            assert not safety.step(t, self.bad(how, t, onset)).enable
            t += self.PERIOD_S
        # the input is good again from t; a bus error (an event) holds for bus_error_hold_s
        cleared = max(t, onset + self.BUS_ERROR_HOLD_S) if how == "bus" else t
        while safety.state is not EngageState.READY:
            inputs = self.good(t, 3.0)
            if how == "bus":
                inputs = replace(inputs, bus_error_t=onset)
            assert not safety.step(t, inputs).enable
            t += self.PERIOD_S
            assert t - cleared < self.RECOVER_HOLD_S + 3 * self.PERIOD_S
        transitions = safety.transitions_copy()
        if expected is EngageState.FAULT:
            assert [(tr.from_state, tr.to_state) for tr in transitions[-2:]] == [
                (EngageState.FAULT, EngageState.DISENGAGED),
                (EngageState.DISENGAGED, EngageState.READY)]
        assert transitions[-1].t - cleared >= self.RECOVER_HOLD_S - EPS
        safety.request_engage()
        assert safety.step(t, self.good(t, 3.0)).enable

    def test_thresholds_themselves_do_not_disengage(self) -> None:
        safety = self.safety()
        t = self.engaged(safety)
        at_limits = replace(self.good(t, self.MODEL_OUTPUT_MAX_DEG),
                            driver_torque=-self.OVERRIDE_TORQUE,
                            e2e_failure_run=self.E2E_FAILURES - 1,
                            e2e_window_failures=self.E2E_WINDOW_FAILURES - 1,
                            frame_t=t - self.CAMERA_TIMEOUT_S + 1e-6,  # float margin at 1.7e9 s
                            prediction_t=t - self.PREDICTION_TIMEOUT_S + 1e-6,
                            state=self.vstate(t, age=self.STATE_TIMEOUT_S),
                            bus_error_t=t - self.BUS_ERROR_HOLD_S - 1e-6)
        cmd = safety.step(t, at_limits)
        assert cmd.enable and cmd.failed == ()

    def test_small_clock_skew_is_not_a_fault(self) -> None:
        """Inputs a few ms ahead of now (camera and CAN clocks agree to that) count as fresh."""
        safety = self.safety()
        t = self.engaged(safety)
        ahead = replace(self.good(t, 3.0), frame_t=t + 0.01, prediction_t=t + 0.01,
                        state=self.vstate(t, age=-0.01))
        cmd = safety.step(t, ahead)
        assert cmd.enable and cmd.failed == ()

    def test_cap_drops_while_engaged_ramp_within_the_rate_limit(self) -> None:
        """The speed (and so the lateral-acceleration cap) changes under an engaged command:
        every step moves at most one rate step, towards the new cap, and reaches it."""
        step = self.MAX_RATE_DEG_S * self.PERIOD_S
        start_speed = 1.0
        for angle in (self.MAX_ANGLE_DEG, 0.5 * self.MAX_ANGLE_DEG, -self.MAX_ANGLE_DEG):
            for new_speed in self.SPEEDS[2:] + (60.0,):
                safety = self.safety()
                t = self.engaged(safety, speed=start_speed, wheel_deg=angle)
                previous = safety.step(t, self.good(t, angle, start_speed, angle)).angle_deg
                assert previous == pytest.approx(angle)
                cap = self.expected_cap(new_speed)
                for _ in range(int(2 * self.MAX_ANGLE_DEG / step) + 3):
                    t += self.PERIOD_S
                    cmd = safety.step(t, self.good(t, angle, new_speed, previous))
                    assert cmd.enable, (angle, new_speed)
                    assert abs(cmd.angle_deg - previous) <= step + 1e-4, (angle, new_speed)
                    over = abs(cmd.angle_deg) - cap
                    assert over <= max(abs(previous) - cap - step, 0.0) + 1e-4  # shrinks
                    previous = cmd.angle_deg
                assert previous == pytest.approx(math.copysign(min(abs(angle), cap), angle),
                                                 abs=1e-4)

    def test_a_commander_fault_faults_at_once_and_holds(self) -> None:
        safety = self.safety()
        t = self.engaged(safety)
        safety.fault(t, "encode failed: ValueError")
        assert safety.state is EngageState.FAULT
        assert safety.transitions_copy()[-1].reason == "commander_error: encode failed: ValueError"
        cmd = safety.step(t, self.good(t, 3.0))
        assert not cmd.enable and Check.COMMANDER_ERROR.value in cmd.failed
        safety.fault(t + self.PERIOD_S, "again")  # already in FAULT: no second transition
        assert [tr.to_state for tr in safety.transitions_copy()].count(EngageState.FAULT) == 1
        t += self.PERIOD_S
        held_until = t + self.BUS_ERROR_HOLD_S
        while t < held_until - 1e-6:
            assert not safety.step(t, self.good(t, 3.0)).enable
            t += self.PERIOD_S
        while safety.state is not EngageState.READY:  # then it recovers like any fault
            safety.step(t, self.good(t, 3.0))
            t += self.PERIOD_S
        safety.shutdown(t)
        safety.fault(t, "after shutdown")  # no transition once shut down
        assert safety.state is EngageState.DISENGAGED

    def test_several_faults_are_all_reported(self) -> None:
        safety = self.safety()
        t = self.engaged(safety)
        inputs = replace(self.bad("kit", t, t), override_flag=True, prediction_angle=math.nan)
        cmd = safety.step(t, inputs)
        assert set(cmd.failed) == {"kit_fault", "driver_override", "model_output_invalid"}
        assert safety.state is EngageState.FAULT  # an override plus a fault is a fault

    # -- operator ----------------------------------------------------------------------------
    def test_disengage_request_and_auto_engage(self) -> None:
        safety = self.safety(auto_engage=True)
        t = self.T0
        while safety.state is not EngageState.ENGAGED:
            safety.step(t, self.good(t))
            t += self.PERIOD_S
        assert safety.transitions_copy()[-1].reason == "auto-engage"
        safety.request_disengage()
        assert not safety.step(t, self.good(t)).enable
        for _ in range(int(2 * self.RECOVER_HOLD_S / self.PERIOD_S)):
            t += self.PERIOD_S
            assert not safety.step(t, self.good(t)).enable  # disarmed: stays off
        assert safety.state is EngageState.READY
        safety.request_engage()
        assert safety.step(t + self.PERIOD_S, self.good(t)).enable
        # after an override, auto-engage resumes by itself once the hold time has passed
        t += 2 * self.PERIOD_S
        assert not safety.step(t, self.bad("flag", t, t)).enable
        assert safety.state is EngageState.DISENGAGED
        while not safety.step(t, self.good(t)).enable:
            t += self.PERIOD_S

    def test_shutdown_transitions_are_logged_and_listened_to(self, caplog) -> None:
        caplog.set_level(logging.INFO, logger="invehicle.control.safety")
        safety = self.safety()
        seen = []
        safety.listeners.append(seen.append)
        t = self.engaged(safety)
        cmd = safety.shutdown(t, self.good(t, 3.0))
        assert not cmd.enable and safety.state is EngageState.DISENGAGED
        assert not safety.step(t + 1, self.good(t + 1, 3.0)).enable  # stays off for good
        assert [tr.to_state for tr in seen] == [EngageState.READY, EngageState.ENGAGED,
                                                EngageState.DISENGAGED]
        assert seen[-1].as_dict() == {"t": t, "from": "engaged", "to": "disengaged",
                                      "reason": "shutdown"}
        assert any("engaged -> disengaged" in r.getMessage() for r in caplog.records)
        safety.shutdown(t + 2)  # idempotent
        assert len(safety.transitions_copy()) == 3
