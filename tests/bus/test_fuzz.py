"""Property tests: whatever arrives, nothing raises and every frame or line is accounted for.

Sizes scale with INVEHICLE_FUZZ (see helpers.py); hypothesis prints a reproduction on failure.
"""

from __future__ import annotations

import copy
import math
import string
import tomllib

import can
import tomli_w
from hypothesis import given
from hypothesis import strategies as st

from invehicle.bus.codec import FrameEncoder
from invehicle.bus.dbc import load_dbc
from invehicle.bus.logio import LogReader
from invehicle.bus.validate import DecodedFrame, FrameValidator, Rejection
from invehicle.errors import ConfigError, DbcError, LogFormatError
from invehicle.paths import calib_dir, dbc_dir
from invehicle.vehicle.live import VehicleReader
from invehicle.vehicle.profile import load_profile

from .helpers import fuzz_settings

DBW = load_profile("dbw")
RAV4 = load_profile("toyota_rav4")
KNOWN_IDS = sorted({m.frame_id for p in (DBW, RAV4) for m in p.db.messages})
FD_LENGTHS = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64]
STAMPS = st.one_of(st.floats(0, 2e9, allow_nan=False), st.just(math.nan),
                   st.sampled_from([0.0, -1.0, math.inf]))


@st.composite
def raw_frames(draw) -> can.Message:
    """Any frame a bus or a log could hand us: classic, FD, remote, error, any ID and length."""
    kind = draw(st.sampled_from(["classic", "classic", "fd", "remote", "error", "extended"]))
    frame_id = draw(st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x7FF)))
    channel = draw(st.sampled_from(["can0", "can1", None, 0, "vcan0"]))
    t = draw(STAMPS)
    if kind == "error":
        return can.Message(timestamp=t, is_error_frame=True, channel=channel,
                           data=draw(st.binary(max_size=8)))
    if kind == "remote":
        return can.Message(timestamp=t, arbitration_id=frame_id, is_remote_frame=True,
                           is_extended_id=False, dlc=draw(st.integers(0, 8)), channel=channel)
    if kind == "fd":
        n = draw(st.sampled_from(FD_LENGTHS))
        return can.Message(timestamp=t, arbitration_id=frame_id, is_fd=True,
                           is_extended_id=False, data=draw(st.binary(min_size=n, max_size=n)),
                           channel=channel)
    extended = kind == "extended"
    if extended:
        frame_id = draw(st.integers(0, 0x1FFFFFFF))
    return can.Message(timestamp=t, arbitration_id=frame_id, is_extended_id=extended,
                       data=draw(st.binary(max_size=8)), channel=channel)


