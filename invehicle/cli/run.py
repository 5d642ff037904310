"""``invehicle run``: the in-vehicle runtime on a bus and a camera, with a run folder.

Reader -> Kalman state -> frame sync -> streaming model -> safety -> 50 Hz SteerCmd. Stops on
Ctrl-C, SIGTERM or --duration, always with a last enable=0 command and complete files.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from ..realtime import RUNTIME_PRIORITY, freeze_startup_objects
from ..timecheck import MAX_CLOCK_OFFSET_S
from ._common import (
    add_bus_option,
    add_realtime_option,
    add_vehicle_option,
    duration,
    number,
    threads,
)

NAME = "run"
# camera-to-CAN offsets beyond MAX_CLOCK_OFFSET_S are refused (invehicle/timecheck.py says why)
_offset = number(lo=-MAX_CLOCK_OFFSET_S, hi=MAX_CLOCK_OFFSET_S, unit="s")
_max_gap = number(lo=0.0, lo_open=True, hi=60.0, unit="s")
_max_late = number(lo=0.0, lo_open=True, hi=10.0, unit="s")  # the aligner's own bound

_ENGAGE_HELP = ("manual (default, a real car): steer only after an engage request: SIGUSR1 "
                "or Enter on a terminal; SIGUSR2 or Enter again disengages. auto: engage "
                "whenever every check passes (simulation, demo, replay). off: never engage "
                "(shadow mode)")


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        NAME, help="run the steering pipeline on a bus and a camera (writes a run folder)",
        description="Wire the bus reader, Kalman state estimator, frame/state sync, the "
                    "streaming model, the safety layer and the fixed-rate commander, and write "
                    "a run folder (bus.log, frames.csv, commands.csv, transitions.jsonl, "
                    "summary.json, run.toml). Ctrl-C or SIGTERM stops cleanly.")
    add_bus_option(parser)
    parser.add_argument("--camera", required=True, metavar="SPEC",
                        help="frame source: zmq:ENDPOINT (plant, replay), folder:DIR, "
                             "video:FILE, device:N")
    add_vehicle_option(parser)
    parser.add_argument("--checkpoint", required=True, metavar="CKPT",
                        help="model checkpoint (e.g. models/deep_steering_sim.pt)")
    parser.add_argument("--predictor", choices=("streaming", "recompute", "conv-recompute"),
                        default="streaming",
                        help="streaming (cached ST-Conv slices, default), recompute (the whole "
                             "network over the last 15-frame clip per frame: the benchmark's "
                             "baseline) or conv-recompute (only the ST-Conv stack per frame)")
    parser.add_argument("--engine", choices=("auto", "onnx", "torch"), default="auto",
                        help="onnx: ONNX Runtime, no torch in the process (needs the .onnx "
                             "exported from this checkpoint beside it, or CKPT.onnx itself); "
                             "torch; auto (default): onnx when that export matches the "
                             "checkpoint's SHA-256 and --predictor streaming, else torch")
    parser.add_argument("--engage", choices=("manual", "auto", "off"), default="manual",
                        help=_ENGAGE_HELP)
    parser.add_argument("--out", metavar="DIR", help="run folder (default runs/<UTC>-<vehicle>)")
    parser.add_argument("--runs-dir", default="runs", metavar="DIR",
                        help="where new run folders go (default runs)")
    parser.add_argument("--duration", type=duration, metavar="S",
                        help="stop after S s (at most a day; omit it to run until Ctrl-C)")
    parser.add_argument("--safety", metavar="FILE", help="safety limits (default calib/safety.toml)")
    parser.add_argument("--camera-offset", type=_offset, metavar="S",
                        help=f"camera-to-CAN clock offset, within +-{MAX_CLOCK_OFFSET_S:g} s "
                             "(default calib/camera.toml's)")
    parser.add_argument("--max-gap", type=_max_gap, default=0.25, metavar="S",
                        help="reset the model after a gap in frames longer than this (0.25)")
    parser.add_argument("--max-late", type=_max_late, default=0.2, metavar="S",
                        help="drop a frame that is older than this when its state is aligned "
                             "(0.2; up to 10 s, for a CPU much slower than a car's, such as "
                             "the emulated vcan VM); the safety file's camera timeout still "
                             "applies")
    parser.add_argument("--fixed-phase", action="store_true",
                        help="keep the 50 Hz command grid at the phase it starts with (default: "
                             "phase-locked to the predictions, so a command goes out about 2 "
                             "ms after one; the period stays 20 ms either way)")
    parser.add_argument("--kernel-filters", action="store_true",
                        help="receive only the profile's messages (socketcan: in the kernel); "
                             "bus.log then holds only those")
    add_realtime_option(parser, RUNTIME_PRIORITY,
                        "above the plant, advisable on a busy machine")
    parser.add_argument("--threads", type=threads, default=1,
                        help="model threads, torch or ONNX Runtime (default 1)")
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..bus.spec import check_bus_options, parse_bus_spec
    from ..outputs import check_output_folder
    from ..runtime import RuntimeConfig, open_runtime

    # what can be refused without opening anything, before the model loads and the bus opens
    check_bus_options(parse_bus_spec(args.bus))
    if args.out:
        check_output_folder(args.out, option="--out")  # a run folder is never reused

    cfg = RuntimeConfig(bus=args.bus, camera=args.camera, checkpoint=args.checkpoint,
                        vehicle=args.vehicle, predictor=args.predictor, engine=args.engine,
                        engage=args.engage,
                        out=args.out, runs_dir=args.runs_dir, safety=args.safety,
                        camera_offset_s=args.camera_offset, kernel_filters=args.kernel_filters,
                        realtime=args.realtime, threads=args.threads, device=args.device,
                        max_gap_s=args.max_gap, max_late_s=args.max_late,
                        phase_lock=not args.fixed_phase,
                        command=tuple(sys.argv))
    runtime = open_runtime(cfg)
    previous = _install_signals(runtime, args.engage)
    try:
        runtime.start()
        freeze_startup_objects()  # no full collection walks the model and codecs mid-frame
        print(f"invehicle run: run folder {runtime.folder.root}; engage {args.engage}"
              + (" (SIGUSR1 or Enter engages, SIGUSR2 or Enter disengages)"
                 if args.engage == "manual" else ""), file=sys.stderr, flush=True)
        if args.engage == "manual" and sys.stdin is not None and sys.stdin.isatty():
            threading.Thread(target=_keyboard, args=(runtime,), daemon=True).start()
        runtime.wait(args.duration)
    finally:
        summary = runtime.stop()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    for line in report_lines(summary):
        print(line, file=sys.stderr)
    print(f"summary: {runtime.folder.summary_path}", file=sys.stderr)
    if runtime.failure is not None:  # the supervisor stopped the run (ENABLE=0 went out last)
        print(f"invehicle run: error: {runtime.failure}", file=sys.stderr)
        return 1
    return 0


def _install_signals(runtime, engage: str) -> dict:
    """Ctrl-C/SIGTERM stop (the main thread then shuts down in order); in manual mode
    SIGUSR1/SIGUSR2 are the engage and disengage buttons."""
    handlers = {signal.SIGINT: lambda *_: runtime.request_stop(),
                signal.SIGTERM: lambda *_: runtime.request_stop()}
    if engage == "manual":
        handlers[signal.SIGUSR1] = lambda *_: runtime.safety.request_engage()
        handlers[signal.SIGUSR2] = lambda *_: runtime.safety.request_disengage()
    return {signum: signal.signal(signum, handler) for signum, handler in handlers.items()}


def _keyboard(runtime) -> None:
    for _line in sys.stdin:
        if runtime.safety.state.value == "engaged":
            runtime.safety.request_disengage()
        else:
            runtime.safety.request_engage()


def report_lines(s: dict) -> list[str]:
    """A short human summary of a runtime summary dict (also used by the demo)."""
    lat = s.get("latency_ms", {}).get("total", {})
    frames = s.get("frames", {})
    faults = ", ".join(f"{k} {v}" for k, v in s.get("faults", {}).items()) or "none"
    lines = [
        f"ran {s.get('duration_s', 0):.1f} s, engaged {s.get('engaged_s', 0):.1f} s "
        f"({s.get('engaged_pct', 0):.1f}%), {s.get('transitions', 0)} state transitions; "
        f"faults/overrides: {faults}",
        f"frame-to-command latency p50 {_ms(lat.get('p50'))}, p99 {_ms(lat.get('p99'))} "
        f"({lat.get('n', 0)} frames); command jitter p99 {_ms(s.get('command_jitter_p99_ms'))}",
        f"frames received {frames.get('frames_received', 0)}, predictions "
        f"{frames.get('predictions', 0)}, dropped {s.get('frames_dropped', 0)}; "
        f"E2E rejections {s.get('e2e_rejections', 0)}",
    ]
    rmse = s.get("angle_vs_bus") or {}
    pred, cmd = rmse.get("prediction") or {}, rmse.get("command_engaged") or {}
    if pred.get("n"):
        lines.append(f"angle vs bus: prediction RMSE {pred['rmse_rad']:.4f} rad "
                     f"({pred['n']} frames), engaged command RMSE "
                     f"{_rad(cmd.get('rmse_rad'))} ({cmd.get('n', 0)} frames)")
    return lines


def _ms(value) -> str:
    return "n/a" if value is None else f"{value:.1f} ms"


def _rad(value) -> str:
    return "n/a" if value is None else f"{value:.4f} rad"
