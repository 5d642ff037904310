"""Vehicle profiles: calib/vehicles/<name>.toml says which DBC signals give the vehicle state.

A profile names the DBC, the E2E protection and timing of each message, the state fields
(angle, speed, torque) as sums or means of signals with their units, boolean flags the safety
layer watches (driver override, kit fault) and the steering command message. Loading checks
every name against the DBC, so a typo is one line naming the key instead of a silent zero later.

A profile is needed only to say which signals are the vehicle state (``invehicle dump --dbc``
inspects any DBC without one). Every field is optional: a car without a driver-torque signal
simply has no ``[fields.torque]`` (then no ``[override]`` either: the override comes from a
flag). A field's unit is the DBC's, read through the common spellings (``degrees``, ``°``,
``kph``, ...), unless the profile states ``unit``, or ``scale`` (SI units per DBC unit) for a
DBC whose unit cannot be converted alone (a wheel speed in rpm needs the tyre). A
sign-magnitude value (a magnitude signal and a sign bit, common in opendbc's DBCs) names its
sign with ``sign_signal``.

Numbers have physical ranges, and the two that can switch a protection off are tied to the
DBC: the override threshold must be a torque the torque signal can carry (else the override
could never trip), and every message that feeds the vehicle state must have a checksum or a
rolling counter, or be declared unprotected with ``e2e = "none"`` (for the whole profile, or
in a message's table), so that a forgotten ``[e2e_defaults]`` cannot silently let frames with
bad CRCs steer. :attr:`VehicleProfile.unprotected` lists those messages; ``invehicle run``
warns about them at start.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from cantools.database import Database

from ..bus.codec import E2EConfig, MessageCodec
from ..bus.counter import POLICIES
from ..bus.dbc import load_dbc_report
from ..bus.e2e import SCHEMES
from ..errors import ConfigError, DbcError
from ..paths import calib_dir, dbc_dir
from .units import FIELD_SI, canonical, known_units, si_unit, to_si_factor

__all__ = ["FIELDS", "FieldRule", "FlagRule", "CommandSpec", "VehicleProfile", "load_profile",
           "profile_path"]

FIELDS = ("angle", "speed", "torque")
_COMBINE = ("sum", "mean")
_COMMAND_KINDS = ("angle", "torque")


@dataclass(frozen=True)
class FieldRule:
    """One state field: ``combine`` of ``signals`` of ``message``, times ``factor`` -> SI.

    ``sign_signal``: sign-magnitude encoding, the value is negated where that signal is set.
    ``unit`` is the canonical unit the factor comes from (``scale`` when the profile gave one).
    """

    field: str
    message: str
    signals: tuple[str, ...]
    combine: str
    unit: str
    si_unit: str
    factor: float
    invalid: float | None
    sign_signal: str | None = None


@dataclass(frozen=True)
class FlagRule:
    name: str
    message: str
    signal: str


@dataclass(frozen=True)
class CommandSpec:
    message: str
    kind: str
    value_signal: str
    unit: str
    factor: float  # SI value * factor^-1 = DBC value; i.e. DBC value = SI / factor
    enable_signal: str
    fixed: dict[str, float]


@dataclass(frozen=True)
class VehicleProfile:
    name: str
    description: str
    path: Path
    dbc_path: Path
    db: Database
    channels: tuple[str, ...] | None
    e2e: dict[str, E2EConfig]
    fields: dict[str, FieldRule]
    flags: dict[str, FlagRule]
    command: CommandSpec | None
    override_torque: float | None
    raw: dict[str, Any] = field(repr=False, default_factory=dict)
    unprotected: frozenset[str] = frozenset()  # watched messages declared e2e = "none"

    def codec(self) -> MessageCodec:
        """A fresh codec for this vehicle (each reader and writer owns one)."""
        return MessageCodec(self.db, self.e2e)

    def frame_key(self, message: str) -> tuple[int, bool]:
        """(arbitration ID, is_extended) of ``message``: what a TX allow-list holds."""
        msg = self.db.get_message_by_name(message)
        return msg.frame_id, bool(msg.is_extended_frame)

    def command_keys(self) -> list[tuple[int, bool]]:
        """The frame the runtime transmits (the command message), or none."""
        return [] if self.command is None else [self.frame_key(self.command.message)]

    @property
    def watched_messages(self) -> frozenset[str]:
        """Messages that carry fields or flags: what the vehicle state depends on."""
        names = {r.message for r in self.fields.values()} | {f.message for f in self.flags.values()}
        return frozenset(names)


def profile_path(name_or_path: str | Path) -> Path:
    """``dbw`` -> calib/vehicles/dbw.toml; a path to a .toml file is taken as is."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.is_file():
        return candidate
    return calib_dir() / "vehicles" / f"{name_or_path}.toml"


