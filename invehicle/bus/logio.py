"""Read and write CAN logs through python-can's readers and writers, losing nothing silently.

python-can picks the format by suffix (.log candump, .asc, .blf, .trc, .csv, .mf4, and .gz of
the text ones). What it does not do is survive a bad line or say what it skipped: its candump,
ASC, TRC and CSV readers raise out of their generators on a line they cannot parse (the rest
of the file is lost), and its ASC reader passes over unknown lines without a word.
:class:`LogReader` feeds python-can's text readers through a line-counting file
(:mod:`.textlog`): a line that made the reader fail is recorded with its number and the reader
resumes on the rest of the file (its header replayed); a line that gave no frame and is not
one the format allows (a comment, a header, an event) is recorded too. Lines python-can
parses "successfully" into nonsense (odd hex digits, a 12-bit standard ID, 9 data bytes) are
caught by a shape check. candump's console formats (no ``-L``) are read by
:mod:`.candump`.

Channels: candump logs name them (``vcan0``); ASC, BLF and TRC number them (python-can makes
ASC and BLF channels 0-based and TRC's 1-based); CSV has none. Every format is read with the
names a candump log of the same bus would have: channel 1 of ASC/BLF/TRC is ``can0``, and a
CSV log's frames are on ``can0``. So a profile's channel works on every format, and a log
recorded by ``invehicle record`` reads back with the channel it was written with.

Reading never raises on bad content (a stream of problems is the reader's output), but a file
with no readable frame at all is no CAN log: binary garbage named ``.log`` or ``.asc`` gives
nothing but problems. Commands call :meth:`LogReader.require_frames` after reading, so that such
a file is an error rather than "accepted 0 frames".
"""

from __future__ import annotations

import gzip
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
from can.io.player import MESSAGE_READERS

from ..errors import LogFormatError
from .candump import CHANNEL_OF_LINE, ConsoleReader, read_log_format, sniff
from .textlog import TEXT_FORMATS, Lines, read_text_log

__all__ = ["LogProblem", "LogReader", "log_writer", "log_suffix", "check_writable",
           "no_frames_error", "WRITE_SUFFIXES", "READ_SUFFIXES", "GZIP_WRITABLE"]

_CANDUMP_SUFFIXES = (".log", ".txt")
READ_SUFFIXES = tuple(sorted({*MESSAGE_READERS, *_CANDUMP_SUFFIXES}))
WRITE_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".csv")
GZIP_WRITABLE = (".log", ".asc", ".trc", ".csv")  # python-can cannot gzip a binary BLF
_CAN_ERR_FLAG = 0x20000000
_FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))
_SNIFF_LINES = 50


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


