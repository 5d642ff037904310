"""Load DBC files through cantools, turning its errors into one line that names file and line.

cantools' parser skips a malformed ``SG_`` line without a word (the signal is simply missing
later), so every ``SG_`` line is also checked against the DBC signal grammar here; and where
cantools names a signal or message without a line, the line is looked up in the file.
"""

from __future__ import annotations

import re
from pathlib import Path

import cantools
from cantools.database import Database

from ..errors import DbcError

__all__ = ["load_dbc"]

_LINE = re.compile(r"line (\d+)")
_NUM = r"[-+0-9.eE]+"
_SIGNAL_LINE = re.compile(
    rf'^\s*SG_\s+\w+(?:\s+(?:M|m\d+M?))?\s*:\s*\d+\|\d+@[01][+-]\s*'
    rf'\(\s*{_NUM}\s*,\s*{_NUM}\s*\)\s*\[\s*{_NUM}\s*\|\s*{_NUM}\s*\]\s*"[^"]*"\s*\w+(?:\s*,\s*\w+)*\s*$')
_NAMED = re.compile(r"\b(signal|message)s?\s+['\"]?(\w+)")


def load_dbc(path: str | Path, *, strict: bool = True) -> Database:
    """Load ``path``; ``strict`` rejects overlapping signals (our own DBCs are written strict)."""
    path = Path(path)
    if not path.is_file():
        raise DbcError(f"{path}: DBC file not found")
    try:
        lines = path.read_text(encoding="cp1252", errors="replace").splitlines()
    except OSError as exc:
        raise DbcError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    _check_signal_lines(path, lines)
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=strict)
    except (cantools.database.Error, ValueError, KeyError, IndexError, TypeError,
            UnicodeDecodeError) as exc:
        raise DbcError(_describe(path, lines, exc)) from exc
    if not isinstance(db, Database) or not db.messages:
        raise DbcError(f"{path}: holds no CAN messages")
    return db


def _check_signal_lines(path: Path, lines: list[str]) -> None:
    for number, line in enumerate(lines, 1):
        if line.lstrip().startswith("SG_ ") and not _SIGNAL_LINE.match(line):
            raise DbcError(f"{path}:{number}: invalid DBC: malformed signal line "
                           f"{line.strip()[:80]!r}")


def _describe(path: Path, lines: list[str], exc: Exception) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    text = text.removeprefix('DBC: "').removesuffix('"')
    match = _LINE.search(text)
    line = int(match.group(1)) if match else _line_of(lines, text)
    where = f"{path}:{line}" if line else str(path)
    return f"{where}: invalid DBC: {text}"


def _line_of(lines: list[str], text: str) -> int | None:
    """The line defining the signal or message an error names (first one named wins)."""
    named = _NAMED.search(text)
    if named is None:
        return None
    kind, name = named.groups()
    pattern = re.compile(rf"^\s*SG_\s+{name}\b" if kind == "signal"
                         else rf"^\s*BO_\s+\d+\s+{name}\s*:")
    for number, line in enumerate(lines, 1):
        if pattern.match(line):
            return number
    return None
