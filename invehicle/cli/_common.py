"""Argument helpers shared by subcommands (kept tiny: each command owns its own options)."""

from __future__ import annotations

import argparse

from ..bus.spec import DEFAULT_BUS

__all__ = ["add_bus_option", "add_vehicle_option", "positive_float"]


def add_bus_option(parser: argparse.ArgumentParser, required: bool = False) -> None:
    parser.add_argument(
        "--bus", default=None if required else DEFAULT_BUS, required=required, metavar="SPEC",
        help=f"python-can bus, INTERFACE:CHANNEL[,key=value] (default {DEFAULT_BUS}; "
             "e.g. udp_multicast:239.74.163.2, virtual:x; 'config' = python-can's own config)")


def add_vehicle_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicle", default="dbw", metavar="NAME",
                        help="vehicle profile: calib/vehicles/NAME.toml or a .toml path "
                             "(default dbw)")


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value
