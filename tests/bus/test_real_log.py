"""Acceptance on real Toyota CAN traffic (comma2k19 RAV4): decode equals an independent decode.

The reference here is cantools used directly on the vendored DBC, with the signal arithmetic of
vehicle-bus.md written out again; ``invehicle decode`` runs as a subprocess and its JSON lines
are compared value by value.
"""

from __future__ import annotations

import gzip
import json
import math
import subprocess
import sys
from pathlib import Path

import can
import cantools
import pytest

from invehicle.bus.e2e import toyota_checksum
from invehicle.bus.validate import DecodedFrame, FrameValidator, Rejection
from invehicle.paths import dbc_dir
from invehicle.vehicle.stream import StateStream, decode_log

from .helpers import EXCERPT

# Facts of the two logs: the full minute's from ../shared/data/comma2k19-rav4/README.md, the
# excerpt's from tests/fixtures/rav4/README.md.
FACTS = {
    "excerpt": {"angle": 332, "speed": 331, "torque": 200, "lka": 400, "reordered": 2},
    "full": {"angle": 4974, "speed": 4974, "torque": 3000, "lka": 6000, "reordered": 4},
}
LKA_ID = 0x2E4


def _facts(path: Path) -> dict:
    return FACTS["excerpt" if path == EXCERPT else "full"]


def _candump_lines(path: Path):
    """The log's lines parsed by hand (no python-can), for an independent reference."""
    with gzip.open(path, "rt") as fh:
        for line in fh:
            stamp, channel, frame, *_ = line.split()
            can_id, data = frame.split("#")
            yield float(stamp[1:-1]), channel, int(can_id, 16), bytes.fromhex(data)


@pytest.fixture(scope="module")
def reference(request):
    """Independent decode of angle (0x025), speed (0x0AA), torque (0x260) on can0, per log."""
    db = cantools.database.load_file(str(dbc_dir() / "toyota_nodsu_pt.dbc"), strict=False)
    cache: dict[Path, dict] = {}

    def build(path: Path) -> dict:
        if path in cache:
            return cache[path]
        angle, speed, torque, lka = [], [], [], []
        for t, channel, can_id, data in _candump_lines(path):
            if channel != "can0":
                continue
            if can_id == 0x025:
                s = db.decode_message(can_id, data, decode_choices=False)
                angle.append((t, math.radians(s["STEER_ANGLE"] + s["STEER_FRACTION"])))
            elif can_id == 0x0AA:
                s = db.decode_message(can_id, data, decode_choices=False)
                wheels = [s[f"WHEEL_SPEED_{w}"] for w in ("FL", "FR", "RL", "RR")]
                speed.append((t, sum(wheels) / 4 / 3.6))
            elif can_id == 0x260:
                s = db.decode_message(can_id, data, decode_choices=False)
                torque.append((t, float(s["STEER_TORQUE_DRIVER"])))
            elif can_id == LKA_ID:
                lka.append((t, data))
        cache[path] = {"angle": angle, "speed": speed, "torque": torque, "lka": lka}
        return cache[path]
    return build


@pytest.mark.data
def test_decode_cli_equals_independent_cantools_decode(real_log, reference, tmp_path):
    stats_file = tmp_path / "stats.json"
    proc = subprocess.run(
        [sys.executable, "-m", "invehicle.cli", "decode", str(real_log), "--vehicle",
         "toyota_rav4", "--format", "jsonl", "--stats", str(stats_file)],
        capture_output=True, text=True, timeout=120, check=True)
    records = [json.loads(line) for line in proc.stdout.splitlines()]
    ref = reference(real_log)
    facts = _facts(real_log)
    for field in ("angle", "speed", "torque"):
        got = [(r["t"], r["value"]) for r in records if r["field"] == field]
        assert len(got) == len(ref[field]) == facts[field], field
        for (t, value), (t_ref, v_ref) in zip(got, ref[field], strict=True):
            assert t == t_ref
            assert value == pytest.approx(v_ref, rel=1e-12, abs=1e-12), (field, t)
    assert {r["channel"] for r in records} == {"can0"}
    assert {r["message"] for r in records} == {"STEER_ANGLE_SENSOR", "WHEEL_SPEEDS",
                                                "STEER_TORQUE_SENSOR"}
    stats = json.loads(stats_file.read_text())
    assert stats["rejected"].get("bad_crc", 0) == 0
    assert stats["rejected"]["bad_counter"] == facts["reordered"]
    assert stats["accepted"] + sum(stats["rejected"].values()) == sum(1 for _ in
                                                                      _candump_lines(real_log))


@pytest.mark.data
def test_every_steering_lka_frame_passes_the_toyota_checksum(real_log, reference, rav4):
    lka = reference(real_log)["lka"]
    assert len(lka) == _facts(real_log)["lka"]
    for _t, data in lka:  # the scheme as vehicle-bus.md states it, written out again
        expected = (len(data) + (LKA_ID >> 8) + (LKA_ID & 0xFF) + sum(data[:-1])) & 0xFF
        assert data[-1] == expected == toyota_checksum(LKA_ID, False, len(data), data[:-1])
    validator = FrameValidator(rav4.codec())
    verdicts = [validator.check(_lka(t, data)) for t, data in lka]
    assert not [v for v in verdicts if isinstance(v, Rejection) and v.reason.value == "bad_crc"]


@pytest.mark.data
def test_flipping_any_bit_of_any_steering_lka_frame_is_bad_crc(real_log, reference, rav4):
    """Every bit position of every frame: 6,000 x 40 single-bit flips on the full log."""
    validator = FrameValidator(rav4.codec())
    lka = reference(real_log)["lka"]
    flips = 0
    for t, data in lka:
        for bit in range(len(data) * 8):
            corrupt = bytearray(data)
            corrupt[bit // 8] ^= 1 << (bit % 8)
            verdict = validator.check(_lka(t, bytes(corrupt)))
            assert isinstance(verdict, Rejection) and verdict.reason.value == "bad_crc", \
                (t, bit, verdict)
            flips += 1
    assert flips == len(lka) * 40
    assert validator.health.rejected["bad_crc"] == flips
    assert validator.health.accepted == 0


@pytest.mark.data
def test_swapped_frames_are_reordered_anomalies_and_decoding_goes_on(real_log, rav4):
    stream = StateStream(rav4)
    last_t = last_accepted = None
    verdicts = 0
    for msg, verdict, _updates in decode_log(real_log, stream):
        verdicts += 1
        last_t = msg.timestamp
        if isinstance(verdict, DecodedFrame):
            last_accepted = verdict.t
    anomalies = stream.validator.health.anomalies
    reordered = [a for a in anomalies if a.kind == "reordered"]
    assert len(reordered) == _facts(real_log)["reordered"]
    assert {a.message for a in reordered} == {"STEERING_LKA"}
    assert all("gap" != a.kind for a in anomalies)  # each gap was explained by its late frame
    assert stream.stats()["rejected"]["bad_counter"] == len(reordered)
    assert last_accepted is not None and last_t - last_accepted < 0.05  # went on to the end
    assert verdicts == sum(1 for _ in _candump_lines(real_log))


def _lka(t: float, data: bytes) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=LKA_ID, is_extended_id=False, data=data,
                       channel="can0")
