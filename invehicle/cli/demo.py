"""``invehicle demo``: the released model drives the simulated car, closed loop, for a minute.

Two separate processes on a real bus (socketcan vcan0 when this host has it, else
udp_multicast on a group of this run's own): the plant (``invehicle sim run``: the car, its
camera on a ZeroMQ stream, the kit's CRC/counter/timeout rules, the human who takes over) and
the runtime (``invehicle run --engage auto``). Afterwards it prints a short report (autonomy,
interventions, lateral offset, latency, frames dropped, E2E rejections) with the paths of two
plots (the road with the driven path; commanded vs measured angle) and of a summary JSON.
The plant's ground-truth stream is read here, by the demo, only to draw the driven path; the
runtime never sees it.

``invehicle demo --log-summary`` is the earlier demo: the real Toyota log through decode.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import subprocess
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

from ._common import duration, seed

NAME = "demo"
RELEASED = "deep_steering_sim.pt"
DEFAULT_SEED = 1000  # held out: the model is trained on seeds 101-104, selected on 201


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        NAME, help="closed loop: the released model drives the simulated car for a minute",
        description="Run the simulated plant and the runtime as separate processes over a real "
                    "bus (vcan0 if present, else udp_multicast) and report autonomy, "
                    "interventions, lateral offset, latency, dropped frames and E2E "
                    "rejections, with plots and a summary JSON. --log-summary instead "
                    "decodes the real Toyota RAV4 log and summarises it.")
    parser.add_argument("--seed", type=seed, default=DEFAULT_SEED, help="road seed (default 1000)")
    parser.add_argument("--duration", type=duration, default=60.0, metavar="S",
                        help="seconds of driving (default 60, at most a day)")
    parser.add_argument("--checkpoint", metavar="CKPT",
                        help=f"model (default models/{RELEASED}, the released one)")
    parser.add_argument("--bus", metavar="SPEC", help="bus (default socketcan:vcan0 if it "
                                                      "exists, else udp_multicast)")
    parser.add_argument("--out", metavar="DIR", help="output folder (default runs/demo-<UTC>)")
    parser.add_argument("--safety", metavar="FILE",
                        help="the runtime's safety file (default calib/safety.toml), e.g. one "
                             "with [command] period_ms = 10 (docs/runtime.md)")
    parser.add_argument("--log-summary", action="store_true",
                        help="the earlier demo: summarise the real Toyota log instead")
    parser.add_argument("--log", metavar="FILE", help="with --log-summary: another log")
    parser.add_argument("--vehicle", default="toyota_rav4", metavar="NAME",
                        help="with --log-summary: vehicle profile (default toyota_rav4)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.log_summary:
        return log_summary(args.log, args.vehicle)
    from ..bus.spec import check_bus_options, parse_bus_spec

    checkpoint = _checkpoint(args.checkpoint)
    bus = args.bus or default_bus()
    check_bus_options(parse_bus_spec(bus))  # before two processes start on it
    if args.safety is not None:
        from ..control.limits import load_safety_config

        load_safety_config(args.safety)  # a bad file is one line here, not a dead runtime
    out = _out_dir(args.out)
    print(f"invehicle demo: seed {args.seed}, {args.duration:g} s on {bus}, model {checkpoint}; "
          f"output in {out}", file=sys.stderr, flush=True)
    started = time.monotonic()
    path = _drive(args, bus, checkpoint, out)
    result = _results(args, bus, checkpoint, out, path, time.monotonic() - started)
    for line in report_lines(result):
        print(line)
    return 0


def default_bus() -> str:
    """vcan0 when the kernel has it; otherwise a udp_multicast group of this run's own."""
    if Path("/sys/class/net/vcan0").exists():
        return "socketcan:vcan0"
    from ..bus.spec import private_udp_spec

    return private_udp_spec()


def _checkpoint(given: str | None) -> Path:
    from ..errors import ModelError
    from ..paths import models_dir

    path = Path(given) if given else models_dir() / RELEASED
    if not path.is_file():
        hint = "" if given else (" (the released model is not in this checkout yet; pass "
                                 "--checkpoint CKPT, e.g. OUT/best.pt of 'invehicle train')")
        raise ModelError(f"{path}: checkpoint not found{hint}")
    from ..model.checkpoint import load_model

    load_model(path)  # hash, finite weights, fits its config: here, not in a child's log
    return path


