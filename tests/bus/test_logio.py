"""Log I/O through python-can: round trips in every writable format, bad lines with numbers."""

from __future__ import annotations

import gzip

import can
import pytest

from invehicle.bus.logio import LogReader, check_writable, log_writer
from invehicle.errors import LogFormatError
from invehicle.vehicle.stream import StateStream, decode_log

from .helpers import EXCERPT


def _frames(n: int = 50) -> list[can.Message]:
    out = []
    for k in range(n):
        out.append(can.Message(timestamp=1797000000.0 + k * 0.01, arbitration_id=0x100 + k % 7,
                               is_extended_id=False, data=bytes((k + i) % 256 for i in range(8)),
                               channel="can0"))
    out.append(can.Message(timestamp=1797000001.0, arbitration_id=0x18DAF110, is_extended_id=True,
                           data=b"\x02\x10\x03", channel="can0"))
    return out


@pytest.mark.parametrize("name", ["x.log", "x.log.gz", "x.asc", "x.blf"])
def test_round_trip_through_python_can_writers_and_our_reader(tmp_path, name):
    path = tmp_path / name
    sent = _frames()
    writer = log_writer(path)
    for msg in sent:
        writer.on_message_received(msg)
    writer.stop()
    reader = LogReader(path)
    got = list(reader)
    assert reader.problems == []
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == \
        [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in sent]
    # candump keeps microseconds; ASC/BLF headers hold their start time to the millisecond
    tolerance = 1e-5 if ".log" in name else 1e-3
    assert [m.timestamp for m in got] == pytest.approx([m.timestamp for m in sent],
                                                       abs=tolerance)
    assert {m.channel for m in got} == {"can0"}


def test_real_log_round_trips_through_candump_writer(tmp_path, rav4):
    """The excerpt, written back by python-can and decoded again, gives identical updates."""
    out = tmp_path / "copy.log"
    writer = log_writer(out)
    for msg in LogReader(EXCERPT):
        writer.on_message_received(msg)
    writer.stop()
    a = [u for _m, _v, updates in decode_log(EXCERPT, StateStream(rav4)) for u in updates]
    b = [u for _m, _v, updates in decode_log(out, StateStream(rav4)) for u in updates]
    assert a == b and len(a) == 332 + 331 + 200


def test_malformed_lines_are_reported_with_their_numbers_and_reading_goes_on(tmp_path):
    lines = [
        "(1.000000) can0 100#0102",
        "(1.1) can0 100#010",        # 2: odd number of hex digits
        "garbage",                   # 3
        "",                          # blank lines are not problems
        "(1.2) can0 1000#01",        # 5: 4-digit ID
        "(1.3) can0 100#010203040506070809",  # 6: 9 bytes
        "(x) can0 100#01",           # 7: bad timestamp
        "(1.4) can0 7FF#R",
        "(1.5) can0 100#ZZ",         # 9
        "(1.6) can0 123##1" + "00" * 12,  # FD, 12 bytes
        "(1.7) can0",                # 11: truncated
        "(1.8) can0 20000080#0000000000000000",  # error frame
        "(1.9) can0 101#AA T",
    ]
    path = tmp_path / "bad.log"
    path.write_text("\n".join(lines) + "\n")
    reader = LogReader(path)
    got = list(reader)
    assert [p.line for p in reader.problems] == [2, 3, 5, 6, 7, 9, 11]
    assert all(str(p).startswith(f"{path}:{p.line}: malformed candump line") for p in
               reader.problems)
    assert [round(m.timestamp, 1) for m in got] == [1.0, 1.4, 1.6, 1.8, 1.9]
    assert got[1].is_remote_frame and got[2].is_fd and len(got[2].data) == 12
    assert got[3].is_error_frame and got[3].channel == "can0"
    assert got[4].is_rx is False


def test_decode_counts_bad_lines_as_malformed_line(tmp_path, rav4):
    path = tmp_path / "mixed.log.gz"
    with gzip.open(EXCERPT, "rt") as src:
        good = src.read().splitlines()[:200]
    with gzip.open(path, "wt") as fh:
        fh.write("\n".join(good[:100] + ["(1.0) can0 025#XYZ", "nonsense"] + good[100:]) + "\n")
    stream = StateStream(rav4)
    seen = sum(1 for _ in decode_log(path, stream))
    assert seen == 200
    assert stream.stats()["rejected"]["malformed_line"] == 2
    assert [p.line for p in stream.problems] == [101, 102]


def test_binary_garbage_and_truncated_files_are_reported_not_raised(tmp_path):
    blf = tmp_path / "bad.blf"
    blf.write_bytes(b"LOGG" + bytes(range(256)) * 3)
    reader = LogReader(blf)
    assert list(reader) == [] and reader.problem_count == 1
    assert "truncated or corrupt" in reader.problems[0].problem
    gz = tmp_path / "cut.log.gz"
    text = "".join(f"({k}.{k * 7919 % 10**6:06d}) can0 {k % 0x7FF:03X}#{k * 2654435761 % 2**64:016X}\n"
                   for k in range(2000))
    whole = gzip.compress(text.encode())
    gz.write_bytes(whole[: len(whole) // 2])
    reader = LogReader(gz)
    got = list(reader)
    assert 0 < len(got) < 2000 and reader.problems[-1].problem.startswith("file unreadable")


@pytest.mark.parametrize("name, problem", [
    ("x.txt", "cannot write '.txt'"), ("noext", "files without a suffix"),
    ("missing_dir/x.log", "does not exist"),
])
def test_writer_refuses_unknown_formats_and_folders(tmp_path, name, problem):
    with pytest.raises(LogFormatError, match=problem):
        check_writable(tmp_path / name)


@pytest.mark.parametrize("name, problem", [("x.dat", "unknown log format '.dat'"),
                                           ("absent.log", "log file not found")])
def test_reader_refuses_unknown_formats_and_missing_files(tmp_path, name, problem):
    if name == "x.dat":
        (tmp_path / name).write_text("hello\n")
    with pytest.raises(LogFormatError, match=problem):
        LogReader(tmp_path / name)


def test_our_candump_reader_gives_python_cans_frames(tmp_path):
    """bus/candump.py reads candump -L itself (for speed); on well-formed lines it must give
    exactly the frames python-can's CanutilsLogReader gives (error frames aside, which it keeps
    whole where python-can drops their class and channel)."""
    from can.io.canutils import CanutilsLogReader

    lines = gzip.open(EXCERPT, "rt").read().splitlines()
    lines += ["(1.000000) 0 100#0102 R", "(1.100000) can0 7FF#R", "(1.200000) can0 7FF#R3",
              "(1.300000) can0 12345678#DEADBEEF T", "(1.400000) can0 123##1" + "00" * 12,
              "(1.500000) can0 123##3" + "AB" * 8]
    path = tmp_path / "x.log"
    path.write_text("\n".join(lines) + "\n")

    def key(m):
        channel = f"can{m.channel}" if isinstance(m.channel, int) else str(m.channel)
        return (m.timestamp, channel, m.arbitration_id, m.is_extended_id, m.is_remote_frame,
                m.is_fd, m.bitrate_switch, m.error_state_indicator, m.dlc,
                bytes(m.data or b""), m.is_rx)

    ours = [key(m) for m in LogReader(path)]
    with path.open() as fh:
        theirs = [key(m) for m in CanutilsLogReader(fh)]
    assert ours == theirs and len(ours) == 9036 + 6
