"""``invehicle decode LOG``: the vehicle-state stream of a CAN log, as JSON lines or CSV."""

from __future__ import annotations

import argparse
import csv
import json
import sys

from ..errors import ConfigError
from ._common import add_vehicle_option, summary_line

NAME = "decode"


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        NAME, help="decode a CAN log into vehicle-state updates (angle rad, speed m/s, torque)",
        description="Validate every frame (DBC, checksum/CRC, rolling counter, freshness) and "
                    "print one record per accepted field update. A summary of accepted and "
                    "rejected frames (by reason) goes to stderr, or to --stats as JSON.")
    parser.add_argument("log", help="candump .log (or .log.gz), .asc, .blf, ... (python-can)")
    add_vehicle_option(parser)
    parser.add_argument("--format", choices=("jsonl", "csv"), default="jsonl")
    parser.add_argument("-o", "--output", help="write records here instead of stdout")
    parser.add_argument("--stats", metavar="FILE", help="write the summary here as JSON")
    parser.add_argument("--channel", action="append", metavar="NAME",
                        help="vehicle-bus channel(s) in the log (default: the profile's; "
                             "'all' accepts every channel)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..vehicle.profile import load_profile
    from ..vehicle.stream import StateStream, decode_log

    profile = load_profile(args.vehicle)
    channels = "profile" if not args.channel else None if "all" in args.channel else args.channel
    stream = StateStream(profile, channels)
    out = _open_output(args.output, "--output") if args.output else sys.stdout
    try:
        write = _writer(args.format, out)
        for _msg, _verdict, updates in decode_log(args.log, stream):
            for u in updates:
                write(u)
    finally:
        if out is not sys.stdout:
            out.close()
    for problem in stream.problems[:20]:
        print(f"warning: {problem}", file=sys.stderr)
    if len(stream.problems) > 20:
        print(f"warning: ... {stream.log_problems - 20} more bad lines", file=sys.stderr)
    summary = stream.stats()
    if args.stats:
        with _open_output(args.stats, "--stats") as fh:
            json.dump(summary, fh, indent=2)
            fh.write("\n")
    else:
        print(summary_line(summary), file=sys.stderr)
    return 0


def _open_output(path: str, option: str):
    try:
        return open(path, "w", newline="", encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{option} {path}: cannot write: {exc.strerror or exc}") from exc


def _writer(fmt: str, out):
    if fmt == "jsonl":
        def write(u):
            out.write(json.dumps({"t": u.t, "field": u.field, "value": u.value,
                                  "message": u.message, "channel": u.channel}) + "\n")
        return write
    writer = csv.writer(out)
    writer.writerow(["t", "field", "value", "message", "channel"])
    return lambda u: writer.writerow([repr(u.t), u.field, repr(u.value), u.message, u.channel])
