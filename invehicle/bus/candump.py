"""candump's text formats: which one a file is in, and readers for them.

``candump -L`` (the log format, ``(1436509052.249713) vcan0 123#11223344``) is what
python-can's ``CanutilsLogReader`` reads; :func:`read_log_format` reads it here instead, from
the one regular expression that already checks each line's shape (hand-written for speed:
python-can's reader was half the time of ``invehicle decode`` end to end, and it accepts
lines its own writer never makes, so every line had to be matched a second time anyway; the
result is the same frames, tests/bus/test_logio.py compares the two). What candump prints
without ``-L`` no library reads: the console format, optionally with a
timestamp (``-ta`` absolute, ``-tA`` local date and time, ``-td`` delta to the previous frame,
``-tz`` since the first frame) and extra information (``-x``: RX/TX and the FD flags)::

     (1436509052.249713)  vcan0  RX - -  123   [4]  11 22 33 44
      vcan0  12345678   [2]  AA BB
      vcan0  123   [4]  remote request
      vcan0  123  [12]  00 11 22 33 44 55 66 77 88 99 AA BB        (CAN FD: two-digit length)
      vcan0  20000080   [8]  00 00 00 00 00 00 00 00   ERRORFRAME

:class:`ConsoleReader` reads those lines (hand-written: no library reads them; the layout is
can-utils' ``snprintf_long_canframe``). A file without absolute times (no timestamp, ``-td``,
``-tz``) gets relative times from 0 and says so once (:attr:`ConsoleReader.time_note`); without
timestamps at all every frame is at time 0 (replay sends them back to back).
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterable, Iterator

import can

__all__ = ["sniff", "ConsoleReader", "read_log_format", "LOG_LINE", "CHANNEL_OF_LINE",
           "ASCII_TAIL"]

_CAN_ERR_FLAG = 0x20000000
_FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))

# candump -L: "(sec.frac) chan ID#DATA [R|T]", ID 3 or 8 hex digits; DATA hex pairs,
# "R[dlc]" for remote frames, "#F" + hex pairs for CAN FD.
LOG_LINE = re.compile(
    r"^\(\d+(?:\.\d+)?\)\s+(\S+)\s+([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#"
    r"((?:[0-9A-Fa-f]{2}){0,8}|[Rr][0-8]?|#[0-9A-Fa-f](?:[0-9A-Fa-f]{2}){0,64})(?:\s+[RTrt])?$"
)
_LOG_FRAME = re.compile(
    r"^\s*\((\d+(?:\.\d+)?)\)\s+(\S+)\s+([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#"
    r"((?:[0-9A-Fa-f]{2}){0,8}|[Rr][0-8]?|#[0-9A-Fa-f](?:[0-9A-Fa-f]{2}){0,64})(?:\s+([RTrt]))?\s*$"
)
_CONSOLE = re.compile(
    r"^\s*(?:\((?P<ts>[^)]*)\)\s+)?(?P<dev>\S+)\s+"
    r"(?:(?P<dir>RX|TX)\s+(?P<f1>[-BS])\s+(?P<f2>[-ER])\s+)?"
    r"(?P<id>[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})\s+"
    r"(?:\[(?P<len>\d{1,2})\]|\{(?P<dlc>[0-9A-Fa-f])\})\s*(?P<rest>.*?)\s*$")
ASCII_TAIL = re.compile(r"\s+'.*'$")  # candump -a: the payload as ASCII after the hex
_HEX_BYTES = re.compile(r"^(?:[0-9A-Fa-f]{2}(?:\s+[0-9A-Fa-f]{2})*)?$")
# the channel of a -L or console line, for scanning a file's channels without parsing it
CHANNEL_OF_LINE = re.compile(r"^\s*(?:\([^)]*\)\s+)?(\S+)\s", re.M)
_DATE = "%Y-%m-%d %H:%M:%S"


def read_log_format(lines: Iterable[str],
                    problem: Callable[[int, str], None]) -> Iterator[can.Message]:
    """The frames of candump -L ``lines``; a line that is not one goes to ``problem(number,
    text)`` (blank lines are fine). Error frames keep their class (the ID bits) and data."""
    match_line = _LOG_FRAME.match
    message = can.Message
    for number, line in enumerate(lines, 1):
        match = match_line(line)
        if match is None:
            if line.strip():
                problem(number, line)
            continue
        stamp, channel, can_id, data, direction = match.groups()
        if channel.isdigit():
            channel = f"can{channel}"
        frame_id = int(can_id, 16)
        extended = len(can_id) == 8
        if (not extended and frame_id > 0x7FF) or (data[:1] == "#" and
                                                   (len(data) - 2) // 2 not in _FD_LENGTHS):
            problem(number, line)  # a 3-digit ID above 0x7FF; an FD length not in use
            continue
        is_rx = direction not in ("T", "t")
        head = data[:1]
        if extended and frame_id & _CAN_ERR_FLAG:
            payload = b"" if head in ("#", "R", "r") else bytes.fromhex(data)
            yield message(timestamp=float(stamp), arbitration_id=frame_id & 0x1FFFFFFF,
                          is_extended_id=True, is_error_frame=True, data=payload,
                          dlc=len(payload), channel=channel, is_rx=is_rx)
        elif head in ("R", "r"):
            yield message(timestamp=float(stamp), arbitration_id=frame_id,
                          is_extended_id=extended, is_remote_frame=True,
                          dlc=int(data[1:]) if len(data) > 1 else 0, channel=channel,
                          is_rx=is_rx)
        elif head == "#":
            flags = int(data[1], 16)
            payload = bytes.fromhex(data[2:])
            yield message(timestamp=float(stamp), arbitration_id=frame_id,
                          is_extended_id=extended, is_fd=True, bitrate_switch=bool(flags & 1),
                          error_state_indicator=bool(flags & 2), data=payload,
                          dlc=len(payload), channel=channel, is_rx=is_rx,
                          check=False)
        else:
            payload = bytes.fromhex(data)
            yield message(timestamp=float(stamp), arbitration_id=frame_id,
                          is_extended_id=extended, data=payload, dlc=len(payload),
                          channel=channel, is_rx=is_rx)


def sniff(lines: Iterable[str]) -> str:
    """``"log"`` (candump -L) or ``"console"``, by which matches more of the first lines."""
    log = console = 0
    for line in lines:
        text = line.strip()
        if not text:
            continue
        log += bool(LOG_LINE.match(text))
        console += bool(_CONSOLE.match(text))
    return "log" if log >= console else "console"


class ConsoleReader:
    """Frames from candump's console lines; bad lines go to ``problem(number, text, why)``.

    ``-td`` and ``-tz`` print the same ``(000.012345)``; they are told apart on the first
    frames: ``-tz`` never decreases, ``-td`` restarts at every frame.
    """

    SNIFF_FRAMES = 64

    def __init__(self, lines: Iterable[str], problem: Callable[[int, str, str], None]) -> None:
        self.lines = lines
        self.problem = problem
        self.number = 0  # of the line being read
        self.time_note: str | None = None
        self._mode: str | None = None  # "a", "A", "d", "z" or "none", from the first frame
        self._clock = 0.0

    def __iter__(self) -> Iterator[can.Message]:
        pending: list[can.Message] = []  # relative stamps not yet told apart (-td or -tz)
        for msg in self._frames():
            if self._mode not in ("d", "z") or self.time_note is not None:
                yield self._timed(msg)
                continue
            pending.append(msg)
            if len(pending) >= self.SNIFF_FRAMES:
                yield from self._decide(pending)
                pending = []
        if pending:
            yield from self._decide(pending)

    def _decide(self, pending: list[can.Message]) -> Iterator[can.Message]:
        raw = [m.timestamp for m in pending]
        self._mode = "d" if any(b < a for a, b in zip(raw, raw[1:], strict=False)) else "z"
        how = "from the deltas (-td)" if self._mode == "d" else "since the first frame (-tz)"
        self.time_note = f"candump format without absolute time: times are relative, {how}"
        for msg in pending:
            yield self._timed(msg)

    def _timed(self, msg: can.Message) -> can.Message:
        if self._mode == "d":
            self._clock += msg.timestamp
            msg.timestamp = self._clock
        return msg

    def _frames(self) -> Iterator[can.Message]:
        previous_error = False
        for number, line in enumerate(self.lines, 1):
            self.number = number
            text = line.rstrip("\r\n")
            if not text.strip():
                continue
            if text.startswith("\t") and previous_error:  # candump -e: the error explained
                continue
            if text.startswith("DROPCOUNT:"):
                self.problem(self.number, text, "candump reports frames dropped by the kernel")
                continue
            msg = self._parse(text)
            previous_error = msg is not None and msg.is_error_frame
            if msg is not None:
                yield msg

    def _parse(self, text: str) -> can.Message | None:
        match = _CONSOLE.match(text)
        if match is None:
            self.problem(self.number, text, "not a candump line")
            return None
        try:
            return self._message(match)
        except ValueError as exc:
            self.problem(self.number, text, f"not a candump line ({exc})")
            return None

    def _message(self, match: re.Match) -> can.Message:
        can_id = int(match["id"], 16)
        extended = len(match["id"]) == 8
        is_fd = match["len"] is not None and len(match["len"]) == 2
        length = int(match["len"]) if match["len"] is not None else min(int(match["dlc"], 16), 8)
        rest = ASCII_TAIL.sub("", match["rest"])
        kwargs = dict(timestamp=self._stamp(match["ts"]), channel=match["dev"],
                      is_rx=match["dir"] != "TX", is_extended_id=extended)
        if extended and can_id & _CAN_ERR_FLAG:
            data = bytes.fromhex(rest.replace("ERRORFRAME", ""))
            return can.Message(arbitration_id=can_id & 0x1FFFFFFF, is_error_frame=True,
                               data=data, dlc=len(data), **kwargs)
        if rest == "remote request":
            return can.Message(arbitration_id=can_id, is_remote_frame=True, dlc=length, **kwargs)
        if not _HEX_BYTES.match(rest):
            raise ValueError(f"payload {rest[:40]!r}")
        data = bytes.fromhex(rest)
        if len(data) != length:
            raise ValueError(f"[{length}] but {len(data)} bytes")
        return can.Message(arbitration_id=can_id, data=data, dlc=length, is_fd=is_fd,
                           bitrate_switch=match["f1"] == "B",
                           error_state_indicator=match["f2"] == "E", **kwargs)

    def _stamp(self, stamp: str | None) -> float:
        """The line's time in seconds (absolute, or the raw relative value for now)."""
        mode = self._mode_of(stamp)
        if mode == "none":
            return 0.0
        if mode == "A":
            day, _, frac = stamp.partition(".")
            return time.mktime(time.strptime(day, _DATE)) + float(f"0.{frac or 0}")
        return float(stamp)

    def _mode_of(self, stamp: str | None) -> str:
        if self._mode is None:
            if stamp is None:
                self._mode = "none"
                self.time_note = ("candump's default format holds no timestamps: every frame "
                                  "is at time 0 (replay sends them back to back)")
            elif "-" in stamp and ":" in stamp:
                self._mode = "A"
            else:  # -ta prints ten digits of seconds; -td/-tz three
                self._mode = "a" if len(stamp.partition(".")[0]) >= 10 else "z"
        elif (stamp is None) != (self._mode == "none"):
            raise ValueError("the timestamp format changes within the file")
        return self._mode
