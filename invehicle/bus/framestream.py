"""Frames of a log in, verdicts out: the validator with the log's channel and time checks.

:class:`FrameStream` is what ``invehicle dump --dbc`` runs (any DBC, no vehicle); the
vehicle's :class:`~invehicle.vehicle.stream.StateStream` builds on it. Reading a log it
decides the vehicle-bus channels (:mod:`.channels`), marks timestamps with
:func:`~invehicle.bus.timeline.mark_times` (an outlier is rejected alone, a clock step
followed), counts unreadable lines, and keeps the notes a user should see. :func:`loss_line`
says in one line how many frames were lost and why.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import can

from .channels import choose_channels
from .codec import MessageCodec
from .logio import LogProblem, LogReader
from .reasons import REASON_TEXT, Anomaly
from .timeline import TimeMark, mark_times
from .validate import FrameValidator, Verdict

__all__ = ["FrameStream", "LOSS_REASONS", "loss_line"]

# rejections that lose data the log holds (not: frames of other messages or channels, frames
# that carry no data, or a sensor's own "invalid" marker)
LOSS_REASONS = ("bad_crc", "bad_counter", "bad_dlc", "decode_error", "stale", "fd_frame",
                "bad_time", "malformed_line")


class FrameStream:
    """Validates frames; ``read(path)`` runs a whole log through it (see the module docstring).

    ``channels``: the vehicle-bus channels (None: every channel). ``explicit``: the user named
    them, so a log without them is refused instead of being read on its only channel.
    """

    def __init__(self, codec: MessageCodec, channels: Iterable[str] | None = None, *,
                 explicit: bool = False) -> None:
        self.wanted = None if channels is None else tuple(channels)
        self.explicit = explicit
        self.validator = FrameValidator(codec, self.wanted)
        self.notes: list[str] = []
        self.frames = 0  # frames read from logs
        self.log_problems = 0
        self.problems: list[LogProblem] = []  # the LogProblems of the last log (first 1,000)

    def check(self, msg: can.Message, mark: TimeMark | None = None) -> Verdict:
        """One frame's verdict; ``mark``: what the log's timeline found at it."""
        if mark is not None:
            if mark.kind == "outlier":
                return self.validator.reject_time(msg, mark.detail)
            if mark.offset_s < 0:
                self.validator.rebase(mark.offset_s, mark.detail, msg.timestamp)
            else:
                self.validator.health.note(Anomaly(msg.timestamp, "*", "clock_step",
                                                   mark.detail))
        return self.validator.check(msg)

    def read(self, path) -> Iterator[tuple[can.Message, Verdict]]:
        """Every frame of the log at ``path`` with its verdict; bad lines are counted."""
        reader = LogReader(path)
        choice = choose_channels(path, self.wanted, explicit=self.explicit)
        self.validator.channels = choice.channels
        if choice.note:
            self._note(choice.note)
        check = self.validator.check
        try:
            for msg, mark in mark_times(reader):
                self.frames += 1
                yield msg, check(msg) if mark is None else self.check(msg, mark)
                self.log_problems = reader.problem_count
        finally:
            self.log_problems = reader.problem_count
            self.problems = reader.problems
            for note in reader.notes:
                self._note(f"{path}: {note}")
        self.reader = reader

    def _note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)

    def stats(self) -> dict:
        out = self.validator.health.as_dict()
        rejected = dict(out["rejected"])
        if self.log_problems:
            rejected["malformed_line"] = self.log_problems
        out["rejected"] = dict(sorted(rejected.items()))
        return out

    def clock_steps(self) -> list[Anomaly]:
        return [a for a in self.validator.health.anomalies if a.kind == "clock_step"]

    def loss_line(self) -> str | None:
        return loss_line(self.stats(), self.frames + self.log_problems, self.clock_steps(),
                         self.validator.health.first_detail)


def loss_line(stats: dict, total: int, steps: list[Anomaly] = (),
              first: dict[str, str] | None = None) -> str | None:
    """``lost N of M frames: reason n (what it means; the first one's detail), ...; K clock
    step(s) ...``, or None when nothing was lost."""
    lost = {r: n for r, n in stats["rejected"].items() if r in LOSS_REASONS and n}
    first = first or {}
    parts = []
    if lost:
        why = ", ".join(f"{r} {n:,} ({REASON_TEXT[r]}"
                        f"{'; first: ' + first[r] if r in first else ''})"
                        for r, n in lost.items())
        parts.append(f"lost {sum(lost.values()):,} of {total:,} frames: {why}")
    if steps:
        shown = "; ".join(a.detail for a in steps[:3])
        more = f" and {len(steps) - 3} more" if len(steps) > 3 else ""
        parts.append(f"{len(steps)} clock step(s) ({shown}{more}): the stream resumed on the "
                     f"new clock")
    return "; ".join(parts) or None
