"""Read and write CAN logs through python-can's readers and writers.

python-can picks the format by suffix (.log candump, .asc, .blf, .trc, .csv, .mf4, and .gz of
the text ones). What it does not do is survive a bad line: its candump reader raises out of
its generator and the rest of the file is lost. :class:`LogReader` keeps going: it feeds
python-can's reader through a line-counting file, and when a line cannot be parsed it records
the line number and resumes python-can's reader on the rest of the file (hand-written: no
library offers tolerant, line-numbered reading). Lines python-can parses "successfully" into
nonsense (odd hex digits, a 12-bit standard ID, 9 data bytes) are caught by a shape check.

Reading never raises on bad content (a stream of problems is the reader's output), but a file
with no readable frame at all is no CAN log: binary garbage named ``.log`` or ``.asc`` gives
nothing but problems. Commands call :meth:`LogReader.require_frames` after reading, so that such
a file is an error rather than "accepted 0 frames".
"""

from __future__ import annotations

import gzip
import io
import logging
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
from can.io.canutils import CanutilsLogReader
from can.io.player import MESSAGE_READERS

from ..errors import LogFormatError

__all__ = ["LogProblem", "LogReader", "log_writer", "log_suffix", "check_writable",
           "no_frames_error", "WRITE_SUFFIXES", "READ_SUFFIXES"]

READ_SUFFIXES = tuple(sorted(MESSAGE_READERS))
WRITE_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".csv")

# candump -L: "(sec.frac) chan ID#DATA [R|T]", ID 3 or 8 hex digits; DATA hex pairs,
# "R[dlc]" for remote frames, "#F" + hex pairs for CAN FD.
_CANDUMP = re.compile(
    r"^\(\d+(?:\.\d+)?\)\s+(\S+)\s+([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})#"
    r"((?:[0-9A-Fa-f]{2}){0,8}|[Rr][0-8]?|#[0-9A-Fa-f](?:[0-9A-Fa-f]{2}){0,64})(?:\s+[RTrt])?$"
)
_CAN_ERR_FLAG = 0x20000000
_FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))


@dataclass(frozen=True)
class LogProblem:
    """A line (or the file) that could not be read: reported with its location."""

    path: str
    line: int | None
    problem: str
    text: str = ""

    def __str__(self) -> str:
        where = f"{self.path}:{self.line}" if self.line is not None else self.path
        snippet = f": {self.text[:80]!r}" if self.text else ""
        return f"{where}: {self.problem}{snippet}"


class _CountingLines(io.TextIOBase):
    """A text file that remembers the number and text of the last line handed out."""

    def __init__(self, file) -> None:
        self._file = file
        self.lineno = 0
        self.last = ""

    def __iter__(self):
        return self

    def __next__(self) -> str:
        line = next(self._file)
        self.lineno += 1
        self.last = line
        return line

    def readable(self) -> bool:
        return True

    def close(self) -> None:
        self._file.close()


@dataclass
class LogReader:
    """Iterate the messages of any python-can log; bad lines become :attr:`problems`."""

    path: Path
    problems: list[LogProblem] = field(default_factory=list)
    problem_count: int = 0
    max_kept_problems: int = 1000
    frames: int = 0  # messages handed out so far (over every iteration)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        if not self.path.is_file():
            raise LogFormatError(f"{self.path}: log file not found")
        self.suffix = log_suffix(self.path)
        if self.suffix not in MESSAGE_READERS:
            raise LogFormatError(f"{self.path}: unknown log format {self.suffix or '(none)'!r} "
                                 f"(known: {', '.join(READ_SUFFIXES)}, and .gz of them)")

    def __iter__(self) -> Iterator[can.Message]:
        for msg in self._candump() if self.suffix == ".log" else self._generic():
            self.frames += 1
            yield msg

    def require_frames(self) -> None:
        """Raise LogFormatError if reading gave no frame at all (garbage, or an empty file)."""
        if not self.frames:
            raise no_frames_error(self.path, self.problem_count, self.problems)

    def _problem(self, line: int | None, problem: str, text: str = "") -> None:
        self.problem_count += 1
        if len(self.problems) < self.max_kept_problems:
            self.problems.append(LogProblem(str(self.path), line, problem, text.strip()))

    def _open_text(self):
        if self.path.suffix.lower() == ".gz":
            return gzip.open(self.path, "rt", encoding="ascii", errors="replace")
        return self.path.open("r", encoding="ascii", errors="replace", newline=None)

    def _candump(self) -> Iterator[can.Message]:
        try:
            lines = _CountingLines(self._open_text())
        except OSError as exc:
            raise LogFormatError(f"{self.path}: cannot read: {exc}") from exc
        try:
            while True:
                reader = CanutilsLogReader(lines)
                try:
                    for msg in reader:
                        text = lines.last.strip()
                        match = _CANDUMP.match(text)
                        if match and _plausible(msg):
                            yield _error_frame(msg, match)
                        else:
                            self._problem(lines.lineno, "malformed candump line", text)
                    return
                except (ValueError, IndexError, TypeError, OverflowError) as exc:
                    self._problem(lines.lineno, f"malformed candump line ({exc})", lines.last)
                except (OSError, EOFError, UnicodeDecodeError) as exc:
                    self._problem(lines.lineno, f"file unreadable from here on ({exc})")
                    return
        finally:
            lines.close()

    def _generic(self) -> Iterator[can.Message]:
        count = 0
        try:
            # ASC files count time from their header's date; ask for absolute timestamps so
            # every format gives the same time base as candump logs.
            reader = can.LogReader(self.path, relative_timestamp=False)
        except Exception as exc:  # python-can raises assorted types for unreadable files
            raise LogFormatError(f"{self.path}: cannot read: {exc}") from exc
        # Some python-can readers (TRC, ASC) skip a line they cannot parse with only a log
        # warning; catch those warnings from the reader's own module and count them.
        skipped = _Skipped(self)
        reader_log = logging.getLogger(type(reader).__module__)
        reader_log.addHandler(skipped)
        try:
            for msg in reader:
                count += 1
                if _plausible(msg):
                    yield _named_channel(msg)
                else:
                    self._problem(None, f"implausible message #{count}: {msg}")
        except Exception as exc:  # a corrupt binary/text log: keep what was read, report the rest
            self._problem(None, f"unreadable after message #{count} ({type(exc).__name__}: {exc})")
        finally:
            reader_log.removeHandler(skipped)
            reader.stop()
        self._check_size(reader, count)

    def _check_size(self, reader, count: int) -> None:
        """BLF headers state the file size; python-can ignores a mismatch (truncated file)."""
        declared = getattr(reader, "file_size", None)
        if declared is None or self.path.suffix.lower() == ".gz":
            return
        actual = self.path.stat().st_size
        if declared != actual:
            self._problem(None, f"truncated or corrupt: header says {declared} bytes, file has "
                                f"{actual} ({count} messages read)")


