"""The smaller defects of issue 13, each fixed or refused with one line."""

from __future__ import annotations

import gzip
import threading

import can
import pytest

from invehicle.bus.logio import LogReader, log_writer
from invehicle.bus.replay import LogPlayer
from invehicle.paths import project_root

from .test_cli import invehicle

PCAN = project_root() / "tests" / "fixtures" / "pcan_trc"


def test_record_to_a_gzipped_blf_is_one_line(mcast_group, tmp_path):
    proc = invehicle("record", "--bus", mcast_group, "-o", str(tmp_path / "x.blf.gz"),
                     "--duration", "0.2")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    line = proc.stderr.strip()
    assert "\n" not in line and "cannot gzip .blf" in line
    assert not (tmp_path / "x.blf.gz").exists()


def test_one_bad_csv_line_does_not_lose_the_rest(tmp_path):
    path = tmp_path / "x.csv"
    rows = [f"{1797000000 + k * 0.01},0x100,0,0,0,1,AQ==" for k in range(10)]
    rows.insert(4, "1797000000.035,0x1ZZ,0,0,0,1,AQ==")
    path.write_text("timestamp,arbitration_id,extended,remote,error,dlc,data\n"
                    + "\n".join(rows) + "\n")
    reader = LogReader(path)
    assert len(list(reader)) == 10
    assert [p.line for p in reader.problems] == [6]
    assert reader.problems[0].problem.startswith("malformed CSV line")


def test_asc_gz_has_the_same_absolute_times_as_asc(tmp_path):
    frames = [can.Message(timestamp=1797000000.25 + k * 0.01, arbitration_id=0x100 + k,
                          is_extended_id=False, data=bytes([k]), channel="can0")
              for k in range(5)]
    times = {}
    for name in ("x.asc", "x.asc.gz"):
        writer = log_writer(tmp_path / name)
        for msg in frames:
            writer.on_message_received(msg)
        writer.stop()
        times[name] = [m.timestamp for m in LogReader(tmp_path / name)]
    assert times["x.asc"] == pytest.approx(times["x.asc.gz"], abs=1e-6)
    assert times["x.asc"][0] == pytest.approx(1797000000.25, abs=1e-3)


def test_asc_garbage_lines_are_counted_and_its_events_are_not(tmp_path):
    path = tmp_path / "x.asc"
    path.write_text("date Thu Dec 17 10:00:00.000 am 2026\nbase hex  timestamps absolute\n"
                    "internal events logged\n// version 9.0.0\nBegin Triggerblock Thu Dec 17 "
                    "10:00:00.000 am 2026\n   0.000000 Start of measurement\n"
                    "   0.010000 1  100             Rx   d 1 01\n"
                    "this line is garbage\n"
                    "   0.015000 CAN 1 Status:chip status error active\n"
                    "   0.020000 1  100             Rx   d 1 ZZ\n"
                    "   0.030000 1  100             Rx   d 1 03\n"
                    "End TriggerBlock\n")
    reader = LogReader(path)
    got = list(reader)
    assert [bytes(m.data) for m in got] == [b"\x01", b"\x03"]
    assert [p.line for p in reader.problems] == [8, 10]
    assert reader.problems[0].problem == "not a ASC frame line"


def test_a_trc_parse_failure_is_reported_once_and_reading_goes_on(tmp_path):
    text = (PCAN / "test_CanMessage_V2_1.trc").read_text().splitlines()
    broken = text[:22] + ["      3     17700.300 DT 1  0000010Z Tx -  8    00 00 00 00"] + text[22:]
    path = tmp_path / "x.trc"
    path.write_text("\n".join(broken) + "\n")
    reader = LogReader(path)
    got = list(reader)
    assert len(got) == 11  # every frame of the original, its status line allowed
    assert reader.problem_count == 1 and reader.problems[0].line == 23
    assert {m.channel for m in got} == {"can0"}  # bus 1


@pytest.mark.parametrize("name", ["test_CanMessage_V1_1.trc", "test_CanMessage_V2_1.trc"])
def test_pcan_view_traces_read_cleanly(name):
    reader = LogReader(PCAN / name)
    got = list(reader)
    assert len(got) == 11 and reader.problems == []  # warning/status lines are allowed
    assert {m.channel for m in got} == {"can0"}
    assert {m.arbitration_id for m in got} == {0x100, 0x0, 0x704}
    assert got[-1].is_remote_frame


