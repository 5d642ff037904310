"""A third real car: 90 s of a pre-global Subaru's bus, 82,558 frames (tests/fixtures/subaru_motec).

Recorded with candump by someone else (Steven Daniluk's MoTeC log generator example, WTFPL),
decoded with two DBCs written independently: the author's own and opendbc's pre-global
Subaru DBC. ``invehicle decode --dbc`` runs as a subprocess; the reference is cantools used
directly on the same DBC, and the pre-global checksum and the counters written out again
here. The fixture's README says what the log holds.
"""

from __future__ import annotations

import json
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

FIXTURE = project_root() / "tests" / "fixtures" / "subaru_motec"
LOG = FIXTURE / "can.log.gz"
AUTHOR = FIXTURE / "sample_can_spec.dbc"
OPENDBC = FIXTURE / "subaru_outback_2015_generated.dbc"
FRAMES = 82558
FIRST, LAST = 1631416514.717133, 1631416604.999215
# frames per ID, and the payload length the car sends
IDS = {0x002: (9028, 8), 0x0D0: (4514, 8), 0x0D1: (4514, 4), 0x0D2: (4515, 8),
       0x0D3: (4515, 7), 0x0D4: (4515, 8), 0x140: (9030, 8), 0x141: (9030, 8),
       0x144: (4515, 8), 0x152: (4514, 8), 0x154: (93, 7), 0x156: (4513, 8),
       0x25C: (1505, 8), 0x280: (4515, 8), 0x281: (90, 8), 0x282: (1805, 8),
       0x284: (903, 8), 0x360: (1806, 8), 0x361: (1806, 8), 0x372: (903, 8), 0x374: (90, 8),
       0x375: (90, 8), 0x376: (1806, 2), 0x378: (91, 8), 0x37A: (90, 8), 0x380: (899, 8),
       0x3D1: (903, 8), 0x660: (180, 8), 0x6C8: (91, 8), 0x6CF: (76, 8), 0x6D0: (452, 8),
       0x6D1: (76, 8), 0x6FA: (91, 5), 0x6FB: (91, 5), 0x6FC: (903, 8)}
# per DBC: (messages of it on this bus, their frames, frames of IDs it does not know)
DBCS = {"author": (AUTHOR, 8, 38015, 44543), "opendbc": (OPENDBC, 16, 64875, 17683)}
SHORT = {"Brake_Pedal": 4514, "Brake_Type": 4515}  # opendbc's DBC says 8 bytes: bad_dlc
COUNTED = ("Steering", "Throttle", "Stalk", "BSD_RCTA", "Dashlights")  # COUNTER, checked


@pytest.fixture(scope="module")
def frames():
    return list(candump_frames(LOG))


@pytest.fixture(scope="module")
def databases():
    return {name: cantools.database.load_file(str(path), strict=False)
            for name, (path, *_) in DBCS.items()}


@pytest.fixture(scope="module")
def opendbc_frames(frames, databases):
    """Every frame of a message of opendbc's DBC: name -> [(t, channel, data)]."""
    db, out = databases["opendbc"], defaultdict(list)
    for t, channel, can_id, data in frames:
        try:
            message = db.get_message_by_frame_id(can_id)
        except KeyError:
            continue
        out[message.name].append((t, channel, data))
    return out


@pytest.fixture(scope="module", params=sorted(DBCS))
def decoded(request, tmp_path_factory):
    """``invehicle decode --dbc`` on the whole log: (DBC name, records, stats, stderr)."""
    stats = tmp_path_factory.mktemp(f"subaru-{request.param}") / "stats.json"
    proc = invehicle("decode", str(LOG), "--dbc", str(DBCS[request.param][0]), "--stats",
                     str(stats), timeout=300, check=True)
    records = [json.loads(line) for line in proc.stdout.splitlines()]
    return request.param, records, json.loads(stats.read_text()), proc.stderr


def test_the_log_is_what_its_readme_says(frames, databases):
    assert len(frames) == FRAMES
    assert {channel for _, channel, _, _ in frames} == {"can0"}
    assert (frames[0][0], frames[-1][0]) == (FIRST, LAST)
    assert all(a[0] <= b[0] for a, b in pairwise(frames))
    lengths = defaultdict(set)
    for _, _, can_id, data in frames:
        lengths[can_id].add(len(data))
    assert Counter(can_id for _, _, can_id, _ in frames) == {k: n for k, (n, _) in IDS.items()}
    assert dict(lengths) == {k: {length} for k, (_, length) in IDS.items()}
    for name, (_path, messages, known, unknown) in DBCS.items():
        ids = {m.frame_id for m in databases[name].messages} & set(IDS)
        assert len(ids) == messages, name
        assert sum(IDS[k][0] for k in ids) == known and known + unknown == FRAMES, name
    assert len(databases["author"].messages) == 8 and len(databases["opendbc"].messages) == 28


