"""``invehicle dump``: candump-style lines with decoded signals and the E2E verdict.

Every frame goes through the validator (so counters see the whole stream) and the filters only
choose what is printed. Values are printed at full precision (Python's shortest round-trip
form, as cantools gives them), with the signal's unit and, where the DBC names the value, that
name. ``--dbc FILE`` dumps any DBC without a vehicle profile. Nothing here imports torch or
cv2: this command must start fast inside the emulated vcan VM.
"""

from __future__ import annotations

import argparse
import difflib
import sys
import time

from ..errors import ConfigError
from ._common import add_bus_option, duration, positive_int, summary_line
from ._logs import add_source_options, open_stream, report

NAME = "dump"
DEFAULT_DURATION_S = 5.0  # a bus without --follow/--count: read this long


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        NAME, help="print frames candump-style with decoded signals and the E2E verdict",
        description="One line per frame: the candump -L text, the message name, its signals "
                    "(name=value unit) and the verdict (ok, bad_crc, bad_counter, unknown_id, "
                    "...). Reads a live bus (--bus, the default) or a log (--log). On a bus it "
                    f"stops after --count frames or --duration seconds (default "
                    f"{DEFAULT_DURATION_S:g} s); --follow reads until Ctrl-C. A summary "
                    "follows on stderr.")
    source = parser.add_mutually_exclusive_group()
    add_bus_option(source)
    source.add_argument("--log", metavar="FILE", help="read a log instead of a bus (any candump "
                                                      "format, .asc, .blf, .trc, .csv, ...)")
    add_source_options(parser)
    parser.add_argument("--id", action="append", type=_hex_id, default=[], metavar="HEX",
                        help="show only this frame ID, e.g. 2E4 or 0x2e4 (repeatable)")
    parser.add_argument("--message", action="append", default=[], metavar="NAME",
                        help="show only this DBC message (repeatable)")
    parser.add_argument("--channel", action="append", metavar="NAME",
                        help="with --log: vehicle-bus channel(s) (default: the profile's; a "
                             "log of one other channel is read on it; 'all' accepts every "
                             "channel)")
    parser.add_argument("--follow", action="store_true", help="keep reading the bus until Ctrl-C")
    parser.add_argument("--count", type=positive_int, metavar="N",
                        help="stop after N frames shown")
    parser.add_argument("--duration", type=duration, metavar="S",
                        help=f"stop after S seconds (bus only; default {DEFAULT_DURATION_S:g}; "
                             "at most a day: --follow reads for ever)")
    parser.set_defaults(func=run)


def _hex_id(text: str) -> int:
    try:
        value = int(text, 16)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a hex frame ID: {text!r}") from None
    if not 0 <= value <= 0x1FFFFFFF:
        raise argparse.ArgumentTypeError(f"frame ID out of range: {text!r}")
    return value


def run(args: argparse.Namespace) -> int:
    if args.log and (args.follow or args.duration):
        raise ConfigError("--follow and --duration read a live bus; a --log is read to its end")
    if args.log:
        from ..bus.logio import LogReader

        LogReader(args.log)  # a missing file fails here, before any summary
    stream, notes = open_stream(args, live=not args.log)  # a live bus: all of it
    printer = _Printer(stream, _filter(stream.validator.codec, args.id, args.message))
    if args.log:
        _summarised(printer, stream, notes, lambda: _dump_log(args, stream, printer))
    else:
        from ..bus.spec import open_bus

        bus = open_bus(args.bus)
        try:
            _summarised(printer, stream, notes, lambda: _dump_bus(args, bus, printer))
        finally:
            bus.shutdown()
    return 0


def _summarised(printer, stream, notes, body) -> None:
    """Run ``body``, then notes, losses and the summary line (also after Ctrl-C; an error is
    its own line)."""
    try:
        body()
    except KeyboardInterrupt:
        pass
    sys.stdout.flush()
    report(stream, notes)
    print(f"{printer.seen} frames, {printer.shown} shown; {summary_line(stream.stats())}",
          file=sys.stderr)


def _filter(codec, ids: list[int], names: list[str]) -> set[int] | None:
    """The frame IDs to show (from --id and --message), or None to show every frame."""
    if not ids and not names:
        return None
    wanted = set(ids)
    for name in names:
        spec = codec.by_name.get(name)
        if spec is None:
            close = difflib.get_close_matches(name, list(codec.by_name), n=3)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise ConfigError(f"--message {name!r} is not in the profile's DBC{hint}")
        wanted.add(spec.message.frame_id)
    return wanted