def load_profile(name_or_path: str | Path) -> VehicleProfile:
    """Load and check a profile; any mistake is a one-line ConfigError naming file and key."""
    path = profile_path(name_or_path)
    if not path.is_file():
        known = sorted(p.stem for p in (calib_dir() / "vehicles").glob("*.toml"))
        raise ConfigError(f"vehicle profile {name_or_path!r} not found (known: {', '.join(known)})")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: invalid TOML: {' '.join(str(exc).split())}") from exc
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    return _Builder(path, raw).build()


_TOP_KEYS = ("name", "description", "dbc", "dbc_strict", "channels", "e2e", "e2e_defaults",
             "messages", "fields", "flags", "command", "override")
_E2E_KEYS = ("checksum", "checksum_signal", "counter_signal", "counter_policy")
_MESSAGE_KEYS = (*_E2E_KEYS, "period_ms", "timeout_ms", "e2e", "data_id")
# (low, high) in the file's unit: CAN periods of 1 ms to 10 s, timeouts up to a minute.
_TIMING_RANGES = {"period_ms": (1.0, 10_000.0), "timeout_ms": (1.0, 60_000.0)}
_MAX_OVERRIDE_NM = 20.0  # a driver holding the wheel applies 1-5 Nm; beyond 20 nobody does
_FIELD_KEYS = ("message", "signals", "combine", "unit", "scale", "invalid", "sign_signal")
_FLAG_KEYS = ("message", "signal")
_COMMAND_KEYS = ("message", "kind", "value_signal", "unit", "enable_signal", "fixed")
_OVERRIDE_KEYS = ("driver_torque_nm",)
_NUMBER = (int, float)


