"""Profiles for anyone's car: optional fields, units as DBCs spell them, scale, sign-magnitude,
and the example profile of the docs' walk-through."""

from __future__ import annotations

import copy
import math
import tomllib

import can
import pytest
import tomli_w

from invehicle.bus.validate import DecodedFrame
from invehicle.paths import calib_dir
from invehicle.vehicle.profile import load_profile
from invehicle.vehicle.state import StateEstimator
from invehicle.vehicle.stream import StateStream
from invehicle.vehicle.units import canonical

DBW_RAW = tomllib.loads((calib_dir() / "vehicles" / "dbw.toml").read_text())


def _profile(tmp_path, mutate):
    raw = copy.deepcopy(DBW_RAW)
    mutate(raw)
    path = tmp_path / "car.toml"
    path.write_text(tomli_w.dumps(raw))
    return load_profile(path)


def _without_torque(raw):
    del raw["fields"]["torque"], raw["override"]


def test_a_car_without_a_torque_signal(tmp_path):
    profile = _profile(tmp_path, _without_torque)
    assert set(profile.fields) == {"angle", "speed"} and profile.override_torque is None
    assert "override" in profile.flags  # the driver override comes from the kit's flag
    stream = StateStream(profile, channels=None)
    assert stream.updates == {"angle": 0, "speed": 0}
    # the estimator reports no torque age, so the state is not stale for ever
    estimator = StateEstimator(profile)
    assert estimator.params.fields == ("angle", "speed")
    from invehicle.vehicle.fields import FieldUpdate

    estimator.update(FieldUpdate(1.0, "angle", 0.1, "SteerReport1", None))
    estimator.update(FieldUpdate(1.0, "speed", 5.0, "VehicleVelocity", None))
    assert set(estimator.latest().age) == {"angle", "speed"}
    assert StateEstimator(load_profile("dbw")).params.fields == ("angle", "speed", "torque")


def test_only_one_field_is_enough_for_decoding(tmp_path):
    def angle_only(raw):
        _without_torque(raw)
        del raw["fields"]["speed"], raw["command"]
    profile = _profile(tmp_path, angle_only)
    assert set(profile.fields) == {"angle"} and profile.command is None


@pytest.mark.parametrize("spelling, unit", [
    ("degrees", "deg"), ("Degree", "deg"), ("°", "deg"), ("°Grad", "deg"), ("deg", "deg"),
    ("kph", "km/h"), ("KM/H", "km/h"), ("Unit_KiloMeterPerHour", "km/h"), ("MPH", "mph"),
    ("rpm", "rpm"), ("U/min", "rpm"), ("N.m", "Nm"), ("Nm", "Nm"), ("rad", "rad"),
    ("furlong", None)])
def test_common_unit_spellings(spelling, unit):
    assert canonical(spelling) == unit


def test_a_stated_unit_or_scale_wins_over_the_dbcs_text(tmp_path):
    profile = _profile(tmp_path, lambda raw: raw["fields"]["angle"].update(unit="degrees"))
    assert profile.fields["angle"].factor == pytest.approx(math.pi / 180)
    profile = _profile(tmp_path, lambda raw: raw["fields"]["angle"].update(unit="rad"))
    assert profile.fields["angle"].factor == 1.0  # the DBC says deg; the profile decides

    def rpm_wheel(raw):  # a wheel speed read in rpm: m/s per rpm from a 0.33 m tyre
        raw["fields"]["speed"].pop("unit")
        raw["fields"]["speed"]["scale"] = 2 * math.pi * 0.33 / 60
    profile = _profile(tmp_path, rpm_wheel)
    rule = profile.fields["speed"]
    assert rule.unit == "scale" and rule.si_unit == "m/s"
    assert rule.factor == pytest.approx(0.0345575, rel=1e-5)


def test_sign_magnitude_angle_of_the_example_vw_profile():
    """Lenkwinkel_1 carries the angle as a magnitude (LW1_LRW, 0.04375 deg) and a sign bit.
    The first payload is a real Passat B6 frame (wheel straight, sign set: -0); the others are
    encoded here with the DBC."""
    profile = load_profile("vw_passat_pq")
    assert profile.fields["angle"].sign_signal == "LW1_LRW_Sign"
    assert profile.fields["angle"].unit == "deg"  # the DBC's "°Grad", read as UTF-8
    assert profile.fields["torque"].sign_signal == "LH3_LMSign"
    message = profile.db.get_message_by_name("Lenkwinkel_1")
    payloads = [(bytes.fromhex("00800080807A0085"), 0.0)]
    for degrees in (12.25, -12.25, -1433.5):
        values = {s.name: 0 for s in message.signals}
        values.update(LW1_LRW=abs(degrees), LW1_LRW_Sign=int(degrees < 0))
        payloads.append((message.encode(values, strict=False), degrees))
    stream = StateStream(profile, channels=None)
    for k, (payload, degrees) in enumerate(payloads):
        msg = can.Message(timestamp=1.0 + k * 0.01, arbitration_id=0x0C2, is_extended_id=False,
                          data=payload, channel="can0")
        verdict, updates = stream.feed(msg)
        assert isinstance(verdict, DecodedFrame), verdict
        (update,) = updates
        assert math.degrees(update.value) == pytest.approx(degrees, abs=0.022)


def test_the_passat_checksums_pass_and_a_flip_fails():
    profile = load_profile("vw_passat_pq")
    stream = StateStream(profile, channels=None)
    frames = ["BFC0720D0000", "ABD0760D0000", "9FE0720D0000", "9AF0670D0000"]  # Lenkhilfe_3
    for k, payload in enumerate(frames):
        msg = can.Message(timestamp=1.0 + k * 0.01, arbitration_id=0x0D0, is_extended_id=False,
                          data=bytes.fromhex(payload))
        verdict, updates = stream.feed(msg)
        assert isinstance(verdict, DecodedFrame) and updates[0].field == "torque"
    bad = can.Message(timestamp=2.0, arbitration_id=0x0D0, is_extended_id=False,
                      data=bytes.fromhex("BF00720D0000"))
    assert stream.feed(bad)[0].reason.value == "bad_crc"
