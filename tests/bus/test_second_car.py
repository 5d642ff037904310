"""A second real car: 4.9 s of a 2016 Honda Civic's powertrain bus (tests/fixtures/civic2016).

Recorded by other people, with other hardware (a panda, at a hackathon in China, 2018), than
the RAV4 log, and decoded with opendbc's DBC for the car. ``invehicle decode --dbc`` runs as a
subprocess; the reference is cantools used directly on the same DBC, and the Honda checksum
and counter rules written out again here. The fixture's README says what the log holds.
"""

from __future__ import annotations

import gzip
import json
import re
from collections import Counter, defaultdict
from itertools import pairwise

import can
import cantools
import pytest

from invehicle.bus.inspect import inspect_dbc
from invehicle.bus.validate import DecodedFrame, FrameValidator, Rejection
from invehicle.paths import project_root

from .helpers import candump_frames, cantools_decode
from .test_cli import invehicle

FIXTURE = project_root() / "tests" / "fixtures" / "civic2016"
LOG = FIXTURE / "can.log.gz"
DBC = FIXTURE / "honda_civic_touring_2016_can_generated.dbc"
FRAMES, KNOWN, UNKNOWN = 8292, 7095, 1197
UNDECODABLE = {"LKAS_HUD": 50, "RADAR_HUD": 50}  # overlapping signals: cantools cannot unpack
ROUGH = "ROUGH_WHEEL_SPEED"  # its DBC checksum is not what the car sends (see the README)


@pytest.fixture(scope="module")
def reference():
    """cantools on the DBC. Its two comments without a signal name (``CM_ SG_ 304 "..."``)
    stop cantools' parser; they are cut here by hand, not by invehicle's lenient loader."""
    text = re.sub(r'(?m)^CM_ SG_ \d+ "[^"]*";\n', "", DBC.read_text(encoding="utf-8"))
    return cantools.database.load_string(text, strict=False)


@pytest.fixture(scope="module")
def by_message(reference):
    """Every frame of every message the DBC knows: name -> [(t, channel, data)]."""
    out = defaultdict(list)
    for t, channel, can_id, data in candump_frames(LOG):
        try:
            message = reference.get_message_by_frame_id(can_id)
        except KeyError:
            continue
        assert len(data) == message.length, (message.name, data.hex())
        out[message.name].append((t, channel, data))
    return out


@pytest.fixture(scope="module")
def decoded(tmp_path_factory):
    stats = tmp_path_factory.mktemp("civic") / "stats.json"
    proc = invehicle("decode", str(LOG), "--dbc", str(DBC), "--stats", str(stats), check=True)
    records = [json.loads(line) for line in proc.stdout.splitlines()]
    return records, json.loads(stats.read_text()), proc.stderr


def test_the_log_is_what_its_readme_says(by_message):
    frames = list(candump_frames(LOG))
    assert len(frames) == FRAMES
    assert {channel for _, channel, _, _ in frames} == {"can0"}
    assert sum(len(v) for v in by_message.values()) == KNOWN and len(by_message) == 33
    assert frames[0][0] == 0.0 and frames[-1][0] == pytest.approx(4.915608, abs=1e-6)
    assert all(a[0] <= b[0] for a, b in pairwise(frames))
    assert len(by_message["STEERING_CONTROL"]) == len(by_message["ENGINE_DATA"]) == 492


def test_decode_dbc_equals_cantools_value_for_value(decoded, reference, by_message):
    records, stats, stderr = decoded
    expected, refused = cantools_decode(reference, candump_frames(LOG))
    undecodable = {name: len(payloads) for name, payloads in refused.items()}
    got = [(r["t"], r["channel"], r["message"], r["signals"]) for r in records]
    assert len(got) == len(expected) == KNOWN - sum(UNDECODABLE.values())
    assert [g for g, e in zip(got, expected, strict=True) if g != e] == []
    assert dict(undecodable) == UNDECODABLE
    assert stats["rejected"] == {"bad_crc": len(by_message[ROUGH]),
                                 "decode_error": sum(UNDECODABLE.values()),
                                 "unknown_id": UNKNOWN}
    assert stats["accepted"] == KNOWN - sum(UNDECODABLE.values()) - len(by_message[ROUGH])
    assert "E2E checks: honda checksum (CHECKSUM) and increment counter (COUNTER)" in stderr


def _honda(can_id: int, data: bytes) -> int:
    """Honda's 4-bit checksum, written out: 8 - the nibbles of ID and payload (checksum 0)."""
    payload = data[:-1] + bytes([data[-1] & 0xF0])
    total = sum(int(c, 16) for c in f"{can_id:x}") + sum(b >> 4 for b in payload) \
        + sum(b & 0xF for b in payload)
    return (8 - total) & 0xF


