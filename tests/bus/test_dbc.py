"""The DBC files: strict loading, cantools' own CLI, encode/decode round trips, bad DBCs."""

from __future__ import annotations

import re
import subprocess
import sys

import cantools
import pytest
from hypothesis import given
from hypothesis import strategies as st

from invehicle.bus.codec import FrameEncoder, MessageCodec
from invehicle.bus.dbc import load_dbc
from invehicle.bus.validate import DecodedFrame, FrameValidator
from invehicle.errors import DbcError
from invehicle.paths import dbc_dir

from .helpers import fuzz_settings

DBW = dbc_dir() / "dbw.dbc"
TOYOTA = dbc_dir() / "toyota_nodsu_pt.dbc"


def test_dbw_dbc_loads_with_cantools_in_strict_mode():
    db = cantools.database.load_file(str(DBW), strict=True)
    ids = {m.name: (m.frame_id, m.length, m.is_extended_frame) for m in db.messages}
    assert ids == {"SteerCmd": (0x210, 8, False), "SteerReport1": (0x100, 8, False),
                   "VehicleVelocity": (0x107, 8, False)}
    cycle = {m.name: m.cycle_time for m in db.messages}
    assert cycle == {"SteerCmd": 20, "SteerReport1": 10, "VehicleVelocity": 20}


def test_dbw_layout_matches_the_kit_structs():
    """Bit positions from vehicle-bus.md (DBW2 structs), signal by signal."""
    db = load_dbc(DBW)
    layout = {(m.name, s.name): (s.start, s.length, s.is_signed, s.scale)
              for m in db.messages for s in m.signals}
    assert layout[("SteerCmd", "CMD_ANGLE")] == (0, 16, True, 0.1)
    assert layout[("SteerCmd", "CMD_TYPE")] == (16, 4, False, 1)
    assert layout[("SteerCmd", "ENABLE")][:2] == (20, 1)
    assert layout[("SteerCmd", "RATE_LIMIT")] == (24, 8, False, 4)
    assert layout[("SteerCmd", "ACCEL_LIMIT")] == (32, 8, False, 100)
    assert layout[("SteerCmd", "RC")][:2] == (52, 4)
    assert layout[("SteerReport1", "ANGLE")] == (0, 14, True, 0.1)
    assert layout[("SteerReport1", "TORQUE")] == (32, 8, True, 0.0625)
    assert layout[("SteerReport1", "OVERRIDE_ACTIVE")][:2] == (45, 1)
    assert layout[("SteerReport1", "FAULT")][:2] == (50, 1)
    assert layout[("SteerReport1", "RC")][:2] == (54, 2)
    assert layout[("VehicleVelocity", "VEH_VEL_BRK")] == (0, 16, True, 0.01)
    for message in ("SteerCmd", "SteerReport1", "VehicleVelocity"):
        assert layout[(message, "CRC")][:2] == (56, 8)


def test_cantools_dump_shows_the_three_messages():
    proc = subprocess.run([sys.executable, "-m", "cantools", "dump", str(DBW)],
                          capture_output=True, text=True, timeout=60, check=True)
    for name, frame_id in (("SteerCmd", "0x210"), ("SteerReport1", "0x100"),
                           ("VehicleVelocity", "0x107")):
        assert re.search(rf"Name:\s+{name}\n\s+Id:\s+{frame_id}\n\s+Length:\s+8 bytes",
                         proc.stdout), name


def test_toyota_dbc_is_vendored_with_its_licence():
    licence = (dbc_dir() / "LICENSE.opendbc").read_text()
    assert "Comma.ai" in licence and "Permission is hereby granted, free of charge" in licence
    db = load_dbc(TOYOTA, strict=False)
    assert db.get_message_by_frame_id(0x2E4).name == "STEERING_LKA"
    with pytest.raises(DbcError, match="toyota_nodsu_pt.dbc"):
        load_dbc(TOYOTA, strict=True)  # its signals overlap: strict mode names the file


_ANGLE = st.integers(-8191, 8191).map(lambda r: r / 10)  # 0.1 deg steps; -8192 = invalid
_TORQUE = st.integers(-128, 127).map(lambda r: r / 16)
_BIT = st.integers(0, 1)


