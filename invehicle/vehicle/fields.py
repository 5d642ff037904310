"""Turn validated frames into vehicle-state field updates in SI units."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from ..bus.validate import DecodedFrame
from .profile import FieldRule, FlagRule, VehicleProfile

__all__ = ["FieldUpdate", "FieldExtractor"]


@dataclass(frozen=True, slots=True)
class FieldUpdate:
    """One new value of ``field`` at log/bus time ``t`` (s).

    Fields are angle (rad), speed (m/s) and torque (Nm, or the DBC's raw units where the profile
    says ``raw``); flags (override, kit_fault, ...) reuse this type with value 0.0 or 1.0.
    """

    t: float
    field: str
    value: float
    message: str
    channel: str | None


class FieldExtractor:
    """Maps decoded frames to field updates using the profile's rules.

    A signal holding its profile-declared ``invalid`` marker yields no update and is counted in
    :attr:`invalid` (per field), so a sensor reporting "unknown" never becomes a real zero. A
    signal absent from a frame (a multiplexed one in another mode) yields no update either.
    A sign-magnitude field (``sign_signal``) is negated where its sign signal is set: cantools
    decodes the magnitude and the sign as two signals, and only the profile knows they are one.
    """

    def __init__(self, profile: VehicleProfile) -> None:
        self.profile = profile
        self.rules: dict[str, list[FieldRule]] = {}
        for rule in profile.fields.values():
            self.rules.setdefault(rule.message, []).append(rule)
        self.flag_rules: dict[str, list[FlagRule]] = {}
        for flag in profile.flags.values():
            self.flag_rules.setdefault(flag.message, []).append(flag)
        self.invalid: Counter = Counter()

    def extract(self, frame: DecodedFrame) -> list[FieldUpdate]:
        """The field updates (angle/speed/torque) ``frame`` carries, in SI units."""
        rules = self.rules.get(frame.message)
        if not rules:
            return []
        out = []
        signals = frame.signals
        for rule in rules:
            try:
                values = [signals[name] for name in rule.signals]
            except KeyError:
                continue
            if rule.invalid is not None and any(abs(v - rule.invalid) < 1e-9 for v in values):
                self.invalid[rule.field] += 1
                continue
            total = sum(values)
            if rule.combine == "mean":
                total /= len(values)
            if rule.sign_signal is not None:
                sign = signals.get(rule.sign_signal)
                if sign is None:
                    continue
                if sign:
                    total = -total
            out.append(FieldUpdate(frame.t, rule.field, total * rule.factor, frame.message,
                                   frame.channel))
        return out

    def flags(self, frame: DecodedFrame) -> list[FieldUpdate]:
        """The profile's flags ``frame`` carries, as 0.0/1.0 updates named after the flag."""
        rules = self.flag_rules.get(frame.message)
        if not rules:
            return []
        out = []
        for rule in rules:
            value = frame.signals.get(rule.signal)
            if value is not None:
                out.append(FieldUpdate(frame.t, rule.name, 1.0 if value else 0.0,
                                       frame.message, frame.channel))
        return out
