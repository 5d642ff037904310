"""Turn validated frames into vehicle-state field updates in SI units."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from ..bus.validate import DecodedFrame
from .profile import FieldRule, VehicleProfile

__all__ = ["FieldUpdate", "FieldExtractor"]


@dataclass(frozen=True, slots=True)
class FieldUpdate:
    """One new value of ``field`` (angle rad, speed m/s, torque Nm or raw) at log/bus time t."""

    t: float
    field: str
    value: float
    message: str
    channel: str | None


class FieldExtractor:
    """Maps decoded frames to field updates using the profile's rules.

    A signal holding its profile-declared ``invalid`` marker yields no update and is counted in
    :attr:`invalid` (per field), so a sensor reporting "unknown" never becomes a real zero.
    """

    def __init__(self, profile: VehicleProfile) -> None:
        self.profile = profile
        self.rules: dict[str, list[FieldRule]] = {}
        for rule in profile.fields.values():
            self.rules.setdefault(rule.message, []).append(rule)
        self.invalid: Counter = Counter()

    def extract(self, frame: DecodedFrame) -> list[FieldUpdate]:
        rules = self.rules.get(frame.message)
        if not rules:
            return []
        out = []
        signals = frame.signals
        for rule in rules:
            values = [signals[name] for name in rule.signals]
            if rule.invalid is not None and any(abs(v - rule.invalid) < 1e-9 for v in values):
                self.invalid[rule.field] += 1
                continue
            total = sum(values)
            if rule.combine == "mean":
                total /= len(values)
            out.append(FieldUpdate(frame.t, rule.field, total * rule.factor, frame.message,
                                   frame.channel))
        return out