@pytest.mark.slow
def test_decode_dbc_equals_cantools_value_for_value(decoded, frames, databases):
    name, records, stats, stderr = decoded
    db = databases[name]
    _path, _messages, known, unknown = DBCS[name]
    expected, refused = cantools_decode(db, frames)
    for message_name, payloads in refused.items():  # "Wrong data size": the car sends it shorter
        length = db.get_message_by_name(message_name).length
        assert all(len(data) < length for data in payloads), message_name
    undecodable = {name: len(payloads) for name, payloads in refused.items()}
    short = SHORT if name == "opendbc" else {}
    assert dict(undecodable) == short
    got = [(r["t"], r["channel"], r["message"], r["signals"]) for r in records]
    assert len(got) == len(expected) == known - sum(short.values())
    assert [g for g, e in zip(got, expected, strict=True) if g != e] == []
    assert {r["verdict"] for r in records} == {"ok"}
    rejected = {"unknown_id": unknown} | ({"bad_dlc": sum(short.values())} if short else {})
    assert stats["rejected"] == rejected
    assert stats["accepted"] == len(expected)
    if name == "opendbc":
        assert "E2E checks: subaru_preglobal checksum (Checksum) and increment counter " \
               "(COUNTER)" in stderr
    else:
        assert "E2E checks" not in stderr


def _preglobal(data: bytes, byte: int) -> int:
    """opendbc's pre-global Subaru checksum, written out: the other bytes' sum, & 0xFF."""
    return sum(b for k, b in enumerate(data) if k != byte) % 256


def test_every_steering_frame_passes_the_preglobal_checksum(opendbc_frames, databases):
    message = databases["opendbc"].get_message_by_name("Steering")
    signals = {s.name: s for s in message.signals}
    # Checksum 39|8@0+: byte 4; COUNTER 27|3@0+: bits 3-1 of byte 3
    assert (signals["Checksum"].start, signals["Checksum"].length) == (39, 8)
    assert signals["Checksum"].byte_order == "big_endian"
    steering = [data for _, _, data in opendbc_frames["Steering"]]
    assert len(steering) == IDS[0x002][0]
    spec = inspect_dbc(OPENDBC).codec.spec("Steering")
    assert spec.scheme is not None and spec.scheme.name == "subaru_preglobal"
    for data in steering:
        assert _preglobal(data, 4) == data[4], data.hex()
        assert (2 + _preglobal(data, 4)) % 256 != data[4]  # the global scheme adds the ID
        assert spec.checksum_ok(data), data.hex()
    assert {(d[3] >> 1) & 7 for d in steering} == set(range(8))


@pytest.mark.parametrize("name", [*COUNTED, "Brake_Type"])
def test_every_counter_increments_frame_by_frame(name, opendbc_frames, databases):
    message = databases["opendbc"].get_message_by_name(name)
    counter = next(s for s in message.signals if s.name == "COUNTER")
    frames = [data for _, _, data in opendbc_frames[name]]
    # Brake_Type: 7 bytes on the car, 8 in the DBC; its counter is byte 6, read padded
    values = [message.decode(data.ljust(message.length, b"\0"), scaling=False)["COUNTER"]
              for data in frames]
    modulo = 1 << counter.length
    assert all((b - a) % modulo == 1 for a, b in pairwise(values)), name
    assert len(set(values)) == modulo


def test_the_validator_accepts_every_checked_frame_and_catches_a_flipped_bit(opendbc_frames):
    codec = inspect_dbc(OPENDBC).codec
    good, bad = FrameValidator(codec), FrameValidator(codec)
    checked = flips = 0
    for name in COUNTED:
        spec = codec.spec(name)
        for k, (t, channel, data) in enumerate(opendbc_frames[name]):
            msg = can.Message(timestamp=t, arbitration_id=spec.message.frame_id,
                              is_extended_id=False, data=data, channel=channel)
            assert isinstance(good.check(msg), DecodedFrame), (name, k)
            checked += 1
            if name != "Steering":
                continue
            bit = (k * 7) % 64
            corrupt = bytearray(data)
            corrupt[bit // 8] ^= 1 << (bit % 8)
            msg = can.Message(timestamp=t, arbitration_id=spec.message.frame_id,
                              is_extended_id=False, data=bytes(corrupt), channel=channel)
            verdict = bad.check(msg)
            assert isinstance(verdict, Rejection) and verdict.reason.value == "bad_crc", \
                (k, bit, verdict)
            flips += 1
    assert checked == sum(IDS[k][0] for k in (0x002, 0x140, 0x152, 0x25C, 0x282))
    assert flips == IDS[0x002][0] and bad.health.rejected["bad_crc"] == flips
    assert good.health.rejected == {}  # no bad_counter: every counter incremented


def test_the_two_dbcs_agree_where_they_describe_the_same_bits(frames, databases):
    author, opendbc = databases["author"], databases["opendbc"]
    pairs = {0x140: [("RPM", "Engine_RPM", 1, 0), ("THROTTLE", "Throttle_Pedal", 1, 1e-6)],
             0x360: [("COOLANT_TEMP", "Coolant_Temp", 1, 0)],
             0x0D0: [("STEER_ANGLE", "Steering_Angle", -1, 0)]}
    compared = 0
    for _, _, can_id, data in frames:
        if can_id not in pairs:
            continue
        a = author.decode_message(can_id, data, decode_choices=False)
        o = opendbc.decode_message(can_id, data, decode_choices=False)
        for ours, theirs, sign, tol in pairs[can_id]:
            assert a[ours] == pytest.approx(sign * o[theirs], abs=tol, rel=tol), \
                (hex(can_id), ours, data.hex())
            compared += 1
    assert compared == 2 * IDS[0x140][0] + IDS[0x360][0] + IDS[0x0D0][0]