class _Builder:
    """Reads the TOML tree key by key so every error can name its key."""

    def __init__(self, path: Path, raw: dict[str, Any]) -> None:
        self.path, self.raw = path, raw

    def fail(self, key: str, problem: str) -> ConfigError:
        if not key.isprintable():  # a quoted TOML key may hold a newline: keep one line
            key = repr(key)[1:-1]
        return ConfigError(f"{self.path}: {key}: {problem}")

    def get(self, table: dict, key: str, kind: type | tuple, where: str, default: Any = ...) -> Any:
        """``table[key]`` checked against ``kind``; ``where`` is the dotted path of ``table``."""
        if key not in table:
            if default is ...:
                raise self.fail(f"{where}{key}", "missing")
            return default
        value = table[key]
        if isinstance(value, bool) and kind in (int, float, _NUMBER):
            raise self.fail(f"{where}{key}", f"expected a number, got {value!r}")
        if not isinstance(value, kind):
            name = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
            raise self.fail(f"{where}{key}", f"expected {_KIND_TEXT.get(name, name)}, "
                                             f"got {value!r}")
        return value

    def table(self, parent: dict, key: str, where: str, known: tuple[str, ...],
              required: bool = False) -> dict | None:
        """A sub-table whose keys must all be in ``known`` (a typo is not silently ignored)."""
        value = self.get(parent, key, dict, where, ... if required else None)
        if value is not None:
            self.known_keys(value, f"{where}{key}.", known)
        return value

    def known_keys(self, table: dict, where: str, known: tuple[str, ...]) -> None:
        for key in table:
            if key not in known:
                raise self.fail(f"{where}{key}", f"unknown key (known: {', '.join(known)})")

    def build(self) -> VehicleProfile:
        raw = self.raw
        self.known_keys(raw, "", _TOP_KEYS)
        name = self.get(raw, "name", str, "")
        if not name.strip():
            raise self.fail("name", "must not be empty")
        dbc_path = self._dbc_path(self.get(raw, "dbc", str, ""))
        strict = self.get(raw, "dbc_strict", bool, "", True)
        try:
            db = load_dbc_report(dbc_path, strict=strict,
                                 relax_hint="set dbc_strict = false in the profile").db
        except DbcError as exc:
            raise ConfigError(f"{self.path}: dbc: {exc}") from exc
        e2e = self._e2e(db)
        fields = self._fields(db)
        profile = VehicleProfile(
            name=name, description=self.get(raw, "description", str, "", ""), path=self.path,
            dbc_path=dbc_path, db=db, channels=self._channels(), e2e=e2e,
            fields=fields, flags=self._flags(db), command=self._command(db),
            override_torque=self._override(db, fields.get("torque")), raw=raw,
        )
        self._check_override_source(profile)
        try:
            codec = profile.codec()
        except ConfigError as exc:
            raise ConfigError(f"{self.path}: {exc}") from exc
        profile = replace(profile, unprotected=self._unprotected(profile))
        if profile.command is not None:
            self._check_command_encodes(codec, profile.command)
        return profile

    def _check_override_source(self, profile: VehicleProfile) -> None:
        """A profile that steers must be able to see the driver take over: a torque field with
        ``[override]``, or an ``override`` flag."""
        if profile.command is not None and profile.override_torque is None \
                and "override" not in profile.flags:
            raise self.fail("command", "a profile that steers needs a driver override: "
                                       "[fields.torque] with [override] driver_torque_nm, or "
                                       "[flags.override]")

    def _unprotected(self, profile: VehicleProfile) -> frozenset[str]:
        """Watched messages with neither checksum nor counter; each must be declared."""
        everything = self.get(self.raw, "e2e", str, "", None)
        if everything not in (None, "none"):
            raise self.fail("e2e", f"the only value is \"none\", got {everything!r}")
        messages = self.get(self.raw, "messages", dict, "", {})
        for name, table in messages.items():
            if table.get("e2e", "none") != "none":
                raise self.fail(f"messages.{name}.e2e",
                                f"the only value is \"none\", got {table['e2e']!r}")
        out = set()
        for name in sorted(profile.watched_messages):
            config = profile.e2e[name]
            if config.checksum is not None or config.counter_signal is not None:
                continue
            declared = messages.get(name, {}).get("e2e")
            if everything is None and declared is None:
                raise self.fail(f"messages.{name}",
                                "feeds the vehicle state but has no checksum and no counter; "
                                "add [e2e_defaults] or the message's own checksum/counter "
                                "keys, or declare it e2e = \"none\" (frames are then "
                                "accepted unchecked)")
            out.add(name)
        return frozenset(out)

    def _check_command_encodes(self, codec: MessageCodec, command: CommandSpec) -> None:
        """The fixed fields, at ENABLE=0 and a zero angle, must be a frame the DBC can hold."""
        values = {**command.fixed, command.value_signal: 0.0, command.enable_signal: 0}
        try:
            codec.encode(command.message, values)
        except Exception as exc:  # cantools raises EncodeError, ValueError, KeyError, ...
            raise self.fail("command.fixed", f"{command.message} cannot be encoded with these "
                                             f"values: {' '.join(str(exc).split())}") from None

    def _channels(self) -> tuple[str, ...] | None:
        channels = self.get(self.raw, "channels", list, "", None)
        if channels is None:
            return None
        if not channels or not all(isinstance(c, str) and c.strip() for c in channels):
            raise self.fail("channels", "expected a non-empty list of channel names (omit the "
                                        "key to accept every channel)")
        return tuple(channels)

    def _dbc_path(self, value: str) -> Path:
        path = Path(value)
        if not path.is_absolute():
            local = (self.path.parent / path)
            path = local if local.is_file() else dbc_dir() / path
        return path

    def _message(self, db: Database, name: str, key: str):
        try:
            return db.get_message_by_name(name)
        except KeyError:
            raise self.fail(key, f"{name!r} is not a message of the DBC") from None

    def _signal(self, message, name: str, key: str):
        for sig in message.signals:
            if sig.name == name:
                return sig
        raise self.fail(key, f"{name!r} is not a signal of {message.name}")

    def _e2e(self, db: Database) -> dict[str, E2EConfig]:
        defaults = self.table(self.raw, "e2e_defaults", "", _E2E_KEYS) or {}
        self._e2e_values(defaults, "e2e_defaults.")
        messages = self.get(self.raw, "messages", dict, "", {})
        for name in messages:
            self._message(db, name, f"messages.{name}")
            self.table(messages, name, "messages.", _MESSAGE_KEYS, required=True)
            self._e2e_values(messages[name], f"messages.{name}.")
        return {m.name: self._e2e_one(m, defaults, messages.get(m.name)) for m in db.messages}

    def _e2e_values(self, table: dict, where: str) -> None:
        """Types and names of the E2E keys of one table (defaults or a message's own)."""
        for key in _E2E_KEYS:
            self.get(table, key, str, where, None)
        checksum = table.get("checksum")
        if checksum is not None and checksum not in SCHEMES:
            raise self.fail(where + "checksum", f"unknown scheme {checksum!r} "
                                                f"(known: {', '.join(sorted(SCHEMES))})")
        policy = table.get("counter_policy")
        if policy is not None and policy not in POLICIES:
            raise self.fail(where + "counter_policy", f"must be one of {', '.join(POLICIES)}")
        for key, (low, high) in _TIMING_RANGES.items():
            value = self.get(table, key, _NUMBER, where, None)
            if value is not None and not low <= value <= high:
                raise self.fail(where + key, f"must be {low:g}..{high:g} ms, got {value!r}")
        period, timeout = table.get("period_ms"), table.get("timeout_ms")
        if period is not None and timeout is not None and timeout < period:
            raise self.fail(where + "timeout_ms", f"{timeout!r} is shorter than the period")

    def _e2e_one(self, message, defaults: dict, table: dict | None) -> E2EConfig:
        """Defaults apply where the message carries the named signals; its own table must."""
        table = table or {}
        where = f"messages.{message.name}."
        merged = {**defaults, **{k: v for k, v in table.items() if k in _E2E_KEYS}}
        signal_names = {s.name for s in message.signals}
        checksum_signal = merged.get("checksum_signal")
        counter_signal = merged.get("counter_signal")
        for key in ("checksum_signal", "counter_signal"):
            if key in table and table[key] not in signal_names:
                raise self.fail(where + key, f"{table[key]!r} is not a signal of {message.name}")
        if "checksum" in table and checksum_signal is None:
            raise self.fail(where + "checksum_signal", "missing (the checksum needs its byte)")
        if checksum_signal not in signal_names:
            checksum_signal = None
        if counter_signal not in signal_names:
            counter_signal = None
        checksum = merged.get("checksum") if checksum_signal else None
        period, timeout = table.get("period_ms"), table.get("timeout_ms")
        return E2EConfig(
            checksum=checksum, checksum_signal=checksum_signal if checksum else None,
            counter_signal=counter_signal, counter_policy=merged.get("counter_policy", "changed"),
            period_s=None if period is None else period / 1000.0,
            timeout_s=None if timeout is None else timeout / 1000.0,
            data_id=self._data_id(table, where),
        )

    def _data_id(self, table: dict, where: str) -> tuple[int, ...] | None:
        """``data_id``: one number, or 16 (one per counter value), each 0..255 (vw_mqb)."""
        value = table.get("data_id")
        if value is None:
            return None
        values = [value] if isinstance(value, int) and not isinstance(value, bool) else value
        if (not isinstance(values, list) or len(values) not in (1, 16)
                or not all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 255
                           for v in values)):
            raise self.fail(where + "data_id", f"expected a number 0..255 or a list of 16, "
                                               f"got {value!r}")
        return tuple(values)

    def _fields(self, db: Database) -> dict[str, FieldRule]:
        tables = self.get(self.raw, "fields", dict, "")
        out = {}
        for name in tables:
            if name not in FIELDS:
                raise self.fail(f"fields.{name}", f"unknown field (known: {', '.join(FIELDS)})")
            out[name] = self._field(db, name, self.table(tables, name, "fields.", _FIELD_KEYS,
                                                          required=True))
        if not out:
            raise self.fail("fields", f"name at least one of {', '.join(FIELDS)}")
        return out

    def _field(self, db: Database, name: str, table: dict) -> FieldRule:
        where = f"fields.{name}."
        message = self._message(db, self.get(table, "message", str, where), where + "message")
        signals = self.get(table, "signals", list, where)
        if not signals:
            raise self.fail(where + "signals", "must name at least one signal")
        for sig in signals:
            if not isinstance(sig, str):
                raise self.fail(where + "signals", f"expected signal names, got {sig!r}")
            self._signal(message, sig, where + "signals")
        combine = self.get(table, "combine", str, where, "sum")
        if combine not in _COMBINE:
            raise self.fail(where + "combine", f"must be one of {', '.join(_COMBINE)}")
        sign = self.get(table, "sign_signal", str, where, None)
        if sign is not None:
            self._signal(message, sign, where + "sign_signal")
            if sign in signals:
                raise self.fail(where + "sign_signal", "must not be one of the field's signals")
        invalid = self.get(table, "invalid", _NUMBER, where, None)
        unit, si, factor = self._conversion(name, message, signals, table, where)
        return FieldRule(name, message.name, tuple(signals), combine, unit, si, factor,
                         None if invalid is None else float(invalid), sign)

    def _conversion(self, name: str, message, signals: list[str], table: dict,
                    where: str) -> tuple[str, str, float]:
        """(unit, SI unit, factor) of a field: ``scale`` if given, else the unit (the
        profile's, else the DBC's), which must convert to the field's SI unit."""
        scale = self.get(table, "scale", _NUMBER, where, None)
        stated = self.get(table, "unit", str, where, None)
        if scale is not None:
            if not math.isfinite(scale) or scale == 0:
                raise self.fail(where + "scale", f"must be a finite non-zero number, "
                                                 f"got {scale!r}")
            if stated is not None:
                raise self.fail(where + "scale", "give unit or scale, not both")
            return "scale", FIELD_SI[name][0], float(scale)
        unit = self._unit(message, signals, stated, where)
        si = si_unit(unit)
        if si not in FIELD_SI[name]:
            hint = (f"give unit (known: {known_units()}) or scale ({FIELD_SI[name][0]} per "
                    f"DBC unit)")
            what = "no unit" if unit == "raw" else f"{unit!r}, which is not {_DIMENSION[name]}"
            raise self.fail(where + ("unit" if stated else "signals"),
                            f"{message.name} gives {what}; {hint}")
        return unit, si, to_si_factor(unit)

    def _unit(self, message, signals: list[str], unit: str | None, where: str) -> str:
        """The canonical unit: the profile's if stated (whatever the DBC's text says), else
        the DBC's; ``raw`` where neither gives one."""
        dbc_units = {self._signal(message, s, where + "signals").unit or None for s in signals}
        dbc_units.discard(None)
        if len({canonical(u) or u for u in dbc_units}) > 1:
            raise self.fail(where + "signals", f"signals have different units {sorted(dbc_units)}")
        if unit is not None:
            known = canonical(unit)
            if known is None:
                raise self.fail(where + "unit", f"unknown unit {unit!r} (known: "
                                                f"{known_units()}, and common spellings)")
            return known
        dbc_unit = next(iter(dbc_units), None)
        if dbc_unit is None:
            return "raw"
        known = canonical(dbc_unit)
        if known is None:
            raise self.fail(where + "unit", f"the DBC's unit {dbc_unit!r} of {message.name} is "
                                            f"not known: state unit (known: {known_units()}) "
                                            f"or scale in the profile")
        return known

    def _flags(self, db: Database) -> dict[str, FlagRule]:
        out = {}
        tables = self.get(self.raw, "flags", dict, "", {})
        for name in tables:
            where = f"flags.{name}."
            table = self.table(tables, name, "flags.", _FLAG_KEYS, required=True)
            message = self._message(db, self.get(table, "message", str, where), where + "message")
            signal = self.get(table, "signal", str, where)
            self._signal(message, signal, where + "signal")
            out[name] = FlagRule(name, message.name, signal)
        clash = sorted(set(out) & set(FIELDS))
        if clash:
            raise self.fail(f"flags.{clash[0]}", "a flag cannot share a field's name")
        return out

    def _command(self, db: Database) -> CommandSpec | None:
        table = self.table(self.raw, "command", "", _COMMAND_KEYS)
        if table is None:
            return None
        where = "command."
        message = self._message(db, self.get(table, "message", str, where), where + "message")
        kind = self.get(table, "kind", str, where)
        if kind not in _COMMAND_KINDS:
            raise self.fail(where + "kind", f"must be one of {', '.join(_COMMAND_KINDS)}")
        value_signal = self.get(table, "value_signal", str, where)
        self._signal(message, value_signal, where + "value_signal")
        unit = self._unit(message, [value_signal], self.get(table, "unit", str, where, None), where)
        if si_unit(unit) not in FIELD_SI[kind]:
            raise self.fail(where + "unit", f"{unit!r} is not {_DIMENSION[kind]}")
        enable = self.get(table, "enable_signal", str, where)
        self._signal(message, enable, where + "enable_signal")
        fixed = self.get(table, "fixed", dict, where, {})
        for sig, value in fixed.items():
            self._signal(message, sig, where + f"fixed.{sig}")
            if (not isinstance(value, _NUMBER) or isinstance(value, bool)
                    or not math.isfinite(value)):
                raise self.fail(where + f"fixed.{sig}", f"expected a finite number, got {value!r}")
            if sig in (value_signal, enable):
                raise self.fail(where + f"fixed.{sig}", "the runtime sets this signal itself")
        return CommandSpec(message.name, kind, value_signal, unit, to_si_factor(unit), enable,
                           dict(fixed))

    def _override(self, db: Database, torque: FieldRule | None) -> float | None:
        """The driver-torque threshold, in the torque field's unit; it must be one the torque
        signal can report (and, in Nm, one a human applies), or the override never trips."""
        table = self.table(self.raw, "override", "", _OVERRIDE_KEYS) or {}
        key = "override.driver_torque_nm"
        value = self.get(table, "driver_torque_nm", _NUMBER, "override.", None)
        if value is None:
            return None
        if torque is None:
            raise self.fail(key, "needs [fields.torque] (without a torque signal the override "
                                 "comes from [flags.override])")
        if not math.isfinite(value) or not value > 0:
            raise self.fail(key, f"must be a positive number, got {value!r}")
        if torque.si_unit == "Nm" and value > _MAX_OVERRIDE_NM:
            raise self.fail(key, f"{value!r} Nm is more than a driver applies "
                                 f"(at most {_MAX_OVERRIDE_NM:g})")
        reach = self._torque_reach(db, torque)
        if reach is not None and value >= reach:
            raise self.fail(key, f"{value!r} is beyond what {torque.message}.{torque.signals[0]} "
                                 f"can report ({reach:g} in {torque.unit}): the override could "
                                 f"never trip")
        return float(value)

    @staticmethod
    def _torque_reach(db: Database, torque: FieldRule) -> float | None:
        """The largest |torque| the field's signals can carry, in the profile's unit."""
        message = db.get_message_by_name(torque.message)
        total = 0.0
        for name in torque.signals:
            sig = next(s for s in message.signals if s.name == name)
            if sig.minimum is not None and sig.maximum is not None:
                ends = (sig.minimum, sig.maximum)
            else:
                raw = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed \
                    else (0, (1 << sig.length) - 1)
                ends = tuple(sig.offset + sig.scale * r for r in raw)
            total += max(abs(e) for e in ends)
        total *= torque.factor  # in the field's unit (SI, or raw)
        return total / len(torque.signals) if torque.combine == "mean" else total


_DIMENSION = {"angle": "an angle", "speed": "a speed", "torque": "a torque"}
_KIND_TEXT = {"dict": "a table", "list": "a list", "str": "a string", "bool": "true or false",
              "int or float": "a number"}
