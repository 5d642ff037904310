"""Channels: every format reads with the names it writes, a log of one other channel is read
on it with a note, a log without the wanted channel is refused naming what it has, and
record -> decode and replay --map work in every format."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import can
import pytest

from invehicle.bus.codec import FrameEncoder
from invehicle.bus.logio import LogReader, log_writer
from invehicle.bus.spec import open_bus

from .helpers import EXCERPT
from .test_cli import invehicle

FORMATS = [".log", ".asc", ".blf", ".trc", ".csv"]


def _report(dbw, angle_deg: float):
    return {"ANGLE": angle_deg, "LIMITING_VALUE": 0, "LIMITING_RATE": 0, "CMD_TYPE": 2,
            "CMD_ANGLE": 0.0, "TORQUE": 0.25, "EXTERNAL_CONTROL": 1, "OVERRIDE_ACTIVE": 0,
            "OVERRIDE_OTHER": 0, "OVERRIDE_LATCHED": 0, "READY": 1, "ENABLED": 1, "FAULT": 0,
            "TIMEOUT": 0, "BAD_CRC": 0, "BAD_RC": 0}


def _frames(dbw, n: int, channel: str | None, t0: float = 1797000000.0) -> list[can.Message]:
    encoder = FrameEncoder(dbw.codec(), channel=channel)
    return [encoder.frame("SteerReport1", _report(dbw, k / 10), timestamp=t0 + k * 0.01)
            for k in range(n)]


def _write(path, frames) -> None:
    writer = log_writer(path)
    for msg in frames:
        writer.on_message_received(msg)
    writer.stop()


def _angles(stdout: str) -> list[float]:
    return [round(json.loads(line)["value"] * 1800 / 3.141592653589793) / 10
            for line in stdout.splitlines() if json.loads(line)["field"] == "angle"]


@pytest.mark.parametrize("suffix", FORMATS)
def test_each_format_reads_back_the_channel_it_was_written_with(dbw, tmp_path, suffix):
    path = tmp_path / f"two{suffix}"
    frames = _frames(dbw, 5, "can0") + _frames(dbw, 5, "can1", t0=1797000001.0)
    if suffix == ".csv":  # CSV has no channel column: a log of one bus, read as can0
        frames = frames[:5]
    _write(path, frames)
    got = [str(m.channel) for m in LogReader(path)]
    assert got == [str(m.channel) for m in frames]


@pytest.mark.parametrize("suffix", FORMATS)
def test_record_then_decode_round_trips_on_the_profiles_channel(dbw, mcast_group, tmp_path,
                                                                suffix):
    """invehicle record in every format, then invehicle decode --vehicle dbw and no other flag:
    every angle sent comes back (a .log of a bus named otherwise is read with a note)."""
    out = tmp_path / f"rec{suffix}"
    n = 40
    rec = subprocess.Popen([sys.executable, "-m", "invehicle.cli", "record", "--bus",
                            mcast_group, "-o", str(out), "--count", str(n)],
                           stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not out.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)
    with open_bus(mcast_group) as bus:
        for msg in _frames(dbw, n, None, t0=time.time()):
            bus.send(msg)
            time.sleep(0.002)
    _, err = rec.communicate(timeout=60)
    assert rec.returncode == 0 and f"recorded {n} frames" in err, err
    proc = invehicle("decode", str(out), "--vehicle", "dbw")
    assert proc.returncode == 0, proc.stderr
    assert _angles(proc.stdout) == [k / 10 for k in range(n)]
    assert f"accepted {n} frames" in proc.stderr
    if suffix == ".log":  # python-can writes a bus without a channel name as vcan0
        assert "its one channel 'vcan0' is read as the vehicle bus" in proc.stderr


def test_candump_of_vcan0_decodes_with_the_dbw_profile_and_no_flag(dbw, tmp_path):
    log = tmp_path / "x.log"
    log.write_text("".join(f"({m.timestamp:.6f}) vcan0 {m.arbitration_id:03X}#"
                           f"{bytes(m.data).hex().upper()}\n" for m in _frames(dbw, 30, None)))
    proc = invehicle("decode", str(log), "--vehicle", "dbw")
    assert proc.returncode == 0, proc.stderr
    assert len(_angles(proc.stdout)) == 30
    notes = [line for line in proc.stderr.splitlines() if line.startswith("note:")]
    assert notes == [f"note: {log}: its one channel 'vcan0' is read as the vehicle bus (the "
                     f"profile names can0; --channel NAME picks another)"]


def test_a_log_without_the_channel_is_refused_naming_what_it_has(dbw, tmp_path):
    log = tmp_path / "two.log"
    _write(log, _frames(dbw, 5, "vcan0") + _frames(dbw, 5, "vcan1", t0=1797000001.0))
    for args in ((), ("--channel", "can7")):
        proc = invehicle("decode", str(log), "--vehicle", "dbw", *args)
        assert proc.returncode == 2 and proc.stdout == ""
        line = proc.stderr.strip()
        assert "\n" not in line and line.startswith("invehicle decode: error: ")
        assert "none of its channels (vcan0, vcan1)" in line and "--channel vcan0" in line
    proc = invehicle("decode", str(log), "--vehicle", "dbw", "--channel", "vcan1")
    assert proc.returncode == 0 and len(_angles(proc.stdout)) == 5
    proc = invehicle("dump", "--log", str(log), "--vehicle", "dbw")
    assert proc.returncode == 2 and "none of its channels" in proc.stderr
    # the real log has can0 (the profile's) and can1: no note, no refusal
    proc = invehicle("decode", str(EXCERPT), "--vehicle", "toyota_rav4", check=True)
    assert "its one channel" not in proc.stderr


@pytest.mark.parametrize("suffix", FORMATS)
def test_replay_map_works_from_every_format(dbw, tmp_path, suffix):
    path = tmp_path / f"m{suffix}"
    frames = _frames(dbw, 20, "can0", t0=1797000000.0)
    if suffix != ".csv":
        frames += _frames(dbw, 7, "can1", t0=1797000000.005)
        frames.sort(key=lambda m: m.timestamp)
    _write(path, frames)
    proc = invehicle("replay", str(path), "--bus", "virtual:replaymap", "--map",
                     "vcan0=can0", "--speed", "50", "-q")
    assert proc.returncode == 0, proc.stderr
    skipped = 0 if suffix == ".csv" else 7
    assert "replayed 20 frames" in proc.stderr and f"skipped {skipped} unmapped" in proc.stderr
    proc = invehicle("replay", str(path), "--bus", "virtual:x", "--map", "vcan0=can5")
    assert proc.returncode == 2 and "pass --map BUSCHANNEL=LOGCHANNEL, e.g. --map " \
        "vcan0=can0" in proc.stderr
