"""The DBC codec with end-to-end protection, independent of any vehicle.

A :class:`MessageCodec` is built from a cantools database and a mapping of message name to
:class:`E2EConfig`; it encodes messages with their counter and checksum filled in and
knows, per frame ID, everything the validator needs (length, checksum byte, counter signal,
timeout). All configuration mistakes surface here, at construction, as one-line ConfigErrors.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import can
from cantools.database import Database, Message

from ..errors import ConfigError
from .counter import POLICIES
from .e2e import SCHEMES, ChecksumFn

__all__ = ["E2EConfig", "MessageSpec", "MessageCodec", "FrameEncoder"]


@dataclass(frozen=True)
class E2EConfig:
    """How one message is protected and how often it is expected."""

    checksum: str | None = None  # a name in e2e.SCHEMES, or None
    checksum_signal: str | None = None
    counter_signal: str | None = None
    counter_policy: str = "changed"
    period_s: float | None = None
    timeout_s: float | None = None  # default: 10 periods (openpilot), else 1 s


@dataclass(frozen=True)
class MessageSpec:
    """Everything about one frame ID that is fixed at configuration time."""

    message: Message
    name: str
    length: int
    checksum_fn: ChecksumFn | None
    checksum_byte: int  # index of the checksum byte in the payload (-1: none)
    checksum_signal: str | None
    counter_signal: str | None
    counter_bits: int
    counter_policy: str
    period_s: float | None
    timeout_s: float


class MessageCodec:
    """Encode/describe messages of one DBC with their E2E protection."""

    def __init__(self, db: Database, e2e: Mapping[str, E2EConfig] | None = None) -> None:
        self.db = db
        e2e = dict(e2e or {})
        unknown = sorted(set(e2e) - {m.name for m in db.messages})
        if unknown:
            raise ConfigError(f"e2e configuration names messages not in the DBC: {unknown}")
        self.specs: dict[tuple[int, bool], MessageSpec] = {}
        self.by_name: dict[str, MessageSpec] = {}
        for message in db.messages:
            spec = _build_spec(message, e2e.get(message.name, E2EConfig()))
            self.specs[(message.frame_id, message.is_extended_frame)] = spec
            self.by_name[message.name] = spec

    def spec(self, name: str) -> MessageSpec:
        try:
            return self.by_name[name]
        except KeyError:
            raise ConfigError(f"message {name!r} is not in the DBC") from None

    def encode(self, name: str, signals: Mapping[str, float], counter: int | None = None) -> bytes:
        """Encode ``signals``; fills the counter (if given) and then the checksum byte."""
        spec = self.spec(name)
        values = dict(signals)
        if spec.counter_signal is not None:
            values[spec.counter_signal] = 0 if counter is None else counter % (1 << spec.counter_bits)
        if spec.checksum_fn is not None:
            values[spec.checksum_signal] = 0
        data = bytearray(spec.message.encode(values, scaling=True, padding=False, strict=True))
        if spec.checksum_fn is not None:
            data[spec.checksum_byte] = checksum_of(spec, data)
        return bytes(data)


def checksum_of(spec: MessageSpec, data: bytes | bytearray) -> int:
    """The checksum ``spec``'s scheme gives for ``data`` (over the bytes before its byte)."""
    if spec.checksum_fn is None:
        raise ConfigError(f"message {spec.name} carries no checksum")
    return spec.checksum_fn(
        spec.message.frame_id, spec.message.is_extended_frame, len(data),
        bytes(data[: spec.checksum_byte]),
    )


class FrameEncoder:
    """Builds ready-to-send frames, keeping each message's rolling counter."""

    def __init__(self, codec: MessageCodec, channel: str | None = None) -> None:
        self.codec = codec
        self.channel = channel
        self._counters: dict[str, int] = {}

    def frame(self, name: str, signals: Mapping[str, float], timestamp: float = 0.0) -> can.Message:
        spec = self.codec.spec(name)
        counter = self._counters.get(name, -1) + 1
        self._counters[name] = counter % (1 << max(spec.counter_bits, 1))
        data = self.codec.encode(name, signals, counter=counter)
        return can.Message(
            timestamp=timestamp,
            arbitration_id=spec.message.frame_id,
            is_extended_id=spec.message.is_extended_frame,
            data=data,
            channel=self.channel,
            is_rx=False,
        )


def _build_spec(message: Message, cfg: E2EConfig) -> MessageSpec:
    where = f"message {message.name}"
    checksum_fn, checksum_byte, checksum_name = None, -1, None
    if cfg.checksum is not None:
        if cfg.checksum not in SCHEMES:
            raise ConfigError(f"{where}: unknown checksum scheme {cfg.checksum!r} "
                              f"(known: {sorted(SCHEMES)})")
        sig = _signal(message, cfg.checksum_signal, "checksum_signal")
        if sig.length != 8 or sig.start % 8 != (0 if sig.byte_order == "little_endian" else 7):
            raise ConfigError(f"{where}: checksum signal {sig.name} must be one whole byte")
        checksum_fn, checksum_byte, checksum_name = SCHEMES[cfg.checksum], sig.start // 8, sig.name
    counter_bits = 0
    if cfg.counter_signal is not None:
        counter_bits = _signal(message, cfg.counter_signal, "counter_signal").length
        if cfg.counter_policy not in POLICIES:
            raise ConfigError(f"{where}: counter_policy must be one of {POLICIES}")
    period = cfg.period_s
    if period is None and message.cycle_time:
        period = message.cycle_time / 1000.0
    timeout = cfg.timeout_s if cfg.timeout_s is not None else (10 * period if period else 1.0)
    return MessageSpec(
        message=message, name=message.name, length=message.length,
        checksum_fn=checksum_fn, checksum_byte=checksum_byte, checksum_signal=checksum_name,
        counter_signal=cfg.counter_signal, counter_bits=counter_bits,
        counter_policy=cfg.counter_policy, period_s=period, timeout_s=timeout,
    )


def _signal(message: Message, name: str | None, key: str):
    """The E2E signal ``name``; it must be in every frame, so never multiplexed."""
    if name is None:
        raise ConfigError(f"message {message.name}: {key} is required by its E2E scheme")
    for sig in message.signals:
        if sig.name == name:
            if sig.multiplexer_ids:
                raise ConfigError(f"message {message.name}: {key} {name!r} is multiplexed; "
                                  f"an E2E signal must be present in every frame")
            return sig
    raise ConfigError(f"message {message.name}: {key} {name!r} is not a signal of it")
