"""The ``invehicle`` command: one module per subcommand in this package.

Each module defines ``add_subparser(subparsers)`` and sets ``func`` on its parser. Modules are
discovered, not listed, and must import nothing heavy at module level (torch, cv2) so that
``invehicle dump`` starts fast even inside the emulated vcan VM; handlers import what they need.

One error path: whatever a user can cause (a bad option, a bad file, a path that cannot be
written, a library refusing its input) ends as ONE line, ``invehicle CMD: error: ...``, with
exit status 2. A fault in invehicle's own code is a bug, not a user error: it keeps its
traceback (exit 1), so that it gets reported and fixed rather than explained away.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence
from pathlib import Path

from .. import __version__
from ..errors import InvehicleError

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (its own prints the usage block first)."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


@functools.lru_cache(maxsize=1)
def build_parser() -> argparse.ArgumentParser:
    """The parser of every subcommand (built once: parsing does not change it)."""
    parser = _Parser(
        prog="invehicle",
        description="Deep Steering in a CAN-bus driven in-vehicle pipeline.",
    )
    parser.add_argument("--version", action="version", version=f"invehicle {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logs")
    parser.add_argument("-v", "--verbose", action="store_true", help="info-level logging")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        module.add_subparser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.DEBUG if args.debug else logging.INFO if args.verbose else logging.WARNING
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        sys.stderr.close()  # output piped into head(1) and closed: not an error
        return 0
    except Exception as exc:
        if args.debug:
            raise
        problem = user_problem(exc)
        if problem is None:
            raise  # a bug in invehicle: the traceback is the report
        print(f"invehicle {_command(args)}: error: {problem}", file=sys.stderr)
        return 2


def _command(args: argparse.Namespace) -> str:
    sub = getattr(args, "sim_command", None)
    return f"{args.command} {sub}" if sub else args.command


def user_problem(exc: BaseException) -> str | None:
    """The one line for an error a user can cause, or None for a bug in invehicle itself.

    User errors: every InvehicleError (raised on purpose, with its message); ImportError (a
    missing dependency or a broken install); OSError (a path that is a folder, lies below a
    file, is not permitted, a full disk); OverflowError and ValueError (numbers and text the
    parsers could not take); and anything raised inside a third-party library (python-can,
    cantools, zmq, cv2, torch, ...), which refused what it was handed.
    """
    if isinstance(exc, InvehicleError):
        return _one_line(str(exc)) or type(exc).__name__
    if isinstance(exc, ImportError):
        return _import_problem(exc)
    if isinstance(exc, OSError):
        return _os_problem(exc)
    if isinstance(exc, OverflowError):
        return f"a number is out of range ({_text(exc)})"
    if isinstance(exc, ValueError):
        return f"bad value: {_text(exc)}"
    library = _raised_in_library(exc)
    if library is not None:
        return f"{library} failed: {type(exc).__name__}: {_text(exc)}"
    return None


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _text(exc: BaseException) -> str:
    return _one_line(str(exc))[:300] or type(exc).__name__


def _os_problem(exc: OSError) -> str:
    why = exc.strerror or _text(exc)
    names = [str(n) for n in (exc.filename, exc.filename2) if n is not None]
    return f"{' -> '.join(names)}: {why}" if names else why


_PACKAGE_DIR = Path(__file__).resolve().parent.parent


def _raised_in_library(exc: BaseException) -> str | None:
    """The third-party library that raised ``exc``, if one did: by the exception's class (a
    library's own error type, such as cv2.error, raised from compiled code called by us), or
    by the innermost frame of its traceback (a builtin type raised inside library code)."""
    owner = _third_party(getattr(type(exc), "__module__", "") or "")
    if owner is not None:
        return owner
    tb, last = exc.__traceback__, None
    while tb is not None:
        last = tb.tb_frame.f_code.co_filename
        tb = tb.tb_next
    if last is None:
        return None
    path = Path(last).resolve()
    if path.is_relative_to(_PACKAGE_DIR):
        return None  # raised in invehicle's own code
    parts = path.parts
    for marker in ("site-packages", "dist-packages"):
        if marker in parts and parts.index(marker) + 1 < len(parts):
            top = parts[parts.index(marker) + 1].removesuffix(".py")
            return _DISTRIBUTIONS.get(top, top)
    return None


def _third_party(module: str) -> str | None:
    """The pip name of ``module``'s top-level package if it is installed third-party code."""
    top = module.partition(".")[0]
    if not top or top in ("builtins", "invehicle", "__main__"):
        return None
    loaded = sys.modules.get(top)
    where = str(getattr(loaded, "__file__", "") or "")
    if "site-packages" in where or "dist-packages" in where:
        return _DISTRIBUTIONS.get(top, top)
    return None


# import name -> the distribution that provides it, where the two differ
_DISTRIBUTIONS = {"can": "python-can", "cv2": "opencv-python-headless", "zmq": "pyzmq",
                  "tomli_w": "tomli-w"}


def _import_problem(exc: ImportError) -> str:
    """One line for an ImportError: a missing third-party package gets its pip name; a failure
    inside invehicle itself is a broken install or a bug, and installing 'invehicle.x' from PyPI
    would be exactly the wrong advice."""
    name = exc.name or ""
    top = name.partition(".")[0]
    if top == "invehicle" or not isinstance(exc, ModuleNotFoundError):
        return (f"could not import {name or 'a module'} ({exc}); the installation is broken "
                f"or this is a bug: reinstall with 'make venv' or rerun with --debug")
    return (f"missing dependency {top}; install it with: "
            f"pip install {_DISTRIBUTIONS.get(top, top)}")
