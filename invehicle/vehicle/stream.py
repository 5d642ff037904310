"""Frames in, vehicle-state updates out: the validator and the field extractor in one place.

Used for logs (``invehicle decode``), for live buses (the reader) and for datasets built from
recorded drives, so all three apply exactly the same checks. Logs get the bus layer's channel
decision and time checks (:class:`~invehicle.bus.framestream.FrameStream`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import can

from ..bus.framestream import FrameStream
from ..bus.timeline import TimeMark
from ..bus.validate import DecodedFrame, Verdict
from .fields import FieldExtractor, FieldUpdate
from .profile import VehicleProfile

__all__ = ["StateStream", "decode_log"]


class StateStream(FrameStream):
    """Validates frames and extracts field updates; ``stats()`` counts everything seen.

    ``channels``: which channels are the vehicle bus. ``"profile"`` uses the profile's list (for
    multi-channel logs; a log of one other channel is read on it, see
    :mod:`invehicle.bus.channels`), ``None`` accepts all (a live bus is the vehicle bus by
    construction); a list given by the user is ``explicit``.
    """

    def __init__(self, profile: VehicleProfile,
                 channels: Iterable[str] | str | None = "profile") -> None:
        explicit = channels not in ("profile", None)
        if channels == "profile":
            channels = profile.channels
        super().__init__(profile.codec(), channels, explicit=explicit)  # type: ignore[arg-type]
        self.profile = profile
        self.extractor = FieldExtractor(profile)
        self.updates: dict[str, int] = {f: 0 for f in profile.fields}

    def feed(self, msg: can.Message,
             mark: TimeMark | None = None) -> tuple[Verdict, list[FieldUpdate]]:
        """One frame in: its verdict, and the field updates it gives if accepted."""
        verdict = self.validator.check(msg) if mark is None else self.check(msg, mark)
        if not isinstance(verdict, DecodedFrame):
            return verdict, []
        return verdict, self.extract(verdict)

    def extract(self, frame: DecodedFrame) -> list[FieldUpdate]:
        """The field updates of an accepted frame, counted per field."""
        updates = self.extractor.extract(frame)
        for update in updates:
            self.updates[update.field] += 1
        return updates

    def stats(self) -> dict:
        out = super().stats()
        rejected = dict(out["rejected"])
        invalid = sum(self.extractor.invalid.values())
        if invalid:
            rejected["invalid_value"] = rejected.get("invalid_value", 0) + invalid
        out["rejected"] = dict(sorted(rejected.items()))
        out["updates"] = dict(self.updates)
        return out


def decode_log(path, stream: StateStream) -> Iterator[tuple[can.Message, Verdict, list[FieldUpdate]]]:
    """Feed every message of the log at ``path`` through ``stream``; bad lines are counted."""
    for msg, verdict in stream.read(path):
        updates = stream.extract(verdict) if isinstance(verdict, DecodedFrame) else []
        yield msg, verdict, updates