def test_every_frame_of_the_real_car_passes_its_checksum_and_counter(reference, by_message,
                                                                     decoded):
    codec = inspect_dbc(DBC).codec
    checked = 0
    for name, frames in by_message.items():
        message = reference.get_message_by_name(name)
        signals = {s.name: s for s in message.signals}
        if "CHECKSUM" not in signals:
            assert name == "HUD_SETTING"
            continue
        # every Honda message here: CHECKSUM the last byte's low nibble, COUNTER bits 5-4
        assert (signals["CHECKSUM"].start, signals["CHECKSUM"].length) == (message.length * 8
                                                                            - 5, 4)
        if name == ROUGH:  # byte 6 counts (later opendbc DBCs call it LONG_COUNTER)
            counters = [data[6] for _, _, data in frames]
            assert all((b - a) % 256 == 1 for a, b in pairwise(counters))
        elif name != "WHEEL_SPEEDS":  # the one without a COUNTER in this DBC
            assert (signals["COUNTER"].start, signals["COUNTER"].length) == (
                message.length * 8 - 3, 2)
            counters = [(data[-1] >> 4) & 3 for _, _, data in frames]
            assert all((b - a) % 4 == 1 for a, b in pairwise(counters)), name
        spec = codec.spec(name)
        for _, _, data in frames:
            if name == ROUGH:  # a one-byte sum over the frame instead (README)
                assert sum(data) % 256 == 0 and not spec.checksum_ok(data)
                assert _honda(message.frame_id, data) != data[-1] & 0xF
            else:
                assert _honda(message.frame_id, data) == data[-1] & 0xF, (name, data.hex())
                assert spec.checksum_ok(data), (name, data.hex())
                checked += 1
    assert checked == KNOWN - len(by_message["HUD_SETTING"]) - len(by_message[ROUGH])
    records = decoded[0]
    assert Counter(r["verdict"] for r in records if r["message"] != ROUGH) == {
        "ok": KNOWN - sum(UNDECODABLE.values()) - len(by_message[ROUGH])}
    assert {r["verdict"] for r in records if r["message"] == ROUGH} == {"bad_crc"}


def test_one_flipped_payload_bit_fails_the_check(by_message):
    """Every frame of every checked message, one bit flipped (a different one each time)."""
    codec = inspect_dbc(DBC).codec
    validator = FrameValidator(codec)
    flips = 0
    for name, frames in by_message.items():
        spec = codec.spec(name)
        if spec.scheme is None or name == ROUGH:
            continue
        for k, (t, channel, data) in enumerate(frames):
            good = can.Message(timestamp=t, arbitration_id=spec.message.frame_id,
                               is_extended_id=False, data=data, channel=channel)
            if name not in UNDECODABLE:
                assert isinstance(FrameValidator(codec).check(good), DecodedFrame), name
            bit = (k * 7 + len(name)) % (len(data) * 8)
            corrupt = bytearray(data)
            corrupt[bit // 8] ^= 1 << (bit % 8)
            assert not spec.checksum_ok(bytes(corrupt)), (name, k, bit)
            msg = can.Message(timestamp=t, arbitration_id=spec.message.frame_id,
                              is_extended_id=False, data=bytes(corrupt), channel=channel)
            verdict = validator.check(msg)
            if name not in UNDECODABLE:
                assert isinstance(verdict, Rejection) and verdict.reason.value == "bad_crc", \
                    (name, k, bit, verdict)
            flips += 1
    assert flips > 6500


def test_a_flipped_bit_in_the_log_is_a_bad_crc_verdict(tmp_path):
    lines = [line for line in gzip.open(LOG, "rt") if " can0 0E4#" in line][:3]
    stamp, channel, frame = lines[1].split()
    data = bytearray.fromhex(frame.split("#")[1])
    data[1] ^= 0x04  # STEER_TORQUE, bit 10
    lines[1] = f"{stamp} {channel} 0E4#{data.hex().upper()}\n"
    log = tmp_path / "flipped.log"
    log.write_text("".join(lines))
    proc = invehicle("decode", str(log), "--dbc", str(DBC), check=True)
    verdicts = [json.loads(line)["verdict"] for line in proc.stdout.splitlines()]
    assert verdicts == ["ok", "bad_crc", "ok"]


def test_dump_dbc_shows_the_steering_frames(by_message):
    proc = invehicle("dump", "--log", str(LOG), "--dbc", str(DBC), "--message",
                     "STEERING_SENSORS", check=True)
    lines = proc.stdout.splitlines()
    assert len(lines) == len(by_message["STEERING_SENSORS"]) == 492
    assert all(" STEERING_SENSORS STEER_ANGLE=" in line and line.endswith(" ok")
               for line in lines), lines[:2]
