"""Vehicle profiles: the shipped ones load; every kind of mistake is one line naming its key."""

from __future__ import annotations

import copy
import math
import tomllib

import pytest
import tomli_w

from invehicle.errors import ConfigError
from invehicle.paths import calib_dir
from invehicle.vehicle.profile import load_profile

DBW_RAW = tomllib.loads((calib_dir() / "vehicles" / "dbw.toml").read_text())


def test_shipped_profiles_load_with_their_e2e_and_fields(dbw, rav4):
    assert dbw.e2e["SteerReport1"].checksum == "j1850"
    assert dbw.e2e["SteerReport1"].timeout_s == pytest.approx(0.1)
    assert dbw.codec().spec("VehicleVelocity").timeout_s == pytest.approx(0.2)
    assert dbw.fields["angle"].factor == pytest.approx(math.pi / 180)
    assert dbw.fields["speed"].si_unit == "m/s" and dbw.fields["speed"].invalid == -327.68
    assert set(dbw.flags) == {"override", "kit_fault"}
    assert dbw.command is not None and dbw.command.message == "SteerCmd"
    assert rav4.channels == ("can0",)
    assert rav4.e2e["STEERING_LKA"].checksum == "toyota"
    assert rav4.e2e["STEERING_LKA"].counter_policy == "increment"
    assert rav4.fields["speed"].combine == "mean" and len(rav4.fields["speed"].signals) == 4
    # a Toyota message without CHECKSUM gets no checksum from the defaults
    assert rav4.e2e["STEER_ANGLE_SENSOR"].checksum is None


def _set(path: str, value):
    def mutate(raw):
        *parents, last = path.split(".")
        node = raw
        for key in parents:
            node = node.setdefault(key, {})
        node[last] = value
    return mutate


def _delete(path: str):
    def mutate(raw):
        *parents, last = path.split(".")
        node = raw
        for key in parents:
            node = node[key]
        del node[last]
    return mutate


