"""A file with no readable frame is no CAN log: reading it still never raises, but commands
refuse it (``require_frames``) instead of reporting "accepted 0 frames"."""

from __future__ import annotations

import gzip

import pytest

from invehicle.bus.logio import LogReader
from invehicle.errors import LogFormatError

GARBAGE = bytes(range(256)) * 8


@pytest.mark.parametrize("name, data, words", [
    ("g.log", GARBAGE, "no readable CAN frame"),
    ("g.asc", GARBAGE, "no readable CAN frame"),
    ("g.csv", GARBAGE, "no readable CAN frame"),
    ("e.log", b"", "holds no CAN frames"),
    ("z.log.gz", gzip.compress(b"not a candump line\n" * 3), "3 unreadable line"),
])
def test_garbage_and_empty_logs_give_no_frames(tmp_path, name, data, words):
    path = tmp_path / name
    path.write_bytes(data)
    reader = LogReader(path)
    assert list(reader) == []  # never raises while reading
    with pytest.raises(LogFormatError, match=words) as info:
        reader.require_frames()
    assert "\n" not in str(info.value) and name in str(info.value)


def test_a_log_with_one_good_line_among_bad_ones_is_a_log(tmp_path):
    path = tmp_path / "mixed.log"
    path.write_text("garbage\n(1.000000) can0 100#00\nmore garbage\n")
    reader = LogReader(path)
    assert len(list(reader)) == 1 and reader.problem_count == 2
    reader.require_frames()
