"""Load DBC files through cantools, turning its errors into one line that names file and line.

Three things cantools does not do for a user's own DBC:

* **Text encoding.** cantools reads every DBC as cp1252; many (opendbc's among them) are UTF-8,
  so ``°`` arrives as ``Â°``. The encoding is detected: UTF-8 when the bytes are valid UTF-8,
  else cp1252 (what Vector's tools write), else Latin-1, which decodes any byte.
* **Silent skips.** cantools' parser drops a malformed ``SG_`` line without a word (the signal
  is simply missing later), so every ``SG_`` line is checked against the DBC signal grammar
  here, multiplexing (``M``, ``m3``, ``m3M``, a bare ``m``) included, as cantools accepts it.
* **Lines that carry no decoding.** A comment (``CM_``) cantools cannot parse, or a ``VAL_``
  table for a signal that does not exist, makes cantools refuse the whole file. In lenient
  mode those lines are left out and reported (:attr:`LoadedDbc.skipped`); in strict mode the
  refusal names the line and says which setting relaxes it.
* **29-bit IDs without their flag.** A DBC marks an extended frame ID by adding 0x80000000;
  opendbc writes them as plain numbers above 0x7FF, which cantools refuses. In lenient mode
  such an ID is read as the 29-bit ID it is (reported once per file).

Where cantools names a signal or message without a line, the line is looked up in the file.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import cantools
from cantools.database import Database

from ..errors import DbcError

__all__ = ["load_dbc", "load_dbc_report", "LoadedDbc", "detect_encoding"]

_LINE = re.compile(r"line (\d+)")
_NUM = r"[-+0-9.eE]+"
_SIGNAL_LINE = re.compile(
    rf'^\s*SG_\s+\w+(?:\s+(?:M|m\d*M?))?\s*:\s*\d+\|\d+@[01][+-]\s*'
    rf'\(\s*{_NUM}\s*,\s*{_NUM}\s*\)\s*\[\s*{_NUM}\s*\|\s*{_NUM}\s*\]\s*"[^"]*"\s*\w+(?:\s*,\s*\w+)*\s*$')
_NAMED = re.compile(r"\b(signal|message)s?\s+['\"]?(\w+)")
_UNUSED_VAL = re.compile(r"VAL_ (\d+) (\w+)")
_UNFLAGGED = "is more than 11 bits"
# statements that name a message by its ID, with the ID's position
_ID_REFERENCE = re.compile(
    r'^(\s*(?:BO_|CM_ BO_|CM_ SG_|VAL_|BO_TX_BU_|SIG_VALTYPE_|SG_MUL_VAL_|'
    r'BA_ "[^"]*" BO_|BA_ "[^"]*" SG_)\s+)(\d+)\b')
_MAX_SKIPS = 1000


@dataclass
class LoadedDbc:
    """A loaded database, its text encoding, and the lines left out in lenient mode."""

    db: Database
    encoding: str
    skipped: list[str] = field(default_factory=list)  # "FILE:LINE: why", one per line


class _Refused(DbcError):
    """A refusal that lenient loading would have got past (the caller names the setting)."""


def load_dbc(path: str | Path, *, strict: bool = True) -> Database:
    """Load ``path``; ``strict`` rejects overlapping signals and unparseable comment lines
    (our own DBCs are written strict); non-strict loading leaves those out."""
    return load_dbc_report(path, strict=strict).db


def load_dbc_report(path: str | Path, *, strict: bool = True,
                    relax_hint: str = "") -> LoadedDbc:
    """Like :func:`load_dbc`, with the encoding and the skipped lines.

    ``relax_hint``: appended to a refusal that non-strict loading would not make (a profile
    passes ``"set dbc_strict = false in the profile"``).
    """
    path = Path(path)
    if not path.is_file():
        raise DbcError(f"{path}: DBC file not found")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise DbcError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    encoding = detect_encoding(raw)
    lines = raw.decode(encoding).splitlines()
    _check_signal_lines(path, lines)
    try:
        db, skipped = _load(path, lines, strict)
    except _Refused as exc:
        hint = f" ({relax_hint} to load it anyway)" if relax_hint else ""
        raise DbcError(f"{exc}{hint}") from exc
    if not isinstance(db, Database) or not db.messages:
        raise DbcError(f"{path}: holds no CAN messages")
    return LoadedDbc(db, encoding, skipped)


def detect_encoding(raw: bytes) -> str:
    """``utf-8-sig``/``utf-8`` when ``raw`` is valid UTF-8, else ``cp1252``, else ``latin-1``."""
    for encoding in ("utf-8-sig" if raw.startswith(b"\xef\xbb\xbf") else "utf-8", "cp1252"):
        try:
            raw.decode(encoding)
            return encoding
        except UnicodeDecodeError:
            continue
    return "latin-1"


def _load(path: Path, lines: list[str], strict: bool) -> tuple[Database, list[str]]:
    """cantools on ``lines``; lines it refuses that carry no decoding are left out (lenient)."""
    lines = list(lines)
    skipped: list[str] = []
    flagged = False
    while True:
        try:
            db = cantools.database.load_string("\n".join(lines), database_format="dbc",
                                               strict=strict)
            return db, skipped
        except (cantools.database.Error, ValueError, KeyError, IndexError, TypeError,
                UnicodeDecodeError) as exc:
            text = _describe(path, lines, exc)
            if _UNFLAGGED in text and not strict and not flagged:
                flagged = True
                skipped.append(f"{path}: {_flag_extended_ids(lines)} message ID(s) above 0x7FF "
                               f"lack the DBC's extended-ID flag: read as 29-bit IDs")
                continue
            numbers = _skippable(lines, exc)
            if not numbers:
                overlap = strict and ("overlapping" in text or "does not fit" in text)
                raise (_Refused if overlap else DbcError)(text) from exc
            if strict:
                raise _Refused(text) from exc
            if len(skipped) >= _MAX_SKIPS:
                raise DbcError(f"{path}: more than {_MAX_SKIPS} lines cantools cannot parse") \
                    from exc
            for number in numbers:
                skipped.append(f"{path}:{number}: left out, cantools cannot use it: "
                               f"{lines[number - 1].strip()[:80]!r}")
                lines[number - 1] = ""


def _flag_extended_ids(lines: list[str]) -> int:
    """Add the extended flag (0x80000000) to every message ID from 0x800 to 0x1FFFFFFF,
    wherever a statement names it; returns how many messages that concerned."""
    ids = set()
    for number, line in enumerate(lines):
        match = _ID_REFERENCE.match(line)
        if match and 0x7FF < int(match.group(2)) <= 0x1FFFFFFF:
            value = int(match.group(2))
            if line.lstrip().startswith("BO_ "):
                ids.add(value)
            lines[number] = f"{match.group(1)}{value | 0x80000000}{line[match.end(2):]}"
    return len(ids)


def _skippable(lines: list[str], exc: Exception) -> list[int]:
    """Line numbers (1-based) of the comment or value-table lines that made cantools fail."""
    text = str(exc)
    if "unused VAL_ entries" in text:
        wanted = set(_UNUSED_VAL.findall(text))
        return [n for n, line in enumerate(lines, 1)
                if line.lstrip().startswith("VAL_ ")
                and tuple(line.split()[1:3]) in wanted]
    match = _LINE.search(text)
    if match:
        number = int(match.group(1))
        if 0 < number <= len(lines) and lines[number - 1].lstrip().startswith("CM_ "):
            return [number]
    return []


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
    if "unused VAL_ entries" in text:
        numbers = _skippable(lines, ValueError(text))
        return numbers[0] if numbers else None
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
