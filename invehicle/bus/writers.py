"""Log writers: python-can's, with what they would lose either kept or counted.

python-can's candump -L writer writes every error frame as a bus error with zero data (the
error class, in the ID bits, and the error bytes are lost) and every remote frame without its
DLC; :class:`CandumpWriter` writes both whole, as candump does (hand-written for those two
frame kinds only). Its TRC writer drops remote and error frames with a log warning, and CSV has
no column for CAN FD: :class:`CountingWriter` counts such frames as not written, so a
recording says what it could not keep instead of losing it quietly.

A recording of one bus (``invehicle record``) in a format that numbers its channels (ASC,
BLF, TRC) is written as channel 1, which reads back as ``can0`` (see :mod:`.logio`), whatever
the bus was called; python-can would number it by the digits at the end of its name.
"""

from __future__ import annotations

import copy
import gzip
from collections import Counter
from pathlib import Path

import can
from can.io.canutils import CanutilsLogWriter

__all__ = ["CandumpWriter", "CountingWriter", "open_writer", "NUMBERED", "CANNOT_HOLD"]

_CAN_ERR_FLAG = 0x20000000
NUMBERED = (".asc", ".blf", ".trc")
# frame kinds a format cannot hold as python-can writes it
CANNOT_HOLD: dict[str, frozenset[str]] = {
    ".trc": frozenset({"remote", "error"}),
    ".csv": frozenset({"fd"}),
}
# ... and kinds it holds only in part (written, and counted): ASC keeps no error class
IN_PART: dict[str, dict[str, str]] = {
    ".asc": {"error": "without their error class"},
}


class CandumpWriter(CanutilsLogWriter):
    """candump -L, with error frames' class and data and remote frames' DLC kept."""

    def on_message_received(self, msg: can.Message) -> None:
        if not (msg.is_error_frame or (msg.is_remote_frame and msg.dlc)):
            super().on_message_received(msg)
            return
        if self.last_timestamp is None:
            self.last_timestamp = msg.timestamp or 0.0
        timestamp = max(msg.timestamp or 0.0, self.last_timestamp)
        channel = msg.channel if msg.channel is not None else self.channel
        if isinstance(channel, int) or (isinstance(channel, str) and channel.isdigit()):
            channel = f"can{channel}"
        if msg.is_error_frame:
            frame = f"{_CAN_ERR_FLAG | (msg.arbitration_id & 0x1FFFFFFF):08X}#" \
                    f"{bytes(msg.data or b'').hex().upper()}"
            eol = ""
        else:
            can_id = f"{msg.arbitration_id:08X}" if msg.is_extended_id \
                else f"{msg.arbitration_id:03X}"
            frame = f"{can_id}#R{msg.dlc}"
            eol = " R" if msg.is_rx else " T"
        self.file.write(f"({timestamp:f}) {channel} {frame}{eol}\n")


class CountingWriter(can.Listener):
    """Passes frames to a python-can writer; counts those its format cannot hold (not passed).

    ``channel``: write every frame on this channel number (the one recorded bus).
    """

    def __init__(self, writer: can.Listener, suffix: str, channel: int | None = None) -> None:
        self.writer = writer
        self.suffix = suffix
        self.channel = channel
        self.cannot = CANNOT_HOLD.get(suffix, frozenset())
        self.in_part = IN_PART.get(suffix, {})
        self.not_written: Counter = Counter()
        self.written_in_part: Counter = Counter()

    def on_message_received(self, msg: can.Message) -> None:
        kind = "error" if msg.is_error_frame else "remote" if msg.is_remote_frame else \
            "fd" if msg.is_fd else None
        if kind in self.cannot:
            self.not_written[kind] += 1
            return
        if kind in self.in_part:
            self.written_in_part[kind] += 1
        if self.channel is not None and msg.channel != self.channel:
            msg = copy.copy(msg)  # the other listeners see the frame as it came
            msg.channel = self.channel
        self.writer.on_message_received(msg)

    def on_error(self, exc: Exception) -> None:
        self.writer.on_error(exc)

    def stop(self) -> None:
        self.writer.stop()

    def report(self) -> str | None:
        """One line naming the frames not written (or written in part), or None."""
        parts = []
        if self.not_written:
            kinds = ", ".join(f"{n} {kind} frame(s)"
                              for kind, n in sorted(self.not_written.items()))
            parts.append(f"not written: {kinds} (the {self.suffix} format cannot hold them)")
        for kind, n in sorted(self.written_in_part.items()):
            parts.append(f"{n} {kind} frame(s) written {self.in_part[kind]} (the {self.suffix} "
                         f"format keeps none)")
        return "; ".join(parts) or None


def open_writer(path: Path, one_bus: bool = False) -> CountingWriter:
    """The writer for ``path`` (``.gz`` compresses the text formats); ``one_bus``: the frames
    are one bus (a recording), written as channel 1 where the format numbers channels."""
    from .logio import log_suffix

    suffix = log_suffix(path)
    if suffix == ".log":
        gzipped = path.suffix.lower() == ".gz"
        inner: can.Listener = CandumpWriter(gzip.open(path, "wt", encoding="ascii")
                                            if gzipped else str(path))
    else:
        inner = can.Logger(str(path))
    return CountingWriter(inner, suffix, 0 if one_bus and suffix in NUMBERED else None)
