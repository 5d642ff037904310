"""``invehicle replay LOG --bus SPEC``: play a CAN log onto a bus on its original timing;
``invehicle replay DRIVE --bus SPEC --camera-out SPEC``: a drive folder, CAN and frames."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import ConfigError
from ..realtime import PLANT_PRIORITY, request_realtime
from ._common import add_bus_option, add_realtime_option, add_vehicle_option, number

NAME = "replay"
# --speed bounds: slower than 1/1000 or faster than 1000x is no replay of a bus (and a factor
# of 1e-300 turns the first deadline into an overflow)
_speed = number(lo=1e-3, hi=1e3)
DEFAULT_MAX_GAP_S = 60.0  # a longer silence between two logged frames is a clock jump
MAX_GAP_LIMIT_S = 24 * 3600.0


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        NAME, help="play a CAN log onto a bus on its original timing",
        description="Send every frame of LOG at its logged time (absolute deadlines: no drift "
                    "over minutes); progress on stderr. --map BUSCHANNEL=LOGCHANNEL "
                    "(canplayer's rule, repeatable) sends frames logged on LOGCHANNEL to "
                    "channel BUSCHANNEL of the --bus interface and drops unmapped channels. "
                    "A drive folder (drive.toml, can.log, frames/) plays its CAN log and its "
                    "frames (on --camera-out) on one timeline re-timed to now, so 'invehicle "
                    "run' sees a live car; frame capture times are sent on the CAN clock.")
    parser.add_argument("log", help="candump .log (or .log.gz), .asc, .blf, ... (python-can), "
                                    "or a drive folder")
    add_bus_option(parser)
    parser.add_argument("--speed", type=_speed, default=1.0, metavar="X",
                        help="playback speed factor, 0.001 to 1000 (default 1.0; 2 = twice as "
                             "fast)")
    parser.add_argument("--max-gap", type=number(lo=0.0, lo_open=True, hi=MAX_GAP_LIMIT_S,
                                                 unit="s"),
                        default=DEFAULT_MAX_GAP_S, metavar="S",
                        help="log files: refuse a log whose time jumps by more than S seconds "
                             f"between two frames (default {DEFAULT_MAX_GAP_S:g}; at most a "
                             "day): one frame stamped years ahead would otherwise make the "
                             "replay wait for years")
    parser.add_argument("--loop", action="store_true", help="start over at the end, forever")
    add_vehicle_option(parser)
    parser.add_argument("--allow-commands", action="store_true",
                        help="also send the vehicle's steering command frames found in the log "
                             "(by default they are counted and not sent: a run folder's "
                             "bus.log holds ENABLE=1 commands with valid CRCs)")
    parser.add_argument("--map", action="append", default=[], metavar="BUSCHANNEL=LOGCHANNEL",
                        help="e.g. vcan0=can0 (repeatable)")
    parser.add_argument("--camera-out", metavar="SPEC",
                        help="drive folders: camera stream to publish the frames on, e.g. "
                             "zmq:tcp://127.0.0.1:5560")
    add_realtime_option(parser, PLANT_PRIORITY,
                        "on a busy machine frames would otherwise go out late")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.realtime:
        request_realtime(PLANT_PRIORITY)  # a car's bus and camera do not wait for a busy host
    path = Path(args.log)
    if path.is_dir():
        return replay_drive(path, args)
    return replay_log(path, args)


def replay_drive(path: Path, args: argparse.Namespace) -> int:
    """A drive folder (drive.toml, can.log, frames/): CAN and camera on one timeline, re-timed
    to now, so ``invehicle run`` sees a live car (see invehicle/runtime/drive_replay.py)."""
    from ..bus.spec import open_bus
    from ..camera.stream import FramePublisher
    from ..data.drive import open_drive
    from ..runtime.drive_replay import DriveReplayer

    if args.loop or args.map:
        raise ConfigError(f"{path}: --loop and --map apply to log files, not drive folders")
    if not args.camera_out:
        raise ConfigError(f"{path}: is a directory (a drive folder): its frames need "
                          "--camera-out SPEC (e.g. zmq:tcp://127.0.0.1:5560); to play only "
                          f"its CAN traffic give {path / 'can.log'}")
    drive = open_drive(path)
    camera = FramePublisher(args.camera_out)
    bus = None
    try:
        bus = open_bus(args.bus)
        replayer = DriveReplayer(drive, bus, camera, speed=args.speed,
                                 refuse=_refused_ids(args))
        if not args.quiet:
            print(f"replaying {path}: {len(replayer.frames)} frames on {args.camera_out}, "
                  f"can.log on {args.bus}, speed {args.speed:g}", file=sys.stderr, flush=True)
        try:
            stats = replayer.run()
        except KeyboardInterrupt:
            replayer.stop()
            stats = replayer.stats
    finally:
        camera.close()
        if bus is not None:
            bus.shutdown()
    can_stats = stats.can
    print(f"replayed {can_stats.sent} CAN frames ({can_stats.refused} steering commands not "
          f"sent) and {stats.frames_sent} camera frames in "
          f"{can_stats.wall_s:.2f} s (speed {args.speed:g}, drive moved by {stats.shift_s:+.3f} "
          f"s); CAN max lateness {can_stats.max_late_s * 1e3:.2f} ms, {can_stats.send_errors} "
          f"send errors; camera max lateness {stats.frame_max_late_s * 1e3:.2f} ms, "
          f"{stats.frames_unreadable} unreadable frames", file=sys.stderr)
    return 1 if can_stats.send_errors and not can_stats.sent else 0


def replay_log(path: Path, args: argparse.Namespace) -> int:
    """Play one log file; returns the exit status."""
    from ..bus.logio import LogReader
    from ..bus.replay import LogPlayer, parse_channel_maps
    from ..bus.spec import open_bus, parse_bus_spec

    maps = parse_channel_maps(args.map)
    spec = parse_bus_spec(args.bus)
    pending = [LogReader(path)]  # opened up front: a bad file fails before any bus opens
    if maps:  # a map naming no channel of the log would send nothing: refused instead
        from ..bus.channels import choose_channels

        first_bus = next(iter(maps.values()))
        choose_channels(path, maps, explicit=True, option="--map BUSCHANNEL=LOGCHANNEL",
                        example=f"--map {first_bus}={{}}", everything="")
    readers: list[LogReader] = []

    def source():  # one reader per pass (--loop streams the file again)
        readers.append(pending.pop() if pending else LogReader(path))
        return _checked_times(readers[-1], args.max_gap)

    buses = {}
    try:
        for bus_channel in dict.fromkeys(maps.values()):
            buses[bus_channel] = open_bus(spec.with_channel(bus_channel))
        routes = {log_ch: buses[bus_ch] for log_ch, bus_ch in maps.items()}
        bus = None if routes else open_bus(spec)
        if bus is not None:
            buses[None] = bus
        player = LogPlayer(source, bus=bus, routes=routes, speed=args.speed, loop=args.loop,
                           refuse=_refused_ids(args))
        stats = _play(player, args.quiet)
    finally:
        for bus in buses.values():
            bus.shutdown()
    if stats.passes:  # a whole pass read nothing: garbage, or an empty file
        readers[0].require_frames()
    problems = sum(r.problem_count for r in readers)
    for problem in (p for r in readers for p in r.problems[:20]):
        print(f"warning: {problem}", file=sys.stderr)
    print(f"replayed {stats.sent} frames in {stats.wall_s:.2f} s ({stats.passes} pass(es), "
          f"speed {args.speed:g}); skipped {stats.skipped} unmapped, {stats.refused} "
          f"steering commands not sent, {stats.send_errors} send "
          f"errors, {problems} bad log lines; end error {stats.end_error_s * 1e3:+.2f} ms, "
          f"max lateness {stats.max_late_s * 1e3:.2f} ms", file=sys.stderr)
    return 1 if stats.send_errors and not stats.sent else 0


def _checked_times(reader, max_gap_s: float):
    """The reader's frames, refusing a non-finite timestamp or a jump beyond ``max_gap_s``.

    Checked as the frames stream (a pre-scan would read an hour-long log twice), before the
    player sleeps towards the frame: the refusal comes instead of the wait.
    """
    import math

    previous = None
    for k, msg in enumerate(reader):
        t = msg.timestamp
        if not math.isfinite(t):
            raise ConfigError(f"{reader.path}: frame {k + 1} has timestamp {t!r}; refused")
        if previous is not None and abs(t - previous) > max_gap_s:
            raise ConfigError(f"{reader.path}: the time jumps by {t - previous:+.6g} s at frame "
                              f"{k + 1} (more than --max-gap {max_gap_s:g} s: a clock jump, "
                              f"or a log with long silences; pass a larger --max-gap to play "
                              f"it); stopped after {k} frame(s)")
        previous = t
        yield msg


def _play(player, quiet: bool):
    from tqdm import tqdm

    with tqdm(unit=" frames", file=sys.stderr, mininterval=0.5, disable=quiet,
              dynamic_ncols=True) as bar:
        def progress(stats) -> None:
            bar.update(stats.sent - bar.n)
            bar.set_postfix_str(f"max lateness {stats.max_late_s * 1e3:.1f} ms", refresh=False)
        try:
            stats = player.run(on_sent=progress)
        except KeyboardInterrupt:
            player.stop()
            stats = player.stats
        bar.update(stats.sent - bar.n)
    return stats


def _refused_ids(args: argparse.Namespace) -> list[tuple[int, bool]]:
    """The vehicle's command message, which replay never sends unless --allow-commands."""
    if args.allow_commands:
        return []
    from ..vehicle.profile import load_profile

    return load_profile(args.vehicle).command_keys()