def _out_dir(given: str | None) -> Path:
    import datetime as _dt

    from ..errors import DataError
    from ..outputs import check_output_folder

    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    out = Path(given) if given else Path("runs") / f"demo-{stamp}"
    if given:
        check_output_folder(out, option="--out")  # an earlier demo's files are not replaced
    try:
        out.mkdir(parents=True, exist_ok=bool(given))
    except OSError as exc:
        raise DataError(f"{out}: cannot create the demo folder: {exc}") from exc
    return out


# -- the closed loop -------------------------------------------------------------------------
def _spawn(cmd: list[str], log: Path) -> subprocess.Popen:
    fh = open(log, "w")  # noqa: SIM115 - closed with the process
    proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT)
    proc.log_file = fh  # type: ignore[attr-defined]
    return proc


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "invehicle.cli", *args]


def _drive(args, bus: str, checkpoint: Path, out: Path) -> dict:
    """Start the runtime, then the plant; record the driven path; stop both in order."""
    camera, truth = f"zmq:ipc://{out.resolve()}/camera.sock", f"zmq:ipc://{out.resolve()}/truth.sock"
    procs: dict[str, subprocess.Popen] = {}
    try:
        procs["runtime"] = _spawn(_cli("run", "--bus", bus, "--camera", camera, "--checkpoint",
                                       str(checkpoint), "--engage", "auto", "--realtime",
                                       "--out", str(out / "run"),
                                       *(["--safety", args.safety] if args.safety else [])),
                                out / "runtime.log")
        _wait_for(procs["runtime"], out / "runtime.log", "run folder", 120)
        procs["plant"] = _spawn(_cli("sim", "run", "--bus", bus, "--camera-out", camera,
                                     "--truth-out", truth, "--seed", str(args.seed),
                                     "--duration", str(args.duration), "--size", "320x240",
                                     "--realtime", "--report", str(out / "sim_report.json")),
                                out / "plant.log")
        path = _follow(procs["plant"], truth, args.duration)
        _finish(procs["runtime"], signal.SIGINT, 120)
        return path
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                _finish(proc, signal.SIGTERM, 10)
            proc.log_file.close()


def _wait_for(proc: subprocess.Popen, log: Path, text: str, timeout: float) -> None:
    from ..errors import InvehicleError

    deadline = time.monotonic() + timeout
    while text not in log.read_text(errors="replace"):
        if proc.poll() is not None or time.monotonic() > deadline:
            tail = log.read_text(errors="replace").strip().splitlines()[-1:] or ["(no output)"]
            raise InvehicleError(f"the runtime did not start: {tail[0]} (log: {log})")
        time.sleep(0.1)


def _finish(proc: subprocess.Popen, sig: int, timeout: float) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def _follow(plant: subprocess.Popen, truth_spec: str, duration: float) -> dict:
    """The plant's pose (10 Hz) until it exits; a progress line every 10 s."""
    from ..sim.truth import TruthSubscriber

    sub = TruthSubscriber(truth_spec)
    path: dict[str, list] = defaultdict(list)
    next_t, next_line = 0.0, 10.0
    try:
        while plant.poll() is None:
            record = sub.read(timeout=0.2)
            if record is None:
                continue
            elapsed = len(path["t"]) and record["t"] - path["t"][0]
            if not path["t"] or record["t"] >= next_t:
                for key in ("t", "x", "y", "s", "offset", "engaged"):
                    path[key].append(record[key])
                next_t = record["t"] + 0.1
            if elapsed >= next_line:
                state = "runtime steering" if record["engaged"] else "human driving"
                print(f"  {elapsed:4.0f} s of {duration:g}: {state}, {record['offset']:+.2f} m "
                      "from the lane centre", file=sys.stderr, flush=True)
                next_line += 10.0
    finally:
        sub.close()
    return dict(path)