class _Skipped(logging.Handler):
    """Turns a python-can reader's "skipped this line" warnings into LogProblems."""

    def __init__(self, owner: LogReader) -> None:
        super().__init__(logging.WARNING)
        self.owner = owner

    def emit(self, record: logging.LogRecord) -> None:
        self.owner._problem(None, f"skipped by python-can: {record.getMessage()[:120]}")


def _named_channel(msg: can.Message) -> can.Message:
    """ASC and BLF number channels (python-can makes them 0-based ints); name them ``can<n>``.

    python-can writes a channel named ``can0`` as number 1 and reads it back as 0, so this
    restores the name a candump log or a live bus would have given, and profiles that name
    their vehicle-bus channel work on every format.
    """
    if isinstance(msg.channel, int):
        msg.channel = f"can{msg.channel}"
    return msg


def _error_frame(msg: can.Message, match: re.Match) -> can.Message:
    """Mark every frame with the error flag (0x20000000) an error frame, keeping its channel.

    python-can does so only for the bus-error class, and drops the channel and the data (the
    error class bytes) even then.
    """
    channel, can_id, data = match.group(1, 2, 3)
    if len(can_id) != 8 or not int(can_id, 16) & _CAN_ERR_FLAG:
        return msg
    payload = bytes.fromhex(data) if data[:1] not in ("#", "R", "r") else b""
    return can.Message(timestamp=msg.timestamp, is_error_frame=True, channel=channel,
                       data=payload, is_rx=msg.is_rx)


def _plausible(msg: can.Message) -> bool:
    if msg.is_error_frame:
        return True
    if msg.arbitration_id > (0x1FFFFFFF if msg.is_extended_id else 0x7FF):
        return False
    n = len(msg.data) if msg.data is not None else 0
    if msg.is_fd:
        return n in _FD_LENGTHS
    return n <= 8 and (msg.is_remote_frame or n == msg.dlc)


def no_frames_error(path: str | Path, problem_count: int,
                    problems: list[LogProblem]) -> LogFormatError:
    """The error for a log that gave no frame: what was wrong with it, on one line."""
    if not problem_count:
        return LogFormatError(f"{path}: holds no CAN frames")
    first = problems[0] if problems else None
    where = "" if first is None else \
        f"; first: {f'line {first.line}: ' if first.line is not None else ''}{first.problem[:100]!r}"
    return LogFormatError(f"{path}: no readable CAN frame ({problem_count} unreadable line(s) "
                          f"or record(s){where})")


def log_suffix(path: str | Path) -> str:
    """The format suffix of ``path`` (``.log`` for ``x.log.gz``), lower case."""
    suffixes = [s.lower() for s in Path(path).suffixes]
    if suffixes[-1:] == [".gz"] and len(suffixes) >= 2:
        return suffixes[-2]
    return suffixes[-1] if suffixes else ""


def check_writable(path: str | Path) -> Path:
    """Raise LogFormatError unless python-can can write ``path``'s format into its folder."""
    path = Path(path)
    suffix = log_suffix(path)
    if suffix not in WRITE_SUFFIXES:
        raise LogFormatError(f"{path}: cannot write {suffix or 'files without a suffix'!r} "
                             f"(choose one of {', '.join(WRITE_SUFFIXES)})")
    if not path.parent.is_dir():
        raise LogFormatError(f"{path}: folder {path.parent} does not exist")
    return path


def log_writer(path: str | Path) -> can.Listener:
    """python-can's writer for ``path``'s suffix (.log candump -L, .asc, .blf, ...)."""
    path = check_writable(path)
    try:
        return can.Logger(str(path))
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot write: {exc}") from exc