MISTAKES = [
    # (what is wrong, mutation, the key the error must name)
    ("unknown top-level key", _set("chanels", ["can0"]), "chanels"),
    ("name missing", _delete("name"), "name"),
    ("name empty", _set("name", " "), "name"),
    ("name not a string", _set("name", 3), "name"),
    ("dbc missing", _delete("dbc"), "dbc"),
    ("dbc file absent", _set("dbc", "nope.dbc"), "dbc"),
    ("dbc_strict not a bool", _set("dbc_strict", "yes"), "dbc_strict"),
    ("channels not a list", _set("channels", "can0"), "channels"),
    ("channels empty", _set("channels", []), "channels"),
    ("channels hold a number", _set("channels", [0]), "channels"),
    ("e2e_defaults not a table", _set("e2e_defaults", "j1850"), "e2e_defaults"),
    ("e2e_defaults unknown key", _set("e2e_defaults.crc", "j1850"), "e2e_defaults.crc"),
    ("unknown checksum scheme", _set("e2e_defaults.checksum", "crc32"), "e2e_defaults.checksum"),
    ("checksum not a string", _set("e2e_defaults.checksum", 8), "e2e_defaults.checksum"),
    ("bad counter policy", _set("e2e_defaults.counter_policy", "any"),
     "e2e_defaults.counter_policy"),
    ("unknown message", _set("messages.SteerReport2", {"period_ms": 10}),
     "messages.SteerReport2"),
    ("message table not a table", _set("messages.SteerReport1", 10), "messages.SteerReport1"),
    ("message typo key", _set("messages.SteerReport1.perod_ms", 10),
     "messages.SteerReport1.perod_ms"),
    ("period not positive", _set("messages.SteerReport1.period_ms", 0),
     "messages.SteerReport1.period_ms"),
    ("period a string", _set("messages.SteerReport1.period_ms", "10"),
     "messages.SteerReport1.period_ms"),
    ("timeout a bool", _set("messages.SteerReport1.timeout_ms", True),
     "messages.SteerReport1.timeout_ms"),
    ("checksum signal absent", _set("messages.SteerReport1.checksum_signal", "CRC8"),
     "messages.SteerReport1.checksum_signal"),
    ("counter signal absent", _set("messages.VehicleVelocity.counter_signal", "COUNTER"),
     "messages.VehicleVelocity.counter_signal"),
    ("checksum signal not one byte", _set("messages.SteerReport1.checksum_signal", "RC"),
     "SteerReport1"),
    ("fields missing", _delete("fields"), "fields"),
    ("no field at all", _set("fields", {}), "fields"),
    ("an override without the torque field", _delete("fields.torque"),
     "override.driver_torque_nm"),
    ("unknown field", _set("fields.yaw", {"message": "SteerReport1", "signals": ["ANGLE"]}),
     "fields.yaw"),
    ("field not a table", _set("fields.angle", "ANGLE"), "fields.angle"),
    ("field typo key", _set("fields.angle.signal", ["ANGLE"]), "fields.angle.signal"),
    ("field message absent", _set("fields.angle.message", "SteerReport"),
     "fields.angle.message"),
    ("field message missing", _delete("fields.angle.message"), "fields.angle.message"),
    ("field signals empty", _set("fields.angle.signals", []), "fields.angle.signals"),
    ("field signals not a list", _set("fields.angle.signals", "ANGLE"), "fields.angle.signals"),
    ("field signal not a name", _set("fields.angle.signals", [1]), "fields.angle.signals"),
    ("field signal absent", _set("fields.angle.signals", ["ANGEL"]), "fields.angle.signals"),
    ("field units differ", _set("fields.angle.signals", ["ANGLE", "TORQUE"]),
     "fields.angle.signals"),
    ("bad combine", _set("fields.speed.combine", "max"), "fields.speed.combine"),
    ("unknown unit", _set("fields.angle.unit", "furlong"), "fields.angle.unit"),
    ("unit of another dimension", _set("fields.angle.unit", "km/h"), "fields.angle.unit"),
    ("speed in rpm needs a scale", _set("fields.speed.unit", "rpm"), "fields.speed.unit"),
    ("scale and unit together", _set("fields.speed.scale", 0.5), "fields.speed.scale"),
    ("scale zero", _set("fields.angle", {"message": "SteerReport1", "signals": ["ANGLE"],
                                         "scale": 0}), "fields.angle.scale"),
    ("sign signal absent", _set("fields.angle.sign_signal", "SIGN"), "fields.angle.sign_signal"),
    ("sign signal is the value", _set("fields.angle.sign_signal", "ANGLE"),
     "fields.angle.sign_signal"),
    ("data_id out of range", _set("messages.SteerReport1.data_id", 300),
     "messages.SteerReport1.data_id"),
    ("data_id of 3", _set("messages.SteerReport1.data_id", [1, 2, 3]),
     "messages.SteerReport1.data_id"),
    ("steering without any override", lambda raw: (raw.pop("override"), raw["fields"].pop(
        "torque"), raw["flags"].pop("override")), "command"),
    ("invalid not a number", _set("fields.angle.invalid", "-819.2"), "fields.angle.invalid"),
    ("flag not a table", _set("flags.override", "OVERRIDE_ACTIVE"), "flags.override"),
    ("flag typo key", _set("flags.override.sig", "X"), "flags.override.sig"),
    ("flag signal absent", _set("flags.override.signal", "OVERRIDE"), "flags.override.signal"),
    ("flag message absent", _set("flags.override.message", "Nope"), "flags.override.message"),
    ("flag named like a field", _set("flags.angle", {"message": "SteerReport1",
                                                     "signal": "FAULT"}), "flags.angle"),
    ("command typo key", _set("command.enable", "ENABLE"), "command.enable"),
    ("command kind", _set("command.kind", "curvature"), "command.kind"),
    ("command value signal absent", _set("command.value_signal", "CMD"), "command.value_signal"),
    ("command enable signal absent", _set("command.enable_signal", "EN"),
     "command.enable_signal"),
    ("command fixed signal absent", _set("command.fixed.NOPE", 1), "command.fixed.NOPE"),
    ("command fixed not a number", _set("command.fixed.CLEAR", "0"), "command.fixed.CLEAR"),
    ("override typo key", _set("override.driver_torque", 2.0), "override.driver_torque"),
    ("override not a number", _set("override.driver_torque_nm", "2"),
     "override.driver_torque_nm"),
    ("override not positive", _set("override.driver_torque_nm", -1.0),
     "override.driver_torque_nm"),
    # numbers that load as numbers but would switch a protection off
    ("override beyond any driver", _set("override.driver_torque_nm", 1e300),
     "override.driver_torque_nm"),
    ("override nan", _set("override.driver_torque_nm", math.nan), "override.driver_torque_nm"),
    ("override inf", _set("override.driver_torque_nm", math.inf), "override.driver_torque_nm"),
    ("period tiny", _set("messages.SteerReport1.period_ms", 1e-9),
     "messages.SteerReport1.period_ms"),
    ("timeout inf", _set("messages.SteerReport1.timeout_ms", math.inf),
     "messages.SteerReport1.timeout_ms"),
    ("timeout huge", _set("messages.SteerReport1.timeout_ms", 1e300),
     "messages.SteerReport1.timeout_ms"),
    ("timeout shorter than the period", _set("messages.SteerReport1.timeout_ms", 5),
     "messages.SteerReport1.timeout_ms"),
    ("no e2e_defaults: state messages unprotected", _delete("e2e_defaults"),
     "messages.SteerReport1"),
    ("e2e neither none nor absent", _set("e2e", "off"), "e2e"),
    ("message e2e neither none nor absent", _set("messages.SteerReport1.e2e", "off"),
     "messages.SteerReport1.e2e"),
    ("command fixed nan", _set("command.fixed.CLEAR", math.nan), "command.fixed.CLEAR"),
    ("command fixed out of the DBC's range", _set("command.fixed.CMD_TYPE", 99999),
     "command.fixed"),
    ("command fixed sets the enable signal", _set("command.fixed.ENABLE", 1),
     "command.fixed.ENABLE"),
]