@st.composite
def protected_frames(draw) -> list[can.Message]:
    """Valid dbw frames (CRC and counter right), then some of them corrupted or reordered."""
    encoder = FrameEncoder(DBW.codec(), channel="can0")
    out, t = [], 1000.0
    for _ in range(draw(st.integers(1, 12))):
        t += draw(st.sampled_from([0.0, 0.01, 0.02, 0.5]))
        name = draw(st.sampled_from(["SteerReport1", "VehicleVelocity", "SteerCmd"]))
        signals = {s.name: 0 for s in DBW.db.get_message_by_name(name).signals
                   if s.name not in ("RC", "CRC") and not s.multiplexer_ids}
        if name == "SteerReport1":
            signals["ANGLE"] = draw(st.integers(-8192, 8191)) / 10
        out.append(encoder.frame(name, signals, timestamp=t))
    for _ in range(draw(st.integers(0, 4))):
        k = draw(st.integers(0, len(out) - 1))
        op = draw(st.sampled_from(["flip", "truncate", "extend", "swap", "repeat", "late"]))
        msg = out[k]
        data = bytearray(msg.data)
        if op == "flip" and data:
            bit = draw(st.integers(0, len(data) * 8 - 1))
            data[bit // 8] ^= 1 << (bit % 8)
            out[k] = _copy(msg, data=bytes(data))
        elif op == "truncate":
            out[k] = _copy(msg, data=bytes(data[: draw(st.integers(0, 7))]))
        elif op == "extend":
            out[k] = _copy(msg, data=bytes(data) + b"\0" * draw(st.integers(0, 56)),
                           is_fd=True)
        elif op == "swap" and k + 1 < len(out):
            out[k], out[k + 1] = out[k + 1], out[k]
        elif op == "repeat":
            out.insert(k, _copy(msg))
        elif op == "late":
            out[k] = _copy(msg, timestamp=msg.timestamp - 1.0)
    return out


def _copy(msg: can.Message, **changes) -> can.Message:
    fields = {"timestamp": msg.timestamp, "arbitration_id": msg.arbitration_id,
              "is_extended_id": msg.is_extended_id, "data": bytes(msg.data),
              "channel": msg.channel, "is_fd": msg.is_fd}
    fields.update(changes)
    return can.Message(**fields)


def _account(validator: FrameValidator, verdicts: list) -> None:
    """Every frame got exactly one verdict and every rejection is counted by its reason."""
    health = validator.health
    accepted = sum(isinstance(v, DecodedFrame) for v in verdicts)
    assert accepted == health.accepted
    rejected = [v.reason.value for v in verdicts if isinstance(v, Rejection)]
    assert len(rejected) + accepted == len(verdicts)
    assert sorted(rejected) == sorted(health.rejected.elements())


@fuzz_settings(1500)
@given(frames=st.lists(raw_frames(), min_size=1, max_size=20),
       profile=st.sampled_from([DBW, RAV4]), channels=st.sampled_from([None, ("can0",)]))
def test_validator_never_raises_on_any_frame(frames, profile, channels):
    validator = FrameValidator(profile.codec(), channels)
    verdicts = [validator.check(msg) for msg in frames]
    _account(validator, verdicts)


@fuzz_settings(800)
@given(frames=protected_frames())
def test_corrupted_protected_frames_are_rejected_by_reason_never_raised(frames):
    validator = FrameValidator(DBW.codec(), None)
    verdicts = [validator.check(msg) for msg in frames]
    _account(validator, verdicts)
    for msg, verdict in zip(frames, verdicts, strict=True):
        if isinstance(verdict, DecodedFrame):  # whatever got through is intact
            spec = validator.codec.spec(verdict.message)
            from invehicle.bus.codec import checksum_of
            assert len(msg.data) == 8 and msg.data[7] == checksum_of(spec, msg.data)


@fuzz_settings(300)
@given(frames=st.lists(st.one_of(raw_frames(), protected_frames().map(lambda f: f[0])),
                       min_size=1, max_size=15))
def test_vehicle_reader_listener_never_raises(frames):
    reader = VehicleReader(DBW, clock=lambda: 5.0)
    seen = []
    reader.subscribe(seen.append)
    for msg in frames:
        reader.on_message_received(msg)
    health = reader.health()
    assert len(seen) == len(frames) == health.accepted + sum(health.rejected.values())
    assert health.callback_errors == 0


_CANDUMP_OK = st.builds(
    lambda t, ch, i, d, direction: f"({t:.6f}) {ch} {i:03X}#{d.hex().upper()}{direction}",
    st.floats(0, 2e9), st.sampled_from(["can0", "can1", "vcan0"]), st.integers(0, 0x7FF),
    st.binary(max_size=8), st.sampled_from(["", " R", " T"]))
_LINE_NOISE = st.text(alphabet=string.printable + "\x00\xff#()", max_size=60).map(
    lambda s: s.replace("\n", " ").replace("\r", " "))


@st.composite
def log_lines(draw) -> str:
    good = draw(_CANDUMP_OK)
    op = draw(st.sampled_from(["keep", "keep", "truncate", "noise", "splice"]))
    if op == "truncate":
        return good[: draw(st.integers(0, max(len(good) - 1, 0)))]
    if op == "noise":
        return draw(_LINE_NOISE)
    if op == "splice":
        k = draw(st.integers(0, len(good)))
        return good[:k] + draw(_LINE_NOISE) + good[k:]
    return good


@fuzz_settings(400)
@given(lines=st.lists(log_lines(), min_size=1, max_size=25))
def test_log_reader_never_raises_and_counts_every_bad_line(tmp_path_factory, lines):
    path = tmp_path_factory.mktemp("fuzz") / "x.log"
    path.write_text("\n".join(lines) + "\n", encoding="latin-1")
    reader = LogReader(path)
    got = list(reader)
    nonblank = [n for n, line in enumerate(lines, 1) if line.strip()]
    assert len(got) + reader.problem_count == len(nonblank)
    assert {p.line for p in reader.problems} <= set(nonblank)
    validator = FrameValidator(RAV4.codec(), None)
    _account(validator, [validator.check(m) for m in got])


@fuzz_settings(150)
@given(blob=st.binary(max_size=600), suffix=st.sampled_from([".blf", ".asc", ".log.gz",
                                                             ".log", ".trc", ".csv"]))
def test_any_bytes_as_a_log_file_never_raise(tmp_path_factory, blob, suffix):
    """Reading either works (bad parts counted) or is one LogFormatError naming the file."""
    path = tmp_path_factory.mktemp("blob") / f"x{suffix}"
    head = {".blf": b"LOGG", ".log.gz": b"\x1f\x8b"}.get(suffix, b"")
    path.write_bytes(head + blob)
    reader = LogReader(path)
    try:
        got = sum(1 for _ in reader)
    except LogFormatError as exc:
        assert str(exc).startswith(f"{path}: cannot read") and "\n" not in str(exc)
        return
    assert got >= 0 and reader.problem_count == len(reader.problems)


DBW_TEXT = (dbc_dir() / "dbw.dbc").read_text()


@fuzz_settings(250)
@given(cut=st.integers(0, len(DBW_TEXT)), noise=_LINE_NOISE,
       op=st.sampled_from(["insert", "replace_line", "truncate"]))
def test_a_malformed_dbc_is_a_dbc_error_naming_the_file(tmp_path_factory, cut, noise, op):
    if op == "insert":
        text = DBW_TEXT[:cut] + noise + DBW_TEXT[cut:]
    elif op == "truncate":
        text = DBW_TEXT[:cut]
    else:
        lines = DBW_TEXT.splitlines()
        lines[cut % len(lines)] = noise
        text = "\n".join(lines)
    path = tmp_path_factory.mktemp("dbc") / "fuzz.dbc"
    path.write_text(text, encoding="latin-1")
    try:
        load_dbc(path)
    except DbcError as exc:
        message = str(exc)
        assert message.startswith(str(path)) and "\n" not in message


DBW_RAW = tomllib.loads((calib_dir() / "vehicles" / "dbw.toml").read_text())
_TOML_VALUES = st.one_of(st.none(), st.booleans(), st.integers(-5, 5), st.floats(-1e3, 1e3),
                         st.text(max_size=8), st.lists(st.text(max_size=5), max_size=3),
                         st.dictionaries(st.text(max_size=5), st.integers(), max_size=2))


def _paths(node, prefix=()):
    for key, value in node.items():
        yield (*prefix, key)
        if isinstance(value, dict):
            yield from _paths(value, (*prefix, key))


PROFILE_PATHS = list(_paths(DBW_RAW))


@fuzz_settings(250)
@given(where=st.sampled_from(PROFILE_PATHS), value=_TOML_VALUES)
def test_a_profile_with_any_value_anywhere_loads_or_is_a_config_error(tmp_path_factory, where,
                                                                      value):
    raw = copy.deepcopy(DBW_RAW)
    node = raw
    for key in where[:-1]:
        node = node[key]
    if value is None:
        del node[where[-1]]
    else:
        node[where[-1]] = value
    path = tmp_path_factory.mktemp("profile") / "fuzz.toml"
    path.write_text(tomli_w.dumps(raw))
    try:
        load_profile(path)
    except ConfigError as exc:
        assert str(exc).startswith(str(path)) and "\n" not in str(exc)
