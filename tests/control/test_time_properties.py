"""Property tests: whatever times arrive (NaN, inf, the future, going backwards), steering
stops within one period of any input going bad, and one bad time never starves the rest.

Hypothesis draws sequences of ticks; at each tick every time input (camera frame, prediction,
each state field, bus error) is fresh, old, NaN, +-inf, a little ahead (clock skew), or far
in the future, and ``now`` itself may jump backwards. The oracle is written out here from the
rules, not read back from the code: a tick may send ENABLE=1 only if every watched time is
finite and within its timeout, at most MAX_FUTURE_S ahead.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from invehicle.camera.frame import Frame
from invehicle.control.limits import load_safety_config
from invehicle.control.safety import EngageState, Safety, SafetyInputs
from invehicle.errors import ConfigError
from invehicle.sync import FrameStateAligner
from invehicle.timecheck import MAX_FUTURE_S, age_s, check_clock_offset
from invehicle.vehicle.state import COMPONENTS, VehicleState

CFG = load_safety_config(auto_engage=True, recover_hold_s=0.0)
PERIOD = CFG.command_period_s
T0 = 1_700_000_000.0

# how a time input relates to now: (kind, offset in s or a special value)
KINDS = st.sampled_from(["fresh", "old", "nan", "inf", "-inf", "skew", "future", "far_future"])


def time_of(kind: str, now: float, timeout: float) -> float:
    return {"fresh": now - 0.2 * timeout, "old": now - 2.0 * timeout, "nan": math.nan,
            "inf": math.inf, "-inf": -math.inf, "skew": now + 0.5 * MAX_FUTURE_S,
            "future": now + 2 * MAX_FUTURE_S, "far_future": now + 3600.0}[kind]


def ok(kind: str) -> bool:
    return kind in ("fresh", "skew")


TICK = st.fixed_dictionaries({"frame": KINDS, "prediction": KINDS, "angle": KINDS,
                              "speed": KINDS, "torque": KINDS,
                              "bus": st.sampled_from(["none", "none", "old", "nan",
                                                      "future", "fresh"]),
                              "back": st.booleans()})


def inputs(now: float, tick: dict) -> SafetyInputs:
    ages = {f: now - time_of(tick[f], now, CFG.state_timeout_s)
            for f in ("angle", "speed", "torque")}
    state = VehicleState(now, 0.01, 0.0, 12.0, 0.0, 0.0, std={c: 0.01 for c in COMPONENTS},
                         age=ages)
    bus = None if tick["bus"] == "none" else time_of(tick["bus"], now, CFG.bus_error_hold_s)
    return SafetyInputs(state=state, driver_torque=0.0,
                        frame_t=time_of(tick["frame"], now, CFG.camera_timeout_s),
                        prediction_t=time_of(tick["prediction"], now, CFG.prediction_timeout_s),
                        prediction_angle=0.02, bus_error_t=bus)


@settings(max_examples=150, deadline=None)
@given(st.lists(TICK, min_size=1, max_size=40))
def test_any_bad_time_disengages_at_that_very_tick(ticks):
    safety = Safety(CFG, 2.0)
    now = T0
    fresh = {"frame": "fresh", "prediction": "fresh", "angle": "fresh", "speed": "fresh",
             "torque": "fresh", "bus": "none", "back": False}
    while safety.state is not EngageState.ENGAGED:  # start from steering
        safety.step(now, inputs(now, fresh))
        now += PERIOD
    for tick in ticks:
        now += -0.5 if tick["back"] else PERIOD  # the clock may also step backwards
        cmd = safety.step(now, inputs(now, tick))
        times_ok = all(ok(tick[k]) for k in ("frame", "prediction", "angle", "speed", "torque"))
        bus_ok = tick["bus"] in ("none", "old")
        if cmd.enable:
            assert times_ok and bus_ok, (tick, cmd.failed)
        if not (times_ok and bus_ok):
            assert not cmd.enable and safety.state is not EngageState.ENGAGED


@given(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True,
                                                                   allow_infinity=True))
def test_ages_are_never_negative_and_bad_times_are_infinitely_old(now, t):
    age = age_s(now, t)
    assert age >= 0.0
    if not math.isfinite(now - t) or t - now > MAX_FUTURE_S:
        assert age == math.inf


class Track:
    """A state source that knows every time (the aligner only asks it at frame times)."""

    def state_at(self, t: float) -> VehicleState:
        return VehicleState(t, 0.0, 0.0, 10.0, 0.0, 0.0, std={c: 0.01 for c in COMPONENTS},
                            age={"angle": 0.0, "speed": 0.0, "torque": 0.0})


FRAME_KINDS = st.sampled_from(["next", "next", "next", "future", "far_future", "backward",
                               "duplicate", "old"])


@settings(max_examples=150, deadline=None)
@given(st.lists(FRAME_KINDS, min_size=1, max_size=60))
def test_the_aligner_drops_bad_frame_times_and_keeps_the_good_ones_flowing(kinds):
    now = [T0]
    aligner = FrameStateAligner(Track(), mode="live", offset_s=0.0, clock=lambda: now[0])
    last_good_ns: int | None = None
    for k, kind in enumerate(kinds):
        now[0] = T0 + 0.05 * (k + 1)
        good_ns = int(round((now[0] - 0.03) * 1e9))
        capture = {"next": good_ns, "future": good_ns + int(2 * MAX_FUTURE_S * 1e9) + 30_000_000,
                   "far_future": good_ns + 3600 * 10**9,
                   "backward": (last_good_ns or good_ns) - 10**9,
                   "duplicate": last_good_ns if last_good_ns is not None else good_ns,
                   "old": good_ns - 10**9}[kind]
        frame = Frame(capture_ns=capture, image=np.zeros((2, 2, 3), np.uint8), seq=k)
        aligned = aligner.align(frame)
        if kind == "next":
            # every good frame passes, whatever came before it
            assert aligned is not None and aligned.t == capture / 1e9
            last_good_ns = capture
        elif kind in ("future", "far_future"):
            assert aligned is None  # never passed on, never "the previous frame"
        elif kind in ("backward", "old"):
            assert aligned is None
        if aligned is not None:  # what is passed on is neither from the future nor stale
            assert 0.0 <= aligned.latency_s <= aligner.max_late_s
    assert sum(aligner.counts.values()) >= len(kinds)


def test_the_aligner_refuses_an_offset_or_lateness_that_cannot_be_right():
    for offset in (math.nan, math.inf, -math.inf, 1e9, 3600.0):
        try:
            FrameStateAligner(Track(), offset_s=offset)
        except ConfigError as exc:
            assert "not a plausible camera-to-CAN offset" in str(exc)
        else:
            raise AssertionError(f"offset {offset} accepted")
    for late in (0.0, -1.0, math.nan, math.inf):
        try:
            FrameStateAligner(Track(), offset_s=0.0, max_late_s=late)
        except ConfigError:
            pass
        else:
            raise AssertionError(f"max_late_s {late} accepted")
    assert check_clock_offset(0.25, "x") == 0.25
    try:
        check_clock_offset("0.25", "calib: clock.camera_to_can_offset_s")
    except ConfigError as exc:
        assert str(exc) == ("calib: clock.camera_to_can_offset_s: expected a number of "
                            "seconds, got '0.25'")
    else:
        raise AssertionError("a string offset accepted")


def test_a_broken_clock_makes_every_frame_late():
    aligner = FrameStateAligner(Track(), offset_s=0.0, clock=lambda: math.nan)
    frame = Frame(capture_ns=int(T0 * 1e9), image=np.zeros((2, 2, 3), np.uint8), seq=0)
    assert aligner.align(frame) is None and aligner.counts["late"] == 1
