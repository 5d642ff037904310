"""Bus-layer throughput on the real Toyota log, against the physical limit of a CAN bus.

Loads the log into memory first (python-can's parser, timed on its own), then times the
per-frame work of the reader, on one core, several times (best and median):

* pipeline, vehicle-bus mix: every can0 frame through validation (ID, length, checksum,
  counter, freshness), DBC decode and field extraction, as the reader does on a live bus
  (unknown IDs and bad lengths are rejected early, so they are cheap);
* pipeline, decoded only: just the frames that are accepted, i.e. every frame a known message
  that is checked, decoded and mapped to fields: the worst case per frame;
* reference: plain cantools decode of the same accepted frames, no checks;
* end to end (see below).

The bus limit is 7,407 frames/s (classic CAN at 1 Mbit/s, 8-byte frames, worst-case bit
stuffing); ``ratio_to_bus_limit`` is the decoded-only rate over it (the conservative figure).

End to end, file in, text out: ``invehicle decode LOG --dbc DBC`` (every message and signal,
with E2E checks) against ``python -m cantools decode --single-line DBC < LOG`` (the same
decoding, no checks), each a fresh process, the CPU time of the process (user + system, so a
busy machine slows neither more than the other) and its wall time, median of the repeats.
``ratio_to_cantools`` is cantools' CPU time over ours: at least 1 means as fast or faster.
The same end-to-end row is timed on more logs, each with its own DBC: by default the real
Subaru's 82,558 frames (tests/fixtures/subaru_motec, opendbc's pre-global DBC); ``--e2e-log
LOG DBC`` (repeatable) names others instead. They are in ``end_to_end_logs`` (a list, each
with its ``log``); ``end_to_end`` stays the row of ``--log``.

    .venv/bin/python tools/bench/bus.py [--log FILE] [--repeats N] [--e2e-log LOG DBC]...
                                        [--json] [--out FILE]
"""

from __future__ import annotations

import argparse
import datetime
import gzip
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import describe_machine, emit, pin_one_core

from invehicle.bus.logio import LogReader
from invehicle.bus.validate import DecodedFrame
from invehicle.paths import project_root, shared_data_dir
from invehicle.vehicle.profile import load_profile
from invehicle.vehicle.stream import StateStream

BUS_LIMIT_FPS = 7407.0  # 1 Mbit/s, 135-bit worst-case stuffed 8-byte standard frames
SUBARU = project_root() / "tests" / "fixtures" / "subaru_motec"
E2E_LOGS = [(SUBARU / "can.log.gz", SUBARU / "subaru_outback_2015_generated.dbc")]


def _default_log() -> Path:
    full = shared_data_dir() / "comma2k19-rav4" / "can.log.gz"
    return full if full.is_file() else project_root() / "tests/fixtures/rav4/can.log.gz"




