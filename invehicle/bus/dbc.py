"""Load DBC files through cantools, turning its errors into one line that names file and line."""

from __future__ import annotations

import re
from pathlib import Path

import cantools
from cantools.database import Database

from ..errors import DbcError

__all__ = ["load_dbc"]

_LINE = re.compile(r"line (\d+)")


def load_dbc(path: str | Path, *, strict: bool = True) -> Database:
    """Load ``path``; ``strict`` rejects overlapping signals (our own DBCs are written strict)."""
    path = Path(path)
    if not path.is_file():
        raise DbcError(f"{path}: DBC file not found")
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=strict)
    except (cantools.database.Error, ValueError, KeyError, UnicodeDecodeError) as exc:
        raise DbcError(_describe(path, exc)) from exc
    if not isinstance(db, Database) or not db.messages:
        raise DbcError(f"{path}: holds no CAN messages")
    return db


def _describe(path: Path, exc: Exception) -> str:
    text = " ".join(str(exc).split())
    text = text.removeprefix('DBC: "').removesuffix('"')
    match = _LINE.search(text)
    where = f"{path}:{match.group(1)}" if match else str(path)
    return f"{where}: invalid DBC: {text}"
