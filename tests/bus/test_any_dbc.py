"""Any DBC, no profile: loading what cantools loads, and decode/dump --dbc equal to cantools."""

from __future__ import annotations

import json
import math

import cantools
import pytest

from invehicle.bus.dbc import detect_encoding, load_dbc, load_dbc_report
from invehicle.bus.inspect import inspect_dbc
from invehicle.bus.logio import LogReader
from invehicle.errors import ConfigError, DbcError
from invehicle.paths import dbc_dir, project_root
from invehicle.vehicle.profile import load_profile

from .helpers import EXCERPT
from .test_cli import invehicle

FIXTURES = project_root() / "tests" / "fixtures"
OPENDBC = FIXTURES / "opendbc"
TOYOTA = dbc_dir() / "toyota_nodsu_pt.dbc"
_DBC = ('VERSION ""\nNS_ :\nBS_:\nBU_: X\nBO_ 256 A: 8 X\n'
        ' SG_ ANGLE : 0|16@1+ (0.1,0) [0|6553.5] "{unit}" X\n'
        ' SG_ GPS : 16|32@1+ (0.001,0) [0|4294967.295] "s" X\n')


def test_encoding_is_detected_cp1252_and_utf8(tmp_path):
    cp = tmp_path / "cp.dbc"
    cp.write_bytes(_DBC.format(unit="°Grad").encode("cp1252"))
    utf = tmp_path / "utf.dbc"
    utf.write_bytes(_DBC.format(unit="°Grad").encode("utf-8"))
    for path, encoding in ((cp, "cp1252"), (utf, "utf-8")):
        report = load_dbc_report(path)
        assert report.encoding == encoding
        assert report.db.messages[0].signals[0].unit == "°Grad"  # not 'Â°Grad'
    assert detect_encoding(b"\xef\xbb\xbfVERSION") == "utf-8-sig"
    assert detect_encoding(bytes([0x81, 0x8D])) == "latin-1"  # undefined in cp1252
    pq = load_dbc(OPENDBC / "vw_pq.dbc", strict=False)
    assert pq.get_message_by_name("Lenkwinkel_1").get_signal_by_name("LW1_LRW").unit == "°Grad"


def test_what_cantools_loads_loads_multiplexing_included():
    # vw_pq.dbc:394 is "SG_ MO2_Mp_Code m : ...", a multiplexer cantools accepts
    line = (OPENDBC / "vw_pq.dbc").read_text(encoding="utf-8").splitlines()[393]
    assert " m : " in line
    ours = load_dbc(OPENDBC / "vw_pq.dbc", strict=False)
    theirs = cantools.database.load_file(str(OPENDBC / "vw_pq.dbc"), strict=False,
                                         encoding="utf-8")
    assert [m.name for m in ours.messages] == [m.name for m in theirs.messages]
    assert ours.get_message_by_name("Motor_2").get_signal_by_name("MO2_Getr_Code") \
        .multiplexer_ids == [2]


def test_strict_refusal_names_file_line_and_the_profile_key(tmp_path):
    profile = tmp_path / "car.toml"
    profile.write_text(f'name = "car"\ndbc = "{OPENDBC / "vw_mqb.dbc"}"\ne2e = "none"\n'
                       '[fields.speed]\nmessage = "ESP_19"\nsignals = ["ESP_VL_Radgeschw_02"]\n')
    with pytest.raises(ConfigError) as err:
        load_profile(profile)
    text = str(err.value)
    assert "vw_mqb.dbc:91: invalid DBC" in text and "overlapping" in text
    assert "set dbc_strict = false in the profile to load it anyway" in text
    profile.write_text(profile.read_text().replace('e2e = "none"',
                                                   'e2e = "none"\ndbc_strict = false'))
    assert load_profile(profile).fields["speed"].unit == "km/h"


def test_lenient_loading_leaves_out_comments_and_flags_29_bit_ids():
    path = OPENDBC / "honda_civic_hatchback_ex_2017_can_generated.dbc"
    with pytest.raises(DbcError, match=r"_generated\.dbc:\d+: invalid DBC"):
        load_dbc(path)  # strict: cantools' refusal, with its line
    report = load_dbc_report(path, strict=False)
    assert any("left out, cantools cannot use it: 'CM_ SG_ 304" in s for s in report.skipped)
    assert any("read as 29-bit IDs" in s for s in report.skipped)
    hud = report.db.get_message_by_name("LKAS_HUD_A")
    assert hud.frame_id == 0x33DA and hud.is_extended_frame


def test_the_opendbc_fixtures_of_six_makes_load_with_their_e2e():
    expected = {"vw_mqb.dbc": "vw_mqb", "vw_pq.dbc": "vw_pq",
                "honda_civic_hatchback_ex_2017_can_generated.dbc": "honda",
                "subaru_global_2017_generated.dbc": "subaru",
                "gm_global_a_powertrain_generated.dbc": None, "hyundai_kia_generic.dbc": None}
    for name, scheme in expected.items():
        codec = inspect_dbc(OPENDBC / name).codec
        schemes = {s.scheme.name for s in codec.specs.values() if s.scheme}
        assert schemes == ({scheme} if scheme else set()), name


