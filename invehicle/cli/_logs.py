"""What ``decode`` and ``dump`` share: the source of frames (profile or bare DBC) and the
lines they owe the user on stderr (notes, bad lines, lost frames), and the refusal of a
log from which nothing was accepted."""

from __future__ import annotations

import argparse
import sys

from ..errors import ConfigError, LogFormatError

__all__ = ["add_source_options", "open_stream", "report", "require_accepted", "channels_of"]


def add_source_options(parser: argparse.ArgumentParser) -> None:
    """``--vehicle NAME`` (default dbw) or ``--dbc FILE`` [``--e2e SCHEME``]."""
    parser.add_argument("--vehicle", metavar="NAME",
                        help="vehicle profile: calib/vehicles/NAME.toml or a .toml path "
                             "(default dbw)")
    parser.add_argument("--dbc", metavar="FILE",
                        help="decode every message and signal of this DBC instead, no profile "
                             "needed (E2E checks by the opendbc file-name convention)")
    parser.add_argument("--e2e", metavar="SCHEME",
                        help="with --dbc: the checksum scheme of its CHECKSUM signals "
                             "(honda, toyota, vw_mqb, vw_pq, subaru, ...), or none")


def channels_of(args: argparse.Namespace):
    """The ``channels`` argument of a stream from ``--channel``: "profile", None or a list."""
    if not args.channel:
        return "profile"
    return None if "all" in args.channel else list(args.channel)


def open_stream(args: argparse.Namespace, live: bool = False):
    """A StateStream for ``--vehicle`` or a FrameStream for ``--dbc``, and the notes so far.

    ``live``: a bus, where everything received is the vehicle bus.
    """
    if args.dbc and args.vehicle:
        raise ConfigError("give --vehicle or --dbc, not both")
    if args.e2e and not args.dbc:
        raise ConfigError("--e2e applies to --dbc; a profile names its own checksums")
    channels = None if live else channels_of(args)
    if args.dbc:
        from ..bus.framestream import FrameStream
        from ..bus.inspect import inspect_dbc

        inspection = inspect_dbc(args.dbc, args.e2e)
        wanted = None if channels in ("profile", None) else channels
        return FrameStream(inspection.codec, wanted, explicit=wanted is not None), \
            inspection.notes
    from ..vehicle.profile import load_profile
    from ..vehicle.stream import StateStream

    return StateStream(load_profile(args.vehicle or "dbw"), channels), []


def report(stream, notes: list[str] = (), command: str = "") -> None:
    """Notes, the first bad lines and the lost-frames line, on stderr."""
    for note in [*notes, *stream.notes]:
        print(f"note: {note}", file=sys.stderr)
    for problem in stream.problems[:20]:
        print(f"warning: {problem}", file=sys.stderr)
    if stream.log_problems > 20:
        print(f"warning: ... {stream.log_problems - 20} more bad lines", file=sys.stderr)
    line = stream.loss_line()
    if line:
        print(f"{command + ': ' if command else ''}{line}", file=sys.stderr)


def require_accepted(log: str, stream) -> None:
    """A log from which no frame was accepted is an error naming why (not "accepted 0")."""
    if stream.validator.health.accepted:
        return
    rejected = stream.stats()["rejected"]
    why = ", ".join(f"{r} {n:,}" for r, n in rejected.items()) or "no frames"
    total = stream.frames + stream.log_problems
    hint = ""
    if set(rejected) <= {"unknown_id", "malformed_line"} and rejected.get("unknown_id"):
        hint = ": none of its frames is a message of the DBC (the right --vehicle or --dbc?)"
    raise LogFormatError(f"{log}: no frame accepted of {total:,} ({why}){hint}")