@dataclass
class LogReader:
    """Iterate the messages of any log; bad lines become :attr:`problems`.

    After (or during) iteration: :attr:`format` says what the file was read as, and
    :attr:`notes` holds one-line remarks a user should see (relative times, for one).
    """

    path: Path
    problems: list[LogProblem] = field(default_factory=list)
    problem_count: int = 0
    max_kept_problems: int = 1000
    frames: int = 0  # messages handed out so far (over every iteration)
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        if not self.path.is_file():
            raise LogFormatError(f"{self.path}: log file not found")
        self.suffix = log_suffix(self.path)
        if self.suffix not in READ_SUFFIXES:
            raise LogFormatError(f"{self.path}: unknown log format {self.suffix or '(none)'!r} "
                                 f"(known: {', '.join(READ_SUFFIXES)}, and .gz of them)")
        self.format = self.suffix.lstrip(".")

    def __iter__(self) -> Iterator[can.Message]:
        if self.suffix in _CANDUMP_SUFFIXES:
            source = self._candump()
        elif self.suffix in TEXT_FORMATS:
            source = self._text(self.suffix)
        else:
            source = self._generic()
        for msg in source:
            if msg.channel is None or isinstance(msg.channel, int):
                msg.channel = _channel_name(self.suffix, msg.channel)
            self.frames += 1
            yield msg

    def require_frames(self) -> None:
        """Raise LogFormatError if reading gave no frame at all (garbage, or an empty file)."""
        if not self.frames:
            raise no_frames_error(self.path, self.problem_count, self.problems)

    def channels(self) -> set[str]:
        """Every channel name in the file (a pass over it; candump text is only scanned)."""
        if self.suffix in _CANDUMP_SUFFIXES:
            chunks = []
            with self._open_text() as fh:
                try:
                    for chunk in iter(lambda: fh.read(1 << 20), ""):
                        chunks.append(chunk)
                except (OSError, EOFError):  # a damaged .gz: the channels read so far
                    pass
            names = set(CHANNEL_OF_LINE.findall("".join(chunks)))
            return {f"can{n}" if n.isdigit() else n for n in names if not n.startswith(";")} \
                - {"DROPCOUNT:"}
        scan = LogReader(self.path, max_kept_problems=0)
        return {str(m.channel) for m in scan}

    # -- reading --------------------------------------------------------------------------

    def problem(self, line: int | None, problem: str, text: str = "") -> None:
        """Record one unreadable line (kept up to :attr:`max_kept_problems`, all counted)."""
        self.problem_count += 1
        if len(self.problems) < self.max_kept_problems:
            self.problems.append(LogProblem(str(self.path), line, problem, text.strip()))

    def note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)

    def _open_text(self):
        try:
            if self.path.suffix.lower() == ".gz":
                return gzip.open(self.path, "rt", encoding="utf-8", errors="replace")
            return self.path.open("r", encoding="utf-8", errors="replace", newline=None)
        except OSError as exc:
            raise LogFormatError(f"{self.path}: cannot read: {exc}") from exc

    def _candump(self) -> Iterator[can.Message]:
        with self._open_text() as fh:
            lines = Lines(fh)
            head = lines.peek(_SNIFF_LINES)
            if sniff(head) == "log":
                self.format = "candump -L"
                yield from self._candump_log(lines)
                return
            self.format = "candump"
            reader = ConsoleReader(lines.raw(), lambda number, text, why: self.problem(
                number, why, text))
            try:
                for msg in reader:
                    if _plausible(msg):
                        yield msg
                    else:
                        self.problem(reader.number, "implausible frame", str(msg))
                    if reader.time_note:
                        self.note(reader.time_note)
            except (OSError, EOFError, UnicodeDecodeError) as exc:
                self.problem(reader.number, f"file unreadable from here on ({exc})")
            if reader.time_note:
                self.note(reader.time_note)

    def _candump_log(self, lines: Lines) -> Iterator[can.Message]:
        first = True

        def malformed(number: int, text: str) -> None:
            self.problem(number, "malformed candump line", text)
        try:
            for msg in read_log_format(lines.raw(), malformed):
                if first:
                    first = False
                    if msg.timestamp < 1e9:  # candump -ta prints ten digits of seconds
                        self.note("its timestamps are not Unix time (candump -tz, or a clock "
                                  "since boot): they are used as they are")
                yield msg
        except (OSError, EOFError, UnicodeDecodeError) as exc:
            self.problem(None, f"file unreadable from here on ({exc})")

    def _text(self, suffix: str) -> Iterator[can.Message]:
        with self._open_text() as fh:
            lines = Lines(fh)
            for msg, text in read_text_log(self, lines, suffix):
                if _plausible(msg):
                    yield msg
                else:
                    self.problem(lines.number, "implausible frame", text)

    def _generic(self) -> Iterator[can.Message]:
        count = 0
        try:
            reader = can.LogReader(self.path)
        except Exception as exc:  # python-can raises assorted types for unreadable files
            raise LogFormatError(f"{self.path}: cannot read: {exc}") from exc
        try:
            for msg in reader:
                count += 1
                if _plausible(msg):
                    yield msg
                else:
                    self.problem(None, f"implausible message #{count}: {msg}")
        except Exception as exc:  # a corrupt binary log: keep what was read, report the rest
            self.problem(None, f"unreadable after message #{count} ({type(exc).__name__}: {exc})")
        finally:
            reader.stop()
        self._check_size(reader, count)

    def _check_size(self, reader, count: int) -> None:
        """BLF headers state the file size; python-can ignores a mismatch (truncated file)."""
        declared = getattr(reader, "file_size", None)
        if declared is None or self.path.suffix.lower() == ".gz":
            return
        actual = self.path.stat().st_size
        if declared != actual:
            self.problem(None, f"truncated or corrupt: header says {declared} bytes, file has "
                               f"{actual} ({count} messages read)")


def _channel_name(suffix: str, channel: int | None) -> str:
    """The candump-style name of a numbered channel (see the module docstring)."""
    if channel is None:
        return "can0"
    return f"can{channel - 1 if suffix == '.trc' else channel}"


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
    if path.suffix.lower() == ".gz" and suffix not in GZIP_WRITABLE:
        raise LogFormatError(f"{path}: python-can cannot gzip {suffix} files (a binary format); "
                             f"write {path.with_suffix('')} (BLF compresses itself) or a .gz of "
                             f"{', '.join(GZIP_WRITABLE)}")
    if not path.parent.is_dir():
        raise LogFormatError(f"{path}: folder {path.parent} does not exist")
    return path


def log_writer(path: str | Path, *, one_bus: bool = False) -> can.Listener:
    """The writer for ``path``'s suffix (.log candump -L, .asc, .blf, ...): python-can's, with
    candump -L error and remote frames kept whole (see :mod:`.writers`). ``one_bus``: a
    recording of one bus, written as channel 1 where the format numbers channels."""
    from .writers import open_writer

    path = check_writable(path)
    try:
        return open_writer(path, one_bus=one_bus)
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot write: {exc}") from exc
