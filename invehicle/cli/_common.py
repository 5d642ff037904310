"""Argument helpers shared by subcommands (kept tiny: each command owns its own options).

The numeric option types live here so that every command refuses the same things the same way:
``float()`` accepts ``nan``, ``inf`` and ``1e308``, and each of them got through somewhere (a
NaN learning rate trains an all-NaN model, ``--duration inf`` overflows or waits for ever). So
every number is finite, and every duration is at most :data:`MAX_DURATION_S`.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from ..bus.spec import DEFAULT_BUS

__all__ = ["MAX_DURATION_S", "MAX_THREADS", "add_bus_option", "add_force_option",
           "add_realtime_option", "add_vehicle_option", "duration", "finite_float", "fraction",
           "nonneg_float", "nonneg_int", "number", "positive_float", "positive_int", "seed",
           "summary_line", "threads"]

# The longest --duration any command accepts: a day. Longer runs are a service's job (and a
# duration past ~1e9 s overflows the timeouts of threading and select).
MAX_DURATION_S = 24 * 3600.0
MAX_THREADS = 256  # torch threads: more than any machine this runs on has cores
MAX_SEED = 2**32 - 1  # numpy and torch both take it; torch refuses seeds from 2**64


def number(*, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
           hi_open: bool = False, integer: bool = False, unit: str = ""
           ) -> Callable[[str], float | int]:
    """An argparse ``type``: a finite number (an integer if ``integer``) within the bounds.

    ``lo_open``/``hi_open`` exclude the bound itself; ``unit`` is shown in messages.
    """
    what = "an integer" if integer else "a number"
    suffix = f" {unit}" if unit else ""

    def bound_problem(value: float) -> str | None:
        if lo is not None and (value < lo or (lo_open and value == lo)):
            if lo == 0:
                return "must be positive" if lo_open else "must not be negative"
            least = f"{'above' if lo_open else 'at least'} {lo:g}{suffix}"
            return f"must be positive ({least})" if lo > 0 and value <= 0 else f"must be {least}"
        if hi is not None and (value > hi or (hi_open and value == hi)):
            return f"must be {'below' if hi_open else 'at most'} {hi:g}{suffix}"
        return None

    def parse(text: str) -> float | int:
        try:
            value: float | int = int(text, 10) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not integer and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        problem = bound_problem(value)
        if problem:
            raise argparse.ArgumentTypeError(f"{problem}, got {text!r}")
        return value

    parse.__name__ = "integer" if integer else "number"
    return parse


finite_float = number()
positive_float = number(lo=0.0, lo_open=True)
nonneg_float = number(lo=0.0)
fraction = number(lo=0.0, hi=1.0, hi_open=True)
duration = number(lo=0.0, lo_open=True, hi=MAX_DURATION_S, unit="s")
positive_int = number(lo=1, integer=True)
nonneg_int = number(lo=0, integer=True)
threads = number(lo=1, hi=MAX_THREADS, integer=True)
seed = number(lo=0, hi=MAX_SEED, integer=True)


def add_force_option(parser: argparse.ArgumentParser, what: str) -> None:
    """``--force``: the one way to replace an existing output (see invehicle/outputs.py)."""
    parser.add_argument("--force", action="store_true",
                        help=f"replace {what} if it exists (never an input file)")


def add_bus_option(parser: argparse.ArgumentParser, required: bool = False) -> None:
    parser.add_argument(
        "--bus", default=None if required else DEFAULT_BUS, required=required, metavar="SPEC",
        help=f"python-can bus, INTERFACE:CHANNEL[,key=value] (default {DEFAULT_BUS}; "
             "e.g. udp_multicast:239.74.163.2, virtual:x; 'config' = python-can's own config)")


def add_vehicle_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicle", default="dbw", metavar="NAME",
                        help="vehicle profile: calib/vehicles/NAME.toml or a .toml path "
                             "(default dbw)")


def add_realtime_option(parser: argparse.ArgumentParser, priority: int, why: str) -> None:
    """``--realtime`` for the closed-loop processes (invehicle/realtime.py says why they need
    it and why the runtime's priority is above the plant's); ``why``: for this command."""
    parser.add_argument("--realtime", action="store_true",
                        help=f"run the process at SCHED_RR priority {priority} (else nice -10): "
                             f"{why}; see invehicle/realtime.py")


def summary_line(summary: dict) -> str:
    """One line from StateStream.stats(): accepted, updates, rejected by reason, anomalies."""
    rejected = ", ".join(f"{k} {v}" for k, v in summary["rejected"].items()) or "none"
    anomalies = ", ".join(f"{k} {v}" for k, v in summary["anomalies"].items()) or "none"
    updates = ""
    if "updates" in summary:  # a vehicle profile's fields (not with a bare DBC)
        updates = "; updates: " + (", ".join(f"{k} {v}" for k, v in summary["updates"].items())
                                   or "none")
    return (f"accepted {summary['accepted']} frames{updates}; rejected: {rejected}; "
            f"anomalies: {anomalies}")
