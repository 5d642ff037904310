"""``invehicle record --bus SPEC -o FILE``: write every frame of a bus to a log file."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from ._common import add_bus_option, add_force_option, duration, positive_int

NAME = "record"


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        NAME, help="record a bus to a log file (.log candump -L, .asc, .blf, ...)",
        description="Write every frame received on --bus to FILE through python-can's writer "
                    "for its suffix (.log candump -L, .asc, .blf, .trc, .csv; .gz compresses "
                    "the text formats). ASC, BLF and TRC number their channels: the bus is "
                    "written as channel 1, which reads back as can0. Frames a format cannot "
                    "hold (TRC: remote and error frames; CSV: CAN FD) are counted, not written. "
                    "Stops on Ctrl-C or SIGTERM (the file is flushed and valid), or after "
                    "--duration / --count.")
    add_bus_option(parser)
    parser.add_argument("-o", "--output", required=True, metavar="FILE")
    add_force_option(parser, "an existing log file")
    parser.add_argument("--duration", type=duration, metavar="S",
                        help="stop after S s (at most a day; omit it to record until Ctrl-C)")
    parser.add_argument("--count", type=positive_int, metavar="N", help="stop after N frames")
    parser.set_defaults(func=run)


def _counter(limit: int | None):
    """A Listener counting frames and firing ``done`` at ``limit`` (python-can has none)."""
    import can

    class Counter(can.Listener):
        def __init__(self) -> None:
            self.count = 0
            self.errors = 0
            self.done = threading.Event()

        def on_message_received(self, msg: can.Message) -> None:
            self.count += 1
            if limit is not None and self.count >= limit:
                self.done.set()

        def on_error(self, exc: Exception) -> None:
            self.errors += 1
            if self.errors == 1 or self.errors % 1000 == 0:
                print(f"invehicle {NAME}: warning: bus error #{self.errors}: {exc}",
                      file=sys.stderr)
            time.sleep(0.01)  # a bus failing on every recv must not spin this thread

    return Counter()


def run(args: argparse.Namespace) -> int:
    import can

    from ..bus.logio import check_writable, log_writer
    from ..bus.spec import open_bus
    from ..outputs import check_output

    # a bad suffix or folder, or an earlier log, fails before the bus opens. The log is
    # written in place, not through a temporary file: it is valid at every flush, and can be
    # followed (tail -f) while recording.
    check_output(args.output, option="--output", force=args.force)
    check_writable(args.output)
    counter = _counter(args.count)
    # Ctrl-C and SIGTERM only set the event, and both are caught before the file exists: a
    # signal that lands while the bus, the writer or the Notifier is being set up then still
    # ends in a flushed, valid file, where a KeyboardInterrupt raised there could leave the
    # Notifier's thread running and the process hanging.
    stop = lambda *_: counter.done.set()  # noqa: E731
    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        bus = open_bus(args.bus)
        try:
            writer = log_writer(args.output, one_bus=True)
        except Exception:
            bus.shutdown()
            raise
        started = time.monotonic()
        notifier = can.Notifier(bus, [writer, counter], timeout=0.1)
        try:
            counter.done.wait(args.duration)
        finally:
            # Stops the thread, then calls stop() on every listener: the writer flushes and
            # closes its file after the last frame it will ever get.
            notifier.stop()
            bus.shutdown()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    errors = f", {counter.errors} bus errors" if counter.errors else ""
    print(f"recorded {counter.count} frames in {time.monotonic() - started:.1f} s "
          f"to {args.output}{errors}", file=sys.stderr)
    not_written = writer.report()
    if not_written:
        print(f"invehicle {NAME}: warning: {args.output}: {not_written}", file=sys.stderr)
    return 0
