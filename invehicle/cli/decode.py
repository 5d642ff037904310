"""``invehicle decode LOG``: the vehicle-state stream of a CAN log, as JSON lines or CSV."""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import sys

from ..errors import ConfigError
from ..outputs import atomic_open, check_output
from ._common import add_force_option, add_vehicle_option, summary_line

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
    add_force_option(parser, "an existing --output or --stats file")
    parser.add_argument("--channel", action="append", metavar="NAME",
                        help="vehicle-bus channel(s) in the log (default: the profile's; "
                             "'all' accepts every channel)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..bus.logio import LogReader
    from ..vehicle.profile import load_profile
    from ..vehicle.stream import StateStream, decode_log

    LogReader(args.log)  # a missing or unknown log fails before anything is written
    inputs = [args.log, _profile_file(args.vehicle)]
    outputs = [check_output(path, option=option, inputs=inputs, force=args.force)
               for path, option in ((args.output, "--output"), (args.stats, "--stats")) if path]
    if len(outputs) == 2 and outputs[0].resolve() == outputs[1].resolve():
        raise ConfigError(f"--output and --stats are the same file ({args.output})")
    profile = load_profile(args.vehicle)
    channels = "profile" if not args.channel else None if "all" in args.channel else args.channel
    stream = StateStream(profile, channels)
    frames = 0
    with contextlib.ExitStack() as files:
        out = files.enter_context(atomic_open(args.output, newline="", encoding="utf-8",
                                              force=args.force)) if args.output else sys.stdout
        write = _writer(args.format, out)
        for _msg, _verdict, updates in decode_log(args.log, stream):
            frames += 1
            for u in updates:
                write(u)
        if not frames:  # inside the block: a log with no frame writes no output file
            _no_frames(args.log, stream)
    for problem in stream.problems[:20]:
        print(f"warning: {problem}", file=sys.stderr)
    if len(stream.problems) > 20:
        print(f"warning: ... {stream.log_problems - 20} more bad lines", file=sys.stderr)
    summary = stream.stats()
    if args.stats:
        with atomic_open(args.stats, encoding="utf-8", force=args.force) as fh:
            json.dump(summary, fh, indent=2)
            fh.write("\n")
    else:
        print(summary_line(summary), file=sys.stderr)
    return 0


def _profile_file(vehicle: str) -> str | None:
    """The profile's file when --vehicle names one (an output must not replace it)."""
    return vehicle if vehicle.endswith(".toml") else None


def _no_frames(log: str, stream) -> None:
    from ..bus.logio import no_frames_error

    raise no_frames_error(log, stream.log_problems, stream.problems)


def _writer(fmt: str, out):
    if fmt == "jsonl":
        def write(u):
            out.write(json.dumps({"t": u.t, "field": u.field, "value": u.value,
                                  "message": u.message, "channel": u.channel}) + "\n")
        return write
    writer = csv.writer(out)
    writer.writerow(["t", "field", "value", "message", "channel"])
    return lambda u: writer.writerow([repr(u.t), u.field, repr(u.value), u.message, u.channel])
