"""A log's time: one frame far in the future is rejected alone; a clock step is followed.

The issue this answers: one frame of a real log moved 3,600 s ahead used to drop 76% of the
angle updates after it as ``stale``, and a 2 s backward clock step dropped 838 frames, with
nothing said but a count in --stats.
"""

from __future__ import annotations

import math

import can
import pytest

from invehicle.bus.logio import LogReader
from invehicle.bus.timeline import mark_times
from invehicle.vehicle.stream import StateStream, decode_log

from .test_cli import invehicle


def _updates(path, profile) -> tuple[dict, StateStream]:
    stream = StateStream(profile)
    for _ in decode_log(path, stream):
        pass
    return stream.stats(), stream


def _plain_writer_copy(tmp_path, real_log, change, name):
    """python-can's candump writer clamps a timestamp older than the previous one to it; the
    log must keep the step, so lines are written here."""
    path = tmp_path / name
    with path.open("w") as fh:
        for k, msg in enumerate(LogReader(real_log)):
            change(k, msg)
            fh.write(f"({msg.timestamp:.6f}) {msg.channel} {msg.arbitration_id:03X}#"
                     f"{bytes(msg.data).hex().upper()}\n")
    return path


def test_one_frame_an_hour_ahead_is_rejected_alone(real_log, rav4, tmp_path):
    baseline, _ = _updates(real_log, rav4)
    frames = sum(1 for _ in LogReader(real_log))
    victim = frames // 2
    moved = {}

    def future(k, msg):
        if k == victim:
            msg.timestamp += 3600.0
            moved["id"] = msg.arbitration_id
    path = _plain_writer_copy(tmp_path, real_log, future, "future.log")
    stats, stream = _updates(path, rav4)
    assert stats["rejected"].get("bad_time") == 1
    assert stats["accepted"] >= baseline["accepted"] - 1
    for field, count in baseline["updates"].items():
        assert stats["updates"][field] >= count - 1, (field, stats["updates"], baseline)
    assert "stale" not in stats["rejected"]
    proc = invehicle("decode", str(path), "--vehicle", "toyota_rav4")
    assert proc.returncode == 0, proc.stderr
    assert "lost " in proc.stderr and "bad_time 1" in proc.stderr and "+3600" in proc.stderr


def test_a_two_second_backward_clock_step_is_followed(real_log, rav4, tmp_path):
    baseline, _ = _updates(real_log, rav4)
    frames = sum(1 for _ in LogReader(real_log))
    step_at = frames // 2

    def step(k, msg):
        if k >= step_at:
            msg.timestamp -= 2.0
    path = _plain_writer_copy(tmp_path, real_log, step, "step.log")
    stats, stream = _updates(path, rav4)
    # nothing lost across the step: the frames during it are kept on the new clock
    assert stats["accepted"] == baseline["accepted"]
    assert stats["updates"] == baseline["updates"]
    assert stats["anomalies"].get("clock_step") == 1
    assert "stale" not in stats["rejected"]
    proc = invehicle("decode", str(path), "--vehicle", "toyota_rav4")
    assert proc.returncode == 0, proc.stderr
    line = next(x for x in proc.stderr.splitlines() if "clock step" in x)
    assert "1 clock step(s) (the clock stepped -1.99" in line and "resumed on the new clock" \
        in line


def _msgs(times):
    return [can.Message(timestamp=t, arbitration_id=0x100, data=b"\x00") for t in times]


@pytest.mark.parametrize("times, marks", [
    ([0, 0.01, 0.02, 3600, 0.03, 0.04, 0.05], [None, None, None, "outlier", None, None, None]),
    ([3600, 0.0, 0.01, 0.02, 0.03], ["outlier", None, None, None, None]),
    ([0, 0.01, 0.02, 0.03, 3600], [None, None, None, None, "outlier"]),
    ([10, 10.01, 10.02, 8.03, 8.04, 8.05, 8.06], [None, None, None, "step", None, None, None]),
    ([0, 0.01, 500, 500.01, 500.02, 500.03], [None, None, "step", None, None, None]),
    ([0, math.nan, 0.01, math.inf, 0.02], [None] * 5),  # the validator rejects those
    ([0, 0.0005, 0.0003, 0.01], [None] * 4),  # jitter of one bus: the order check's business
])
def test_mark_times(times, marks):
    got = [None if m is None else m.kind for _msg, m in mark_times(_msgs(times))]
    assert got == marks
