"""Argument helpers shared by subcommands (kept tiny: each command owns its own options)."""

from __future__ import annotations

import argparse

from ..bus.spec import DEFAULT_BUS

__all__ = ["add_bus_option", "add_realtime_option", "add_vehicle_option", "positive_float",
           "summary_line"]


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


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def summary_line(summary: dict) -> str:
    """One line from StateStream.stats(): accepted, updates, rejected by reason, anomalies."""
    rejected = ", ".join(f"{k} {v}" for k, v in summary["rejected"].items()) or "none"
    updates = ", ".join(f"{k} {v}" for k, v in summary.get("updates", {}).items()) or "none"
    anomalies = ", ".join(f"{k} {v}" for k, v in summary["anomalies"].items()) or "none"
    return (f"accepted {summary['accepted']} frames; updates: {updates}; rejected: {rejected}; "
            f"anomalies: {anomalies}")