def _dump_log(args, stream, printer) -> None:
    frames = stream.read(args.log)
    for msg, verdict in frames:
        printer.show(msg, verdict)
        if args.count and printer.shown >= args.count:
            break
    frames.close()  # after --count: the counts so far are final
    if not stream.frames:  # no frame at all: one error line, no summary of nothing
        from ..bus.logio import no_frames_error

        raise no_frames_error(args.log, stream.log_problems, stream.problems)


def _dump_bus(args, bus, printer) -> None:
    label = bus.channel_info or args.bus
    duration = None if args.follow else args.duration or (None if args.count else
                                                          DEFAULT_DURATION_S)
    end = None if duration is None else time.monotonic() + duration
    try:
        while end is None or time.monotonic() < end:
            msg = bus.recv(0.2 if end is None else max(0.0, min(0.2, end - time.monotonic())))
            if msg is None:
                continue
            printer.frame(msg, label)
            if args.count and printer.shown >= args.count:
                break
    except KeyboardInterrupt:
        pass


class _Printer:
    """Validates each frame and prints the ones the filter wants."""

    def __init__(self, stream, wanted: set[int] | None) -> None:
        from ..bus.validate import DecodedFrame

        self.stream = stream
        self._decoded_type = DecodedFrame
        self._extract = getattr(stream, "extract", None)  # a profile's fields: counted too
        self.codec = stream.validator.codec
        self.wanted = wanted
        self.seen = 0
        self.shown = 0
        self.write = sys.stdout.write
        self._units: dict[str, dict[str, str]] = {}

    def frame(self, msg, label: str = "-") -> None:
        self.show(msg, self.stream.check(msg), label)

    def show(self, msg, verdict, label: str = "-") -> None:
        """Print ``msg`` with its ``verdict`` if the filter wants it."""
        if self._extract is not None and isinstance(verdict, self._decoded_type):
            self._extract(verdict)
        self.seen += 1
        if self.wanted is not None and msg.arbitration_id not in self.wanted:
            return
        self.shown += 1
        self.write(f"{candump_text(msg, label)}  {self._decoded(msg, verdict)}\n")

    def _decoded(self, msg, verdict) -> str:
        reason = getattr(verdict, "reason", None)
        if reason is None:
            text = f"{verdict.message} {self._signals(verdict.message, verdict.signals)}"
            return f"{text}  ok"
        detail = f" ({verdict.detail})" if verdict.detail else ""
        if verdict.message is None:
            return f"{reason.value}{detail}"
        try:  # show what a rejected frame would have said, to help find why it failed
            signals = self.codec.spec(verdict.message).message.decode(
                bytes(msg.data), decode_choices=False)
            shown = self._signals(verdict.message, signals)
        except Exception:  # cantools raises several types; a frame it cannot decode shows raw
            shown = "(undecodable)"
        return f"{verdict.message} {shown}  {reason.value}{detail}"

    def _signals(self, message: str, signals: dict) -> str:
        shown = self._units.get(message)
        if shown is None:
            shown = self._units[message] = {
                s.name: (f" {s.unit}" if s.unit else "",
                         {int(k): str(v) for k, v in (s.choices or {}).items()},
                         s.scale, s.offset)
                for s in self.codec.spec(message).message.signals}
        return " ".join(f"{name}={_value(value, *shown[name])}" for name, value in signals.items())


def _value(value, unit: str, choices: dict[int, str], scale: float, offset: float) -> str:
    """Full precision (repr of a float, as cantools prints it), the unit, and the name the
    DBC gives the raw value, if any."""
    text = repr(value) if isinstance(value, float) else str(value)
    name = None
    if choices and scale:
        name = choices.get(round((value - offset) / scale))
    return f"{text}{unit}" + (f" ({name})" if name else "")


def candump_text(msg, label: str = "-") -> str:
    """``(t) chan ID#DATA`` as candump -L writes it (remote, FD and error frames included)."""
    channel = msg.channel if msg.channel not in (None, "") else label
    if msg.is_error_frame:
        can_id = f"{0x20000000 | msg.arbitration_id:08X}"
    elif msg.is_extended_id:
        can_id = f"{msg.arbitration_id:08X}"
    else:
        can_id = f"{msg.arbitration_id:03X}"
    if msg.is_remote_frame:
        body = f"R{msg.dlc}" if msg.dlc else "R"
    elif msg.is_fd:
        flags = (1 if msg.bitrate_switch else 0) | (2 if msg.error_state_indicator else 0)
        body = f"#{flags:X}{bytes(msg.data).hex().upper()}"
    else:
        body = bytes(msg.data or b"").hex().upper()
    direction = "" if msg.is_rx else " T"
    return f"({msg.timestamp:.6f}) {channel} {can_id}#{body}{direction}"
