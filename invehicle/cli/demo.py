"""``invehicle demo``: replay the real Toyota log through decode and say what it saw.

The interim main job until the runtime lands: it shows the bus layer end to end on real data
(the comma2k19 RAV4 minute in ../shared/data, or the 4-second excerpt vendored in
tests/fixtures/rav4 when that is absent).
"""

from __future__ import annotations

import argparse
import math
from collections import Counter, defaultdict
from pathlib import Path

NAME = "demo"


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        NAME, help="decode the real Toyota RAV4 log and print a short summary",
        description="Decode one minute of real Toyota RAV4 CAN traffic (comma2k19) through the "
                    "validator and field extractor and summarise it: frames, message rates, "
                    "angle/speed/torque ranges in SI units, rejections by reason, anomalies.")
    parser.add_argument("--log", metavar="FILE",
                        help="another log to summarise (default: the real RAV4 log)")
    parser.add_argument("--vehicle", default="toyota_rav4", metavar="NAME",
                        help="vehicle profile (default toyota_rav4)")
    parser.set_defaults(func=run)


def default_log() -> Path:
    """The full real log if ../shared/data has it, else the vendored excerpt."""
    from ..errors import DataError
    from ..paths import project_root, shared_data_dir

    for path in (shared_data_dir() / "comma2k19-rav4" / "can.log.gz",
                 project_root() / "tests" / "fixtures" / "rav4" / "can.log.gz"):
        if path.is_file():
            return path
    raise DataError("no real Toyota log: neither ../shared/data/comma2k19-rav4/can.log.gz nor "
                    "tests/fixtures/rav4/can.log.gz exists; pass --log FILE")


class _Summary:
    """Everything the report needs, gathered in one pass over the log."""

    def __init__(self) -> None:
        self.frames = 0
        self.channels: Counter = Counter()
        self.first = self.last = None
        self.per_message: dict[str, list[float]] = defaultdict(lambda: [0, math.inf, -math.inf])
        self.ranges: dict[str, list[float]] = defaultdict(lambda: [0, math.inf, -math.inf])

    def add(self, msg, verdict, updates) -> None:
        self.frames += 1
        self.channels[msg.channel] += 1
        self.first = msg.timestamp if self.first is None else self.first
        self.last = msg.timestamp
        if getattr(verdict, "reason", None) is None:
            _widen(self.per_message[verdict.message], verdict.t)
        for update in updates:
            _widen(self.ranges[update.field], update.value)


def _widen(cell: list[float], value: float) -> None:
    cell[0] += 1
    cell[1] = min(cell[1], value)
    cell[2] = max(cell[2], value)


def run(args: argparse.Namespace) -> int:
    from ..vehicle.profile import load_profile
    from ..vehicle.stream import StateStream, decode_log

    path = Path(args.log) if args.log else default_log()
    profile = load_profile(args.vehicle)
    stream = StateStream(profile)
    summary = _Summary()
    for msg, verdict, updates in decode_log(path, stream):
        summary.add(msg, verdict, updates)
    for line in _report(path, profile, stream, summary):
        print(line)
    return 0


def _report(path: Path, profile, stream, s: _Summary) -> list[str]:
    from ..bus.reasons import REASON_TEXT

    span = (s.last - s.first) if s.frames else 0.0
    stats = stream.stats()
    channels = ", ".join(f"{ch} {n:,}" for ch, n in sorted(s.channels.items(), key=str))
    lines = [f"{path}: {s.frames:,} frames over {span:.1f} s ({channels}); vehicle profile "
             f"{profile.name}, vehicle bus {', '.join(profile.channels or ['(all)'])}",
             f"accepted {stats['accepted']:,} frames (DBC, checksum, counter and freshness "
             f"checks passed)", "", "busiest messages (accepted):"]
    busiest = sorted(s.per_message.items(), key=lambda kv: -kv[1][0])[:8]
    for name, (count, t0, t1) in busiest:
        rate = (count - 1) / (t1 - t0) if count > 1 and t1 > t0 else 0.0
        frame_id = profile.db.get_message_by_name(name).frame_id
        lines.append(f"  {name:<22} 0x{frame_id:03X} {rate:7.1f} Hz {int(count):7,} frames")
    lines += ["", "vehicle state (SI units):"]
    for name, rule in profile.fields.items():
        count, low, high = s.ranges.get(name, (0, math.nan, math.nan))
        extra = f"  ({math.degrees(low):+.2f} .. {math.degrees(high):+.2f} deg)" \
            if rule.si_unit == "rad" and count else ""
        lines.append(f"  {name:<7} {low:+10.4f} .. {high:+10.4f} {rule.si_unit:<4}"
                     f"{int(count):7,} updates{extra}")
    lines += ["", "rejected by reason:"]
    for reason, count in sorted(stats["rejected"].items(), key=lambda kv: -kv[1]):
        lines.append(f"  {reason:<14} {count:7,}  {REASON_TEXT.get(reason, '')}")
    if not stats["rejected"]:
        lines.append("  none")
    anomalies = stream.validator.health.anomalies
    lines += ["", f"anomalies: {len(anomalies) or 'none'}"]
    for a in anomalies[:6]:
        lines.append(f"  t={a.t - (s.first or 0):+8.3f} s {a.message}: {a.kind} ({a.detail}); "
                     f"decoding went on")
    for problem in stream.problems[:5]:
        lines.append(f"  bad line {problem}")
    return lines
