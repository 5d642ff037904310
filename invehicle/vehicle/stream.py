"""Frames in, vehicle-state updates out: the validator and the field extractor in one place.

Used for logs (``invehicle decode``), for live buses (the reader) and for datasets built from
recorded drives, so all three apply exactly the same checks.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import can

from ..bus.logio import LogReader
from ..bus.validate import DecodedFrame, FrameValidator, Verdict
from .fields import FieldExtractor, FieldUpdate
from .profile import VehicleProfile

__all__ = ["StateStream", "decode_log"]


class StateStream:
    """Validates frames and extracts field updates; ``stats()`` counts everything seen.

    ``channels``: which channels are the vehicle bus. ``"profile"`` uses the profile's list (for
    multi-channel logs), ``None`` accepts all (a live bus is the vehicle bus by construction).
    """

    def __init__(self, profile: VehicleProfile,
                 channels: Iterable[str] | str | None = "profile") -> None:
        if channels == "profile":
            channels = profile.channels
        self.profile = profile
        self.validator = FrameValidator(profile.codec(), channels)  # type: ignore[arg-type]
        self.extractor = FieldExtractor(profile)
        self.updates: dict[str, int] = {f: 0 for f in profile.fields}
        self.log_problems = 0
        self.problems: list = []  # the LogProblems of the last decoded log (first 1,000)

    def feed(self, msg: can.Message) -> tuple[Verdict, list[FieldUpdate]]:
        """One frame in: its verdict, and the field updates it gives if accepted."""
        verdict = self.validator.check(msg)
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
        out = self.validator.health.as_dict()
        rejected = dict(out["rejected"])
        invalid = sum(self.extractor.invalid.values())
        if invalid:
            rejected["invalid_value"] = rejected.get("invalid_value", 0) + invalid
        if self.log_problems:
            rejected["malformed_line"] = self.log_problems
        out["rejected"] = dict(sorted(rejected.items()))
        out["updates"] = dict(self.updates)
        return out


def decode_log(path, stream: StateStream) -> Iterator[tuple[can.Message, Verdict, list[FieldUpdate]]]:
    """Feed every message of the log at ``path`` through ``stream``; bad lines are counted."""
    reader = LogReader(path)
    for msg in reader:
        verdict, updates = stream.feed(msg)
        yield msg, verdict, updates
        stream.log_problems = reader.problem_count
    stream.log_problems = reader.problem_count
    stream.problems = reader.problems