# -- the report ------------------------------------------------------------------------------
def _results(args, bus: str, checkpoint: Path, out: Path, path: dict, wall_s: float) -> dict:
    from ..errors import DataError

    sim_path, run_dir = out / "sim_report.json", out / "run"
    try:
        sim = json.loads(sim_path.read_text())
        run = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError) as exc:
        raise DataError(f"the closed loop left no report ({exc}); see {out}/*.log") from exc
    plots = _plots(args, out, run_dir, path)
    result = {
        "seed": args.seed, "duration_s": args.duration, "bus": bus, "model": str(checkpoint),
        "autonomy_pct": sim.get("autonomy_pct"), "interventions": sim.get("interventions"),
        "interventions_by_reason": sim.get("interventions_by_reason"),
        "lateral_offset_m": sim.get("lateral_offset_m"), "distance_m": sim.get("distance_m"),
        "engaged_pct": run.get("engaged_pct"), "latency_p50_ms": run.get("latency_p50_ms"),
        "latency_p99_ms": run.get("latency_p99_ms"),
        "runtime_share_ms": {k: (run.get("latency_ms") or {}).get("share", {}).get(k)
                             for k in ("p50", "p99")},
        "command_jitter_p99_ms": run.get("command_jitter_p99_ms"),
        "frames_dropped": run.get("frames_dropped"), "e2e_rejections": run.get("e2e_rejections"),
        "kit_rejected": {k: sim.get(k) for k in ("bad_crc", "bad_rc", "timeouts")},
        "faults": run.get("faults"), "plots": plots, "run_folder": str(run_dir),
        "sim_report": str(sim_path), "wall_s": round(wall_s, 1),
    }
    summary = out / "demo_summary.json"
    summary.write_text(json.dumps(result, indent=2) + "\n")
    result["summary_json"] = str(summary)
    return result


def _plots(args, out: Path, run_dir: Path, path: dict) -> dict[str, str]:
    import numpy as np

    from ..runtime.report import plot_angles
    from ..sim.scene import build_scene
    from ..sim.sheets import write_map
    from ..sim.world import road_length_for
    from ..vehicle.profile import load_profile

    plots = {}
    if path.get("x"):
        scene = build_scene(args.seed, road_length_for(args.duration), args.duration)
        write_map(out / "road.png", scene, np.asarray(path["x"]), np.asarray(path["y"]),
                  float(max(path["s"])))
        plots["road"] = str(out / "road.png")
    plots["angles"] = str(plot_angles(run_dir, out / "angles.png", load_profile("dbw"),
                                      title=f"seed {args.seed}: commanded vs measured angle"))
    return plots


def report_lines(r: dict) -> list[str]:
    off = r.get("lateral_offset_m") or {}
    reasons = ", ".join(f"{k} {v}" for k, v in (r.get("interventions_by_reason") or {}).items())
    autonomy = r.get("autonomy_pct")
    return [
        f"closed loop, seed {r['seed']}, {r['duration_s']:g} s on {r['bus']} "
        f"({r['wall_s']:.0f} s wall time)",
        f"  autonomy          {'n/a' if autonomy is None else f'{autonomy:.1f}%'} "
        f"(PilotNet: 1 - interventions x 6 s / elapsed)",
        f"  interventions     {r['interventions']}" + (f" ({reasons})" if reasons else ""),
        f"  lateral offset    mean {_m(off.get('mean_abs'))}, p95 {_m(off.get('p95_abs'))}, "
        f"max {_m(off.get('max_abs'))} (while the runtime steered)",
        f"  latency           p50 {_ms(r['latency_p50_ms'])}, p99 {_ms(r['latency_p99_ms'])} "
        f"(camera capture to SteerCmd on the bus)",
        f"  runtime share     p50 {_ms(r['runtime_share_ms']['p50'])}, "
        f"p99 {_ms(r['runtime_share_ms']['p99'])} (the runtime's receipt of the frame to "
        f"SteerCmd)",
        f"  frames dropped    {r['frames_dropped']}",
        f"  E2E rejections    {r['e2e_rejections']} (runtime); kit rejected "
        f"{r['kit_rejected']['bad_crc']} bad CRC, {r['kit_rejected']['bad_rc']} bad counter",
        f"  engaged           {r['engaged_pct']}% of the runtime's time",
        *(f"  plot ({name})".ljust(20) + f"{p}" for name, p in r["plots"].items()),
        f"  summary JSON      {r['summary_json']}",
    ]


def _ms(value) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.1f} ms"


def _m(value) -> str:
    return "n/a" if value is None else f"{value:.2f} m"


# -- --log-summary: the real Toyota log through decode (the earlier demo) ----------------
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


def log_summary(log: str | None, vehicle: str) -> int:
    """The earlier demo: decode the real Toyota log and print what it saw."""
    from ..vehicle.profile import load_profile
    from ..vehicle.stream import StateStream, decode_log

    path = Path(log) if log else default_log()
    profile = load_profile(vehicle)
    stream = StateStream(profile)
    summary = _Summary()
    for msg, verdict, updates in decode_log(path, stream):
        summary.add(msg, verdict, updates)
    if not summary.frames:
        from ..bus.logio import no_frames_error

        raise no_frames_error(path, stream.log_problems, stream.problems)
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
