"""The ``invehicle`` command: one module per subcommand in this package.

Each module defines ``add_subparser(subparsers)`` and sets ``func`` on its parser. Modules are
discovered, not listed, and must import nothing heavy at module level (torch, cv2) so that
``invehicle dump`` starts fast even inside the emulated vcan VM; handlers import what they need.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence

from .. import __version__
from ..errors import InvehicleError

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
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
    except InvehicleError as exc:
        if args.debug:
            raise
        print(f"invehicle {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:
        if args.debug:
            raise
        print(f"invehicle {args.command}: error: {_import_problem(exc)}", file=sys.stderr)
        return 2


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
