"""Output files that never destroy anything the user had.

A command pointed at its own input (``decode X -o X``), at an earlier result (``export`` beside
an existing ONNX file), or killed halfway, must leave the user with no less than before. So
every command output goes through this module:

* :func:`check_output` (before any work): an output that is also an input (same resolved path,
  or the same file through a link) is refused; so is one that is a folder, lies below a file,
  or already exists, unless the user passed ``--force``. Checked up front, so an hour of
  training is never followed by a refusal.
* :func:`atomic_path` / :func:`atomic_open` (the write): the output is written to a temporary
  file in the same folder (same file system, same suffixes, so writers that choose a format by
  suffix still work) and moved into place only when it is complete. Without ``force`` the move
  is a hard link, which fails rather than replace a file that appeared in the meantime.
* :func:`check_output_folder`: a folder a command fills (a run folder, a drive) must not exist
  yet, or be empty.

Every refusal is one line of :class:`~invehicle.errors.ConfigError` naming the file.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO

from .errors import ConfigError

__all__ = ["check_output", "check_output_folder", "atomic_path", "atomic_open", "same_file"]

PathLike = str | os.PathLike


def same_file(a: PathLike, b: PathLike) -> bool:
    """True if ``a`` and ``b`` name the same file (same resolved path, or the same inode)."""
    pa, pb = Path(a), Path(b)
    try:
        if pa.exists() and pb.exists():
            return os.path.samefile(pa, pb)
    except OSError:
        pass
    return pa.resolve() == pb.resolve()


def _check_parents(path: Path, label: str) -> None:
    """Refuse a path below something that is not a folder (mkdir would fail half way)."""
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(f"{label}: {parent} is a file, not a folder")
            return


def check_output(path: PathLike, *, option: str, inputs: Iterable[PathLike | None] = (),
                 force: bool = False, force_option: str | None = "--force") -> Path:
    """Check that ``path`` may be written as a new file; returns it as a Path.

    ``option`` names the flag in messages (``"-o"``, ``"--plot"``); ``inputs`` are the files
    the command reads; ``force`` allows replacing an existing file (never an input, never a
    folder); ``force_option`` is the flag that sets it (None: the command has none).
    """
    out = Path(path)
    label = f"{option} {out}"
    _check_parents(out, label)
    if out.is_dir():
        raise ConfigError(f"{label}: is a folder; give a file name")
    for source in inputs:
        if source is not None and same_file(out, source):
            raise ConfigError(f"{label}: is also an input ({source}); refusing to overwrite it")
    if (out.exists() or out.is_symlink()) and not force:
        how = f"pass {force_option} to replace it" if force_option else "choose another name"
        raise ConfigError(f"{label}: exists; {how}")
    return out


def check_output_folder(path: PathLike, *, option: str) -> Path:
    """Check that ``path`` may become a new folder: absent, or an empty folder."""
    out = Path(path)
    label = f"{option} {out}"
    _check_parents(out, label)
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise ConfigError(f"{label}: exists and is not a folder")
        if any(out.iterdir()):
            raise ConfigError(f"{label}: exists and is not empty; choose a new folder")
    return out


def _temporary(path: Path) -> Path:
    # a dot file beside the target, keeping every suffix (".log.gz", ".png") for writers that
    # pick their format by name; the token keeps two processes apart
    return path.with_name(f".tmp-{os.getpid()}-{secrets.token_hex(4)}-{path.name}")


def _commit(tmp: Path, path: Path, force: bool) -> None:
    if force:
        os.replace(tmp, path)
        return
    try:
        os.link(tmp, path)  # atomic and never replaces: fails if path appeared meanwhile
    except FileExistsError:
        tmp.unlink(missing_ok=True)
        raise ConfigError(f"{path}: appeared while this command was writing it; left as it "
                          "is (rerun with --force to replace it)") from None
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK):
            raise
        if path.exists():  # a file system without hard links: check, then rename
            tmp.unlink(missing_ok=True)
            raise ConfigError(f"{path}: appeared while this command was writing it; left as "
                              "it is (rerun with --force to replace it)") from None
        os.replace(tmp, path)
        return
    tmp.unlink()


@contextlib.contextmanager
def atomic_path(path: PathLike, *, force: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it becomes ``path``.

    On any exception the temporary file is removed and ``path`` is untouched. ``force``
    replaces an existing ``path``; without it an existing one is an error (see
    :func:`check_output`, which callers run first so that the refusal comes before the work).
    """
    final = Path(path)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temporary(final)
    try:
        yield tmp
        if not tmp.exists():
            raise ConfigError(f"{final}: nothing was written")
        _commit(tmp, final, force)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_open(path: PathLike, mode: str = "w", *, force: bool = False,
                **kwargs) -> Iterator[IO]:
    """``open()`` on a temporary file that becomes ``path`` when the block ends cleanly."""
    if "a" in mode or "+" in mode or "r" in mode:
        raise ValueError(f"atomic_open writes new files only, not mode {mode!r}")
    with atomic_path(path, force=force) as tmp, open(tmp, mode, **kwargs) as fh:
        yield fh