def test_decode_exits_2_when_every_frame_is_lost(tmp_path):
    path = tmp_path / "bad.log"
    path.write_text("".join(f"({k}.0) can0 2E4#BE000000{k:02X} T\n" for k in range(20)))
    proc = invehicle("decode", str(path), "--vehicle", "toyota_rav4")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines()[-1].startswith("invehicle decode: error: ")
    assert "no frame accepted of 20 (bad_crc 20)" in proc.stderr
    path.write_text("(1.0) can0 7FF#00\n(1.1) can0 7FE#00\n")
    proc = invehicle("decode", str(path), "--vehicle", "toyota_rav4")
    assert proc.returncode == 2 and "none of its frames is a message of the DBC" in proc.stderr


def _odd_frames():
    return [can.Message(timestamp=1797000000.0, arbitration_id=0x123, is_extended_id=False,
                        is_remote_frame=True, dlc=4, channel="can0"),
            can.Message(timestamp=1797000000.1, arbitration_id=0x004, is_extended_id=True,
                        is_error_frame=True, data=bytes([0, 0x08, 0, 0, 0, 0, 0, 0]),
                        channel="can0")]


@pytest.mark.parametrize("suffix", [".log", ".log.gz", ".blf"])
def test_remote_dlc_and_error_class_survive_record_dump_and_replay(tmp_path, suffix):
    path = tmp_path / f"odd{suffix}"
    writer = log_writer(path)
    for msg in _odd_frames():
        writer.on_message_received(msg)
    writer.stop()
    remote, error = list(LogReader(path))
    assert remote.is_remote_frame and remote.dlc == 4
    assert error.is_error_frame and error.arbitration_id == 0x004 and error.data[1] == 0x08
    proc = invehicle("dump", "--log", str(path), "--dbc", "dbc/dbw.dbc", check=True)
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("(1797000000.000000) can0 123#R4")
    assert lines[1].startswith("(1797000000.100000) can0 20000004#0008000000000000")
    with can.Bus(interface="virtual", channel="odd", receive_own_messages=False) as rx, \
            can.Bus(interface="virtual", channel="odd") as tx:
        player = LogPlayer(lambda: LogReader(path), bus=tx, speed=100)
        threading.Thread(target=player.run, daemon=True).start()
        got = [rx.recv(5), rx.recv(5)]
    assert got[0].is_remote_frame and got[0].dlc == 4
    assert got[1].is_error_frame and got[1].arbitration_id == 0x004


def test_a_format_that_cannot_hold_a_frame_counts_it(tmp_path):
    writer = log_writer(tmp_path / "x.trc")
    for msg in _odd_frames():
        writer.on_message_received(msg)
    writer.stop()
    assert writer.report() == "not written: 1 error frame(s), 1 remote frame(s) (the .trc " \
                              "format cannot hold them)"
    writer = log_writer(tmp_path / "x.asc")
    for msg in _odd_frames():
        writer.on_message_received(msg)
    writer.stop()
    assert writer.report() == "1 error frame(s) written without their error class (the .asc " \
                              "format keeps none)"
    assert [m.is_remote_frame for m in LogReader(tmp_path / "x.asc")] == [True, False]


def test_gzipped_candump_written_by_us_is_real_gzip(tmp_path):
    path = tmp_path / "x.log.gz"
    writer = log_writer(path)
    writer.on_message_received(_odd_frames()[0])
    writer.stop()
    assert gzip.open(path, "rt").read().startswith("(1797000000.000000) can0 123#R4")


def test_dump_counts_the_profiles_updates_like_decode():
    from .helpers import EXCERPT

    dump = invehicle("dump", "--log", str(EXCERPT), "--vehicle", "toyota_rav4", check=True)
    decode = invehicle("decode", str(EXCERPT), "--vehicle", "toyota_rav4", check=True)
    summary = decode.stderr.strip().splitlines()[-1]
    assert dump.stderr.strip().splitlines()[-1] == f"9036 frames, 9036 shown; {summary}"
    assert "updates: angle 332, speed 331, torque 200" in summary
