"""``invehicle decode LOG``: the vehicle-state stream of a CAN log, as JSON lines or CSV;
with ``--dbc FILE``, every message and signal of any DBC instead."""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import sys

from ..errors import ConfigError, LogFormatError
from ..outputs import atomic_open, check_output
from ._common import add_force_option, summary_line
from ._logs import add_source_options, open_stream, report, require_accepted

NAME = "decode"
# rejections whose frames are still shown with --dbc (decoded, with the verdict)
_SHOWN_REJECTED = frozenset({"bad_crc", "bad_counter", "stale", "bad_time"})


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        NAME, help="decode a CAN log into vehicle-state updates (angle rad, speed m/s, torque)",
        description="Validate every frame (DBC, checksum/CRC, rolling counter, time) and print "
                    "one record per accepted field update of the vehicle profile; with --dbc, "
                    "one record per frame of any DBC with every signal at full precision and "
                    "its verdict. Notes, lost frames and a summary (accepted and rejected "
                    "frames by reason) go to stderr, the summary to --stats as JSON if given. "
                    "A log from which no frame is accepted is an error.")
    parser.add_argument("log", help="candump .log/.txt (any candump format), .asc, .blf, .trc, "
                                    ".csv, .mf4 (python-can), or .gz of a text one")
    add_source_options(parser)
    parser.add_argument("--format", choices=("jsonl", "csv"), default="jsonl")
    parser.add_argument("-o", "--output", help="write records here instead of stdout")
    parser.add_argument("--stats", metavar="FILE", help="write the summary here as JSON")
    add_force_option(parser, "an existing --output or --stats file")
    parser.add_argument("--channel", action="append", metavar="NAME",
                        help="vehicle-bus channel(s) in the log (default: the profile's; a log "
                             "of one other channel is read on it; 'all' accepts every channel)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..bus.logio import LogReader

    LogReader(args.log)  # a missing or unknown log fails before anything is written
    inputs = [args.log, *(p for p in (args.vehicle, args.dbc) if p and _is_file(p))]
    outputs = [check_output(path, option=option, inputs=inputs, force=args.force)
               for path, option in ((args.output, "--output"), (args.stats, "--stats")) if path]
    if len(outputs) == 2 and outputs[0].resolve() == outputs[1].resolve():
        raise ConfigError(f"--output and --stats are the same file ({args.output})")
    stream, notes = open_stream(args)
    with contextlib.ExitStack() as files:
        out = files.enter_context(atomic_open(args.output, newline="", encoding="utf-8",
                                              force=args.force)) if args.output else sys.stdout
        if args.dbc:
            _decode_frames(args, stream, out)
        else:
            _decode_state(args, stream, out)
        if not stream.frames:  # inside the block: a log with no frame writes no output file
            _no_frames(args.log, stream)
        report(stream, notes)
        require_accepted(args.log, stream)
        if not args.dbc and not any(stream.updates.values()):
            raise LogFormatError(f"{args.log}: no vehicle-state update: none of the accepted "
                                 f"frames carries the profile's fields (messages "
                                 f"{', '.join(sorted({r.message for r in stream.profile.fields.values()}))})")
    summary = stream.stats()
    if args.stats:
        with atomic_open(args.stats, encoding="utf-8", force=args.force) as fh:
            json.dump(summary, fh, indent=2)
            fh.write("\n")
    else:
        print(summary_line(summary), file=sys.stderr)
    return 0


def _is_file(path: str) -> bool:
    """Whether ``path`` names a file (an output must not replace a profile or DBC)."""
    return path.endswith((".toml", ".dbc"))


def _no_frames(log: str, stream) -> None:
    from ..bus.logio import no_frames_error

    raise no_frames_error(log, stream.log_problems, stream.problems)


def _decode_state(args, stream, out) -> None:
    from ..vehicle.stream import decode_log

    write = _state_writer(args.format, out)
    for _msg, _verdict, updates in decode_log(args.log, stream):
        for u in updates:
            write(u)


def _state_writer(fmt: str, out):
    if fmt == "jsonl":
        def write(u):
            out.write(json.dumps({"t": u.t, "field": u.field, "value": u.value,
                                  "message": u.message, "channel": u.channel}) + "\n")
        return write
    writer = csv.writer(out)
    writer.writerow(["t", "field", "value", "message", "channel"])
    return lambda u: writer.writerow([repr(u.t), u.field, repr(u.value), u.message, u.channel])


def _decode_frames(args, stream, out) -> None:
    """One record per decodable frame: every signal (cantools' values), and the verdict."""
    codec = stream.validator.codec
    write = _frame_writer(args.format, out, codec)
    for msg, verdict in stream.read(args.log):
        reason = getattr(verdict, "reason", None)
        if reason is None:
            write(verdict.t, verdict.channel, verdict.frame_id, verdict.message,
                  verdict.signals, "ok")
        elif reason.value in _SHOWN_REJECTED and verdict.message is not None:
            try:
                signals = codec.spec(verdict.message).message.decode(
                    bytes(msg.data), decode_choices=False)
            except Exception:  # cantools raises several types: the frame is counted, not shown
                continue
            write(verdict.t, verdict.channel, verdict.frame_id, verdict.message, signals,
                  reason.value)


def _frame_writer(fmt: str, out, codec):
    if fmt == "jsonl":
        # The same record json.dumps would write for the whole dict, built from parts: only the
        # signals need the encoder per frame; the names repeat and are encoded once each. This
        # was a fifth of decode's time on an 82,558-frame log.
        names: dict[str, str] = {}

        def name(text: str) -> str:
            got = names.get(text)
            if got is None:
                got = names[text] = json.dumps(text)
            return got

        def write(t, channel, frame_id, message, signals, verdict):
            # a finite float's JSON is its repr (what json.dumps writes), at a tenth of the cost
            stamp = float.__repr__(t) if type(t) is float and math.isfinite(t) else json.dumps(t)
            out.write(f'{{"t": {stamp}, "channel": {name(channel)}, '
                      f'"id": "0x{frame_id:X}", "message": {name(message)}, '
                      f'"signals": {json.dumps(signals)}, "verdict": {name(verdict)}}}\n')
        return write
    writer = csv.writer(out)
    writer.writerow(["t", "channel", "id", "message", "signal", "value", "unit", "verdict"])
    units: dict[str, dict[str, str]] = {}

    def write_rows(t, channel, frame_id, message, signals, verdict):
        unit = units.get(message)
        if unit is None:
            unit = units[message] = {s.name: s.unit or ""
                                     for s in codec.spec(message).message.signals}
        for name, value in signals.items():
            writer.writerow([repr(t), channel, f"0x{frame_id:X}", message, name, repr(value),
                             unit[name], verdict])
    return write_rows