@fuzz_settings(300)
@given(angle=_ANGLE, torque=_TORQUE, override=_BIT, fault=_BIT, n=st.integers(1, 9))
def test_steer_report_round_trip_through_codec_and_validator(dbw, angle, torque, override, fault,
                                                             n):
    codec = dbw.codec()
    encoder = FrameEncoder(codec, channel="can0")
    validator = FrameValidator(codec)
    signals = {"ANGLE": angle, "LIMITING_VALUE": 0, "LIMITING_RATE": 0, "CMD_TYPE": 2,
               "CMD_ANGLE": -angle, "TORQUE": torque, "EXTERNAL_CONTROL": 1,
               "OVERRIDE_ACTIVE": override, "OVERRIDE_OTHER": 0, "OVERRIDE_LATCHED": 0,
               "READY": 1, "ENABLED": 1, "FAULT": fault, "TIMEOUT": 0, "BAD_CRC": 0, "BAD_RC": 0}
    for k in range(n):  # n frames in a row: counter and CRC right every time
        frame = encoder.frame("SteerReport1", signals, timestamp=0.01 * k)
        verdict = validator.check(frame)
        assert isinstance(verdict, DecodedFrame), verdict
        got = verdict.signals
        assert got["ANGLE"] == pytest.approx(angle) and got["CMD_ANGLE"] == pytest.approx(-angle)
        assert got["TORQUE"] == torque and got["OVERRIDE_ACTIVE"] == override
        assert got["FAULT"] == fault and got["RC"] == k % 4
        assert frame.data[7] == codec.encode("SteerReport1", signals, counter=k)[7]


@fuzz_settings(200)
@given(angle=st.integers(-32767, 32767).map(lambda r: r / 10), enable=_BIT,
       rate=st.integers(0, 255), counter=st.integers(0, 15))
def test_steer_cmd_round_trip_and_crc_over_id_and_bytes(dbw, angle, enable, rate, counter):
    from invehicle.bus.e2e import crc8_j1850

    codec = MessageCodec(dbw.db, dbw.e2e)
    data = codec.encode("SteerCmd", {"CMD_ANGLE": angle, "CMD_TYPE": 2, "ENABLE": enable,
                                     "CLEAR": 0, "IGNORE": 0, "RATE_LIMIT": rate * 4,
                                     "ACCEL_LIMIT": 0}, counter=counter)
    assert data[7] == crc8_j1850(b"\x02\x10" + data[:7])  # ID 0x210 big-endian, bytes 0..6
    assert (data[6] >> 4) == counter  # bits 52-55
    decoded = dbw.db.get_message_by_name("SteerCmd").decode(data, decode_choices=False)
    assert decoded["CMD_ANGLE"] == pytest.approx(angle)
    assert decoded["ENABLE"] == enable and decoded["RATE_LIMIT"] == rate * 4


def test_velocity_round_trip(dbw):
    codec = dbw.codec()
    data = codec.encode("VehicleVelocity", {"VEH_VEL_BRK": 72.0, "VEH_VEL_PRPL": 71.99,
                                            "DIR_SRC": 1}, counter=3)
    decoded = dbw.db.get_message_by_name("VehicleVelocity").decode(data)
    assert decoded["VEH_VEL_BRK"] == pytest.approx(72.0) and decoded["RC"] == 3


@pytest.mark.parametrize("text, line", [
    ('VERSION ""\n\nBO_ 256 A: 8 X\n SG_ S : 0|8@1+ (1,0) [0|255] "" X\n SG_ broken\n', 5),
    ('VERSION ""\nBO_ 256 A: 8 X\n SG_ S : 0|8@1+ (1,0 [0|255] "" X\n', 3),
    ('VERSION ""\nBO_ twofiftysix A: 8 X\n', 2),
    # cantools alone would drop this signal without a word (no receiver):
    ('VERSION ""\nBO_ 256 A: 8 X\n SG_ S : 0|8@1+ (1,0) [0|255] ""\n', 3),
    # cantools names the signal but no line:
    ('VERSION ""\nBO_ 256 A: 8 X\n SG_ S : 0|8@1+ (1,0) [0|255] "" X\n'
     ' SG_ T : 99|8@1+ (1,0) [0|255] "" X\n', 4),
])
def test_malformed_dbc_is_one_line_naming_file_and_line(tmp_path, text, line):
    path = tmp_path / "bad.dbc"
    path.write_text(text)
    with pytest.raises(DbcError) as err:
        load_dbc(path)
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith(f"{path}:{line}: invalid DBC")


def test_overlapping_signals_fail_strict_mode_naming_the_file(tmp_path):
    path = tmp_path / "overlap.dbc"
    path.write_text('VERSION ""\nBO_ 256 A: 8 X\n SG_ S : 0|8@1+ (1,0) [0|255] "" X\n'
                    ' SG_ T : 4|8@1+ (1,0) [0|255] "" X\n')
    with pytest.raises(DbcError, match=r"overlap\.dbc:4: invalid DBC: .*overlapping"):
        load_dbc(path)
    assert load_dbc(path, strict=False).messages[0].name == "A"


def test_missing_empty_and_binary_dbc_files(tmp_path):
    with pytest.raises(DbcError, match="not found"):
        load_dbc(tmp_path / "absent.dbc")
    (tmp_path / "empty.dbc").write_text('VERSION ""\n')
    with pytest.raises(DbcError, match="no CAN messages"):
        load_dbc(tmp_path / "empty.dbc")
    (tmp_path / "bin.dbc").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(DbcError, match=r"bin\.dbc"):
        load_dbc(tmp_path / "bin.dbc")