def _cantools_values(db, msg):
    message = db.get_message_by_frame_id(msg.arbitration_id)
    return message.name, message.decode(bytes(msg.data), decode_choices=False)


def _records(stdout: str) -> list[dict]:
    return [json.loads(line) for line in stdout.splitlines()]


@pytest.mark.parametrize("log", [EXCERPT, FIXTURES / "rav4" / "can.trc.gz"],
                         ids=["candump", "trc"])
def test_decode_dbc_of_the_real_log_equals_cantools_value_for_value(log):
    proc = invehicle("decode", str(log), "--dbc", str(TOYOTA), check=True)
    records = _records(proc.stdout)
    db = cantools.database.load_file(str(TOYOTA), strict=False)
    expected = []
    for msg in LogReader(log):
        try:
            message = db.get_message_by_frame_id(msg.arbitration_id)
        except KeyError:
            continue
        if len(msg.data) != message.length:
            continue  # cantools would decode a truncated frame in part; we count it bad_dlc
        expected.append((msg.timestamp, str(msg.channel), message.name,
                         message.decode(bytes(msg.data), decode_choices=False)))
    got = [(r["t"], r["channel"], r["message"], r["signals"]) for r in records]
    assert len(got) == len(expected) > 3000
    mismatches = sum(1 for a, b in zip(got, expected, strict=True) if a != b)
    assert mismatches == 0
    verdicts = {r["verdict"] for r in records}
    assert verdicts == {"ok", "bad_counter"}  # the log's two swapped STEERING_LKA pairs
    assert "E2E checks: toyota checksum" in proc.stderr


def test_decode_dbc_of_real_vw_mqb_frames_all_pass_their_crc():
    log = OPENDBC / "vw_mqb_frames.log"
    proc = invehicle("decode", str(log), "--dbc", str(OPENDBC / "vw_mqb.dbc"), check=True)
    records = _records(proc.stdout)
    assert len(records) == 368 and {r["verdict"] for r in records} == {"ok"}
    db = cantools.database.load_file(str(OPENDBC / "vw_mqb.dbc"), strict=False)
    for record, msg in zip(records, LogReader(log), strict=True):
        assert (record["message"], record["signals"]) == _cantools_values(db, msg)
    assert "rejected: none" in proc.stderr


def test_dump_dbc_prints_full_precision_units_and_value_names(tmp_path):
    dbc = tmp_path / "gps.dbc"
    dbc.write_text(_DBC.format(unit="deg") + 'VAL_ 256 ANGLE 5 "five_tenths" ;\n')
    log = tmp_path / "gps.log"
    data = (5).to_bytes(2, "little") + (3787300123).to_bytes(4, "little") + bytes(2)
    log.write_text(f"(1.000000) can0 100#{data.hex().upper()}\n")
    proc = invehicle("dump", "--log", str(log), "--dbc", str(dbc), check=True)
    line = proc.stdout.strip()
    assert "A ANGLE=0.5 deg (five_tenths) GPS=3787300.123 s  ok" in line
    db = cantools.database.load_file(str(dbc))
    assert db.decode_message(0x100, data)["GPS"] == 3787300.123


def test_dbc_mode_shows_bad_checksums_as_verdicts(tmp_path):
    log = tmp_path / "lka.log"
    log.write_text("(1.000000) can0 2E4#BE000000A9 T\n(1.010000) can0 2E4#C0000000AA T\n")
    proc = invehicle("decode", str(log), "--dbc", str(TOYOTA), check=True)
    assert [r["verdict"] for r in _records(proc.stdout)] == ["ok", "bad_crc"]
    proc = invehicle("decode", str(log), "--dbc", str(TOYOTA), "--e2e", "none", check=True)
    assert [r["verdict"] for r in _records(proc.stdout)] == ["ok", "ok"]
    proc = invehicle("decode", str(log), "--dbc", str(TOYOTA), "--e2e", "crc32")
    assert proc.returncode == 2 and "unknown scheme" in proc.stderr
    proc = invehicle("decode", str(log), "--dbc", str(TOYOTA), "--vehicle", "dbw")
    assert proc.returncode == 2 and "--vehicle or --dbc, not both" in proc.stderr


def test_dbc_decode_csv_has_one_row_per_signal(tmp_path):
    out = tmp_path / "x.csv"
    invehicle("decode", str(EXCERPT), "--dbc", str(TOYOTA), "--format", "csv", "-o", str(out),
              check=True)
    rows = out.read_text().splitlines()
    assert rows[0] == "t,channel,id,message,signal,value,unit,verdict"
    angle = next(r for r in rows if ",STEER_ANGLE_SENSOR,STEER_ANGLE," in r).split(",")
    assert angle[6] == "deg" and math.isfinite(float(angle[5]))