@pytest.mark.parametrize("what, mutate, key", MISTAKES, ids=[m[0] for m in MISTAKES])
def test_a_bad_profile_is_one_line_naming_the_key(tmp_path, what, mutate, key):
    raw = copy.deepcopy(DBW_RAW)
    mutate(raw)
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(raw))
    with pytest.raises(ConfigError) as err:
        load_profile(path)
    message = str(err.value)
    assert "\n" not in message, what
    assert message.startswith(f"{path}: "), message
    assert key in message, message


def test_invalid_toml_names_the_file_and_line(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text('name = "x"\ndbc = \n')
    with pytest.raises(ConfigError, match=r"broken\.toml: invalid TOML: .*line 2"):
        load_profile(path)


def test_unknown_profile_lists_the_known_ones():
    with pytest.raises(ConfigError, match=r"'lincoln' not found \(known: .*dbw.*toyota_rav4"):
        load_profile("lincoln")


def test_unprotected_state_messages_must_be_declared(tmp_path):
    raw = copy.deepcopy(DBW_RAW)
    del raw["e2e_defaults"]
    raw["e2e"] = "none"  # the whole profile, explicitly
    raw["command"]["fixed"].update(RC=0, CRC=0)  # nothing fills them now
    path = tmp_path / "open.toml"
    path.write_text(tomli_w.dumps(raw))
    profile = load_profile(path)
    assert profile.unprotected == {"SteerReport1", "VehicleVelocity"}
    assert load_profile("dbw").unprotected == frozenset()
    assert load_profile("toyota_rav4").unprotected == {"STEER_ANGLE_SENSOR", "WHEEL_SPEEDS"}


def test_unchanged_copy_loads(tmp_path):
    """The mutations above start from a profile that is itself valid."""
    path = tmp_path / "ok.toml"
    path.write_text(tomli_w.dumps(DBW_RAW))
    assert load_profile(path).name == "dbw"