def _timed(fn, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return times


def _pipeline(profile, frames):
    def run() -> None:
        stream = StateStream(profile, channels=None)
        feed = stream.feed
        for msg in frames:
            feed(msg)
    return run


def _cantools(profile, frames):
    decode = profile.db.decode_message

    def run() -> None:
        for msg in frames:
            decode(msg.arbitration_id, msg.data, decode_choices=False)
    return run




def _child_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _run_timed(argv: list[str], stdin: Path | None) -> tuple[float, float]:
    """(CPU s, wall s) of one process, its output thrown away."""
    cpu, wall = _child_cpu(), time.perf_counter()
    with open(stdin or os.devnull, "rb") as source:
        subprocess.run(argv, stdin=source, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, check=True)
    return _child_cpu() - cpu, time.perf_counter() - wall


def end_to_end(log: Path, dbc: Path, repeats: int) -> dict:
    """invehicle decode --dbc against python -m cantools decode, file in, text out."""
    with tempfile.TemporaryDirectory() as tmp:
        plain = Path(tmp) / "log.txt"  # cantools reads candump -L text on stdin, not .gz
        opener = gzip.open if log.suffix == ".gz" else open
        with opener(log, "rb") as src, plain.open("wb") as dst:
            shutil.copyfileobj(src, dst)
        frames = sum(1 for line in plain.open("rb") if line.strip())
        commands = {
            "invehicle decode --dbc": ([sys.executable, "-m", "invehicle.cli", "decode",
                                        str(plain), "--dbc", str(dbc)], None),
            "python -m cantools decode": ([sys.executable, "-m", "cantools", "decode",
                                           "--no-strict", "--single-line", str(dbc)], plain),
        }
        rows = {}
        for name, (argv, stdin) in commands.items():
            runs = [_run_timed(argv, stdin) for _ in range(repeats)]
            cpu = statistics.median(r[0] for r in runs)
            wall = statistics.median(r[1] for r in runs)
            rows[name] = {"frames": frames, "cpu_s": cpu, "wall_s": wall,
                          "fps_cpu": frames / cpu, "us_per_frame_cpu": 1e6 * cpu / frames}
    ours, theirs = rows["invehicle decode --dbc"], rows["python -m cantools decode"]
    return {"log": str(log), "dbc": str(dbc), "rows": rows,
            "ratio_to_cantools": theirs["cpu_s"] / ours["cpu_s"],
            "wall_ratio_to_cantools": theirs["wall_s"] / ours["wall_s"]}


def measure(log: Path, vehicle: str, channel: str, repeats: int) -> dict:
    pinned = pin_one_core()
    profile = load_profile(vehicle)
    start = time.perf_counter()
    reader = LogReader(log)
    frames = list(reader)
    parse_s = time.perf_counter() - start
    bus = [m for m in frames if str(m.channel) == channel]
    probe = StateStream(profile, channels=None)
    accepted = [m for m in bus if isinstance(probe.feed(m)[0], DecodedFrame)]
    rows = {}
    for name, fn, n in (("pipeline, vehicle-bus mix", _pipeline(profile, bus), len(bus)),
                        ("pipeline, decoded only", _pipeline(profile, accepted), len(accepted)),
                        ("reference: cantools decode only", _cantools(profile, accepted),
                         len(accepted))):
        times = _timed(fn, repeats)
        rows[name] = {"frames": n, "best_s": min(times), "median_s": statistics.median(times),
                      "fps_best": n / min(times), "fps_median": n / statistics.median(times)}
    rows["log parsing, LogReader (reference)"] = {
        "frames": len(frames), "best_s": parse_s, "median_s": parse_s,
        "fps_best": len(frames) / parse_s, "fps_median": len(frames) / parse_s}
    worst = rows["pipeline, decoded only"]
    return {
        "log": str(log), "vehicle": vehicle, "channel": channel, "repeats": repeats,
        "machine": describe_machine(), "cpu": pinned, "date": datetime.date.today().isoformat(),
        "bus_limit_fps": BUS_LIMIT_FPS, "rows": rows,
        "us_per_frame_decoded": 1e6 / worst["fps_median"],
        "ratio_to_bus_limit": worst["fps_median"] / BUS_LIMIT_FPS,
        "ratio_mixed_to_bus_limit": rows["pipeline, vehicle-bus mix"]["fps_median"]
        / BUS_LIMIT_FPS,
        "log_problems": reader.problem_count,
    }


def table(result: dict) -> str:
    lines = [f"bus-layer throughput, {result['log']} ({result['channel']}), "
             f"{result['repeats']} repeats, {result['cpu']}",
             f"machine: {result['machine']}; {result['date']}",
             f"{'stage':<36} {'frames':>8} {'median fps':>12} {'best fps':>12} {'x bus':>7}",
             "-" * 79]
    for name, row in result["rows"].items():
        lines.append(f"{name:<36} {row['frames']:>8,} {row['fps_median']:>12,.0f} "
                     f"{row['fps_best']:>12,.0f} {row['fps_median'] / BUS_LIMIT_FPS:>6.1f}x")
    lines.append("-" * 79)
    lines.append(f"bus limit {BUS_LIMIT_FPS:,.0f} frames/s (1 Mbit/s, worst-case stuffing); "
                 f"decoded-only {result['us_per_frame_decoded']:.1f} us/frame = "
                 f"{result['ratio_to_bus_limit']:.1f}x the bus limit on one core")
    for e2e in [result.get("end_to_end"), *result.get("end_to_end_logs", [])]:
        if e2e:
            lines.extend(["", *_e2e_table(e2e)])
    return "\n".join(lines)


def _e2e_table(e2e: dict) -> list[str]:
    lines = [f"end to end, file in, text out ({_short(e2e.get('log'))}, {Path(e2e['dbc']).name}; "
             f"CPU time of the process, median)",
             f"{'command':<36} {'frames':>8} {'CPU s':>8} {'us/frame':>9} {'wall s':>8}"]
    for name, row in e2e["rows"].items():
        lines.append(f"{name:<36} {row['frames']:>8,} {row['cpu_s']:>8.2f} "
                     f"{row['us_per_frame_cpu']:>9.1f} {row['wall_s']:>8.2f}")
    lines.append(f"ratio to cantools: {e2e['ratio_to_cantools']:.2f}x (CPU), "
                 f"{e2e['wall_ratio_to_cantools']:.2f}x (wall); at least 1 = as fast")
    return lines


def _short(log: str | None) -> str:
    if log is None:
        return "?"
    path = Path(log)
    try:
        return str(path.resolve().relative_to(project_root()))
    except ValueError:
        return str(path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--log", type=Path, default=None, help="default: the real RAV4 log")
    parser.add_argument("--vehicle", default="toyota_rav4")
    parser.add_argument("--channel", default="can0", help="the vehicle-bus channel in the log")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--dbc", type=Path, default=None,
                        help="DBC of the end-to-end row (default: the profile's)")
    parser.add_argument("--no-end-to-end", action="store_true",
                        help="skip the end-to-end rows (two processes per repeat and log)")
    parser.add_argument("--e2e-log", nargs=2, action="append", type=Path, metavar=("LOG", "DBC"),
                        help="another log for the end-to-end row, with its DBC (repeatable; "
                             "default: the real Subaru log of tests/fixtures/subaru_motec)")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    parser.add_argument("--out", type=Path, help="also write the JSON result here")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    log = args.log or _default_log()
    if not log.is_file():
        parser.error(f"{log}: log file not found")
    extra = [tuple(pair) for pair in args.e2e_log] if args.e2e_log else E2E_LOGS
    for path in (p for pair in extra for p in pair):
        if not path.is_file():
            parser.error(f"{path}: file not found (--e2e-log LOG DBC)")
    result = measure(log, args.vehicle, args.channel, args.repeats)
    if not args.no_end_to_end:
        dbc = args.dbc or load_profile(args.vehicle).dbc_path
        result["end_to_end"] = end_to_end(log, dbc, args.repeats)
        result["end_to_end_logs"] = [end_to_end(other, other_dbc, args.repeats)
                                     for other, other_dbc in extra]
    return emit(table(result), result, args.out, args.json)


if __name__ == "__main__":
    sys.exit(main())
