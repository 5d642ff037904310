"""python-can's text-log readers (candump -L, ASC, TRC, CSV), line by line, losing nothing.

python-can's readers iterate a text file themselves, raise out of their generator at the first
line they cannot parse, and some pass over lines they do not understand without a word. Fed
through :class:`Lines`, which counts and remembers what each reader consumed, every line is
accounted for (hand-written: no library offers tolerant, line-numbered reading):

* a line that made the reader raise is a problem with its number, and a fresh reader resumes
  on the next line, with the lines before the file's first frame (its header: TRC's version
  and columns, an ASC date, the CSV column names) replayed to it first;
* a line consumed without giving a frame is fine if the format allows it there (a comment, a
  header line, an ASC or TRC event) and a problem otherwise, ASC's silently skipped garbage
  included.
"""

from __future__ import annotations

import itertools
import re
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Protocol

import can
from can.io.canutils import CanutilsLogReader

__all__ = ["Lines", "read_text_log", "TEXT_FORMATS", "TextFormat"]

_PARSE_ERRORS = (ValueError, IndexError, TypeError, OverflowError, KeyError, AttributeError)


class _Owner(Protocol):
    def problem(self, line: int | None, problem: str, text: str = "") -> None: ...


class Lines:
    """A text file's lines, counted; remembers the lines handed out since :meth:`take`."""

    def __init__(self, file: Iterable[str]) -> None:
        self._file = iter(file)
        self._peeked: deque[str] = deque()
        self._replay: deque[str] = deque()
        self.number = 0  # of the last line handed out
        self.last = ""
        self._taken: list[tuple[int, str]] = []

    def __iter__(self) -> Lines:
        return self

    def __next__(self) -> str:
        if self._replay:  # header lines replayed to a fresh reader: not counted again
            return self._replay.popleft()
        line = self._peeked.popleft() if self._peeked else next(self._file)
        self.number += 1
        self.last = line
        self._taken.append((self.number, line))
        return line

    def peek(self, n: int) -> list[str]:
        """The next ``n`` lines, without consuming them."""
        while len(self._peeked) < n:
            try:
                self._peeked.append(next(self._file))
            except (StopIteration, OSError, EOFError, UnicodeDecodeError):
                break  # reading on meets the error again, and reports it
        return list(self._peeked)[:n]

    def raw(self) -> Iterator[str]:
        """The remaining lines, peeked ones first, uncounted (for a reader that numbers lines
        itself: no bookkeeping per line)."""
        peeked, self._peeked = list(self._peeked), deque()
        return itertools.chain(peeked, self._file)

    def replay(self, lines: Iterable[str]) -> None:
        self._replay.extend(lines)

    def take(self) -> list[tuple[int, str]]:
        """The (number, text) of every line handed out since the last call."""
        taken, self._taken = self._taken, []
        return taken

    def readable(self) -> bool:  # python-can checks file-likeness on some readers
        return True

    def close(self) -> None:
        """python-can's readers close their file when done; the owner of the file does."""


@dataclass(frozen=True)
class TextFormat:
    """How to read one text format: python-can's reader, and the lines it may skip."""

    name: str
    make: Callable[[Lines], Iterable[can.Message]]
    allowed: Callable[[str], bool]  # a line consumed without a frame is fine
    has_header: bool


_ASC_ALLOWED = re.compile(
    r"^\s*(?:$|//|date\s|base\s|(?:no\s+)?internal events logged|begin\s+triggerblock|"
    r"end\s+triggerblock|\d+(?:\.\d+)?\s+(?!\d+\s+[0-9A-Fa-f]+x?\s+(?:Rx|Tx)\b)\S)",
    re.IGNORECASE)
_TRC_ALLOWED = re.compile(r"^\s*(?:$|;|\S+\)?\s+\S+\s+(?:\S+\s+)?(?:ER|EC|ST|EV|Warng|Error)\b)")


def _blank(line: str) -> bool:
    return not line.strip()


TEXT_FORMATS: dict[str, TextFormat] = {
    ".log": TextFormat("candump", CanutilsLogReader, _blank, False),
    # absolute times: every format then shares candump's time base (ASC counts from its date)
    ".asc": TextFormat("ASC", lambda lines: can.ASCReader(lines, relative_timestamp=False),
                       lambda line: bool(_ASC_ALLOWED.match(line)), True),
    ".trc": TextFormat("TRC", can.TRCReader, lambda line: bool(_TRC_ALLOWED.match(line)), True),
    ".csv": TextFormat("CSV", can.CSVReader,
                       lambda line: _blank(line) or line.startswith("timestamp,"), True),
}


def read_text_log(owner: _Owner, lines: Lines,
                  suffix: str) -> Iterator[tuple[can.Message, str]]:
    """Every frame python-can reads from ``lines``, with the text of its line; every other
    line is judged (see the module docstring) and problems go to ``owner.problem``."""
    fmt = TEXT_FORMATS[suffix]
    header: list[str] | None = None
    while True:
        try:
            for msg in fmt.make(lines):
                taken = lines.take()
                if not taken:  # a reader that yields without reading (defensive)
                    yield msg, ""
                    continue
                *skipped, (_, text) = taken
                if header is None:
                    header = [t for _, t in skipped]
                _judge(owner, fmt, skipped)
                yield msg, text.strip()
            _judge(owner, fmt, lines.take())
            return
        except _PARSE_ERRORS as exc:
            taken = lines.take()
            if not taken:  # failed without reading a line (an empty file, a bare header)
                return
            *skipped, (number, text) = taken
            if header is None:
                header = [t for _, t in skipped]
            else:
                _judge(owner, fmt, skipped)
            why = "" if fmt.name == "candump" else f" ({_reason(exc)})"
            owner.problem(number, f"malformed {fmt.name} line{why}", text)
            if fmt.has_header:
                lines.replay(header)
        except (OSError, EOFError, UnicodeDecodeError) as exc:
            owner.problem(lines.number, f"file unreadable from here on ({exc})")
            return


def _judge(owner: _Owner, fmt: TextFormat, taken: list[tuple[int, str]]) -> None:
    for number, text in taken:
        if not fmt.allowed(text):
            owner.problem(number, f"not a {fmt.name} frame line", text)


def _reason(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}"[:120] if text else type(exc).__name__
