"""The vehicle-level live reader: latest angle, speed, torque and flags with their freshness.

:class:`VehicleReader` is a :class:`~invehicle.bus.reader.BusReader` that also runs the
profile's field extractor on every accepted frame, so it keeps the latest
:class:`~invehicle.vehicle.fields.FieldUpdate` of every field (angle rad, speed m/s, torque)
and flag (override, kit_fault, ...) and hands new ones to subscribers (the state estimator)
on the Notifier thread. A field is fresh while the message carrying it is within its timeout;
an update withheld because its signal held the "invalid" marker does not refresh it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from ..bus.reader import BusReader, Clock, ReaderHealth, add_subscriber
from ..bus.spec import DEFAULT_BUS, BusSpec, open_bus
from ..bus.validate import DecodedFrame
from .fields import FieldUpdate
from .profile import VehicleProfile
from .stream import StateStream

__all__ = ["VehicleSnapshot", "VehicleReader", "open_vehicle_reader"]


@dataclass(frozen=True)
class VehicleSnapshot:
    """Latest field and flag values at ``now`` (reader clock, s), with ages and freshness."""

    now: float
    fields: dict[str, FieldUpdate]
    flags: dict[str, FieldUpdate]
    ages: dict[str, float]  # field or flag name -> seconds since its last update
    fresh: dict[str, bool]  # every field and flag of the profile (False if never seen)
    health: ReaderHealth

    @property
    def complete(self) -> bool:
        """Every field and flag of the profile has a fresh value."""
        return all(self.fresh.values())


class VehicleReader(BusReader):
    """A BusReader that keeps the profile's fields and flags; see the module docstring."""

    def __init__(self, profile: VehicleProfile, *, channels: Iterable[str] | None = None,
                 clock: Clock = time.time) -> None:
        self.profile = profile
        self.stream = StateStream(profile, channels)
        super().__init__(self.stream.validator.codec, clock=clock,
                         validator=self.stream.validator)
        self._values: dict[str, tuple[FieldUpdate, float]] = {}
        self._field_subscribers: list[Callable[[FieldUpdate], None]] = []
        self._timeouts = {rule.field: self.codec.spec(rule.message).timeout_s
                          for rule in profile.fields.values()}
        self._timeouts.update({flag.name: self.codec.spec(flag.message).timeout_s
                               for flag in profile.flags.values()})

    def filter_messages(self) -> frozenset[str]:
        """With ``kernel_filters``: only the messages carrying the profile's fields and flags."""
        return self.profile.watched_messages

    def _on_accepted(self, frame: DecodedFrame, received: float) -> Sequence[FieldUpdate]:
        updates = self.stream.extract(frame) + self.stream.extractor.flags(frame)
        for update in updates:
            self._values[update.field] = (update, received)
        return updates

    def _publish(self, events: Sequence[FieldUpdate]) -> None:
        for callback in list(self._field_subscribers):
            for update in events:
                self._call(callback, update)

    def subscribe_fields(self, callback: Callable[[FieldUpdate], None]) -> Callable[[], None]:
        """Call ``callback(update)`` for every field and flag update; returns unsubscribe."""
        return add_subscriber(self._lock, self._field_subscribers, callback)

    def value(self, name: str) -> FieldUpdate | None:
        """The latest update of field or flag ``name`` (None if none yet)."""
        self._check_name(name)
        with self._lock:
            item = self._values.get(name)
        return None if item is None else item[0]

    def field_age(self, name: str, now: float | None = None) -> float:
        """Seconds since ``name`` last got a value, on the reader's clock (inf if never)."""
        self._check_name(name)
        with self._lock:
            item = self._values.get(name)
        if item is None:
            return float("inf")
        return (self.clock() if now is None else now) - item[1]

    def field_is_fresh(self, name: str, now: float | None = None) -> bool:
        return self.field_age(name, now) <= self._timeouts[name]

    def vehicle_snapshot(self, now: float | None = None) -> VehicleSnapshot:
        """A consistent copy of every field and flag, with ages and freshness at ``now``."""
        with self._lock:
            now = self.clock() if now is None else now
            values = dict(self._values)
            health = self.health()
        ages = {name: now - received for name, (_, received) in values.items()}
        fresh = {name: ages.get(name, float("inf")) <= timeout
                 for name, timeout in self._timeouts.items()}
        fields = {n: u for n, (u, _) in values.items() if n in self.profile.fields}
        flags = {n: u for n, (u, _) in values.items() if n in self.profile.flags}
        return VehicleSnapshot(now, fields, flags, ages, fresh, health)

    def _check_name(self, name: str) -> None:
        if name not in self._timeouts:
            raise KeyError(f"{name!r} is neither a field nor a flag of profile "
                           f"{self.profile.name} (known: {', '.join(sorted(self._timeouts))})")


def open_vehicle_reader(profile: VehicleProfile, spec: str | BusSpec | None = DEFAULT_BUS, *,
                        clock: Clock = time.time, kernel_filters: bool = False) -> VehicleReader:
    """Open the bus ``spec`` names and start a VehicleReader on it; ``stop()`` closes both.

    ``kernel_filters``: receive only the profile's watched messages (filtered in the kernel on
    socketcan; see :meth:`BusReader.start`), what a reader on a loaded vehicle bus should do.
    """
    reader = VehicleReader(profile, clock=clock)
    bus = open_bus(spec)
    try:
        reader.start(bus, own=True, kernel_filters=kernel_filters)
    except Exception:
        bus.shutdown()
        raise
    return reader
