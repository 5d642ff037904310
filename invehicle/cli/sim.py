"""``invehicle sim generate|run|controller``: the synthetic driving world.

* ``generate -o DRIVE --minutes M --seed S [--size WxH]``: a drive folder (drive.toml, can.log,
  frames/, pose.csv, contact_sheet.png, map.png); same seed, same bytes.
* ``run --bus SPEC --camera-out SPEC --seed S``: the car as a bus participant in real time
  (SteerReport1/VehicleVelocity out, SteerCmd in, frames on the camera stream, ground truth on
  --truth-out); a JSON report at the end or on Ctrl-C.
* ``controller --bus SPEC --truth SPEC --seed S [--mode reference|zigzag]``: steers the plant
  from ground truth over the bus, to prove the loop.
"""

from __future__ import annotations

import argparse
import json
import shlex
import signal
import sys
from pathlib import Path

from ..errors import ConfigError
from ..realtime import PLANT_PRIORITY, freeze_startup_objects, request_realtime
from ._common import (
    add_bus_option,
    add_force_option,
    add_realtime_option,
    duration,
    number,
    seed,
)

NAME = "sim"
# --minutes: a drive shorter than 0.02 min (1.2 s, 24 frames at 20 FPS) holds no 15-frame clip
MIN_MINUTES, MAX_MINUTES = 0.02, 600.0
DEFAULT_TRUTH_WAIT_S = 30.0  # sim controller: the plant may still be starting


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        NAME, help="synthetic driving world: generate drives, run the car on a bus",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="sim_command", metavar="SIMCOMMAND", required=True)
    _add_generate(sub)
    _add_run(sub)
    _add_controller(sub)
    _add_drive(sub)


def _size(text: str) -> tuple[int, int]:
    w, sep, h = text.lower().partition("x")
    try:
        width, height = int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, e.g. 640x480, got {text!r}") from None
    if not sep or not (16 <= width <= 4096 and 16 <= height <= 4096):
        raise argparse.ArgumentTypeError(f"size must be WxH with 16..4096 each, got {text!r}")
    return width, height


def _add_generate(sub) -> None:
    p = sub.add_parser("generate", help="write a synthetic drive (drive format)",
                       description="Simulate a human-driven drive and write it in the drive "
                                   "format: drive.toml, can.log (candump -L: SteerReport1 "
                                   "100 Hz, VehicleVelocity 50 Hz), frames/<capture_ns>.jpg at "
                                   "20 FPS, pose.csv (ground truth), contact_sheet.png, map.png.")
    p.add_argument("-o", "--output", required=True, metavar="DRIVE", help="new drive folder")
    p.add_argument("--minutes", type=number(lo=MIN_MINUTES, hi=MAX_MINUTES, unit="min"),
                   required=True, help=f"drive length, {MIN_MINUTES:g} (one clip) to "
                                       f"{MAX_MINUTES:g} minutes")
    p.add_argument("--seed", type=seed, required=True)
    p.add_argument("--size", type=_size, default=None, metavar="WxH",
                   help="camera resolution (default: calib/camera.toml's, 640x480)")
    p.add_argument("--jobs", type=number(lo=1, hi=64, integer=True), default=1, metavar="N",
                   help="render in N worker processes (output identical for any N)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.add_argument("--labels", choices=("expert",), action="append", default=None,
                   help="extra labels: expert = the reference controller's command at each "
                        "frame's capture time, beside the human's angle (DRIVE/expert.csv)")
    p.add_argument("--view-offset", type=number(lo=0.0, lo_open=True, unit="m"),
                   default=None, metavar="M",
                   help="recovery views: render from a camera wandering up to M m off the "
                        "car's path (smoothly, heading along it) and let the expert label "
                        "that pose; needs --labels expert (can.log and pose.csv unchanged)")
    p.set_defaults(func=_generate)


def _add_run(sub) -> None:
    p = sub.add_parser("run", help="run the car as a bus participant (real time)",
                       description="The plant: publishes SteerReport1/VehicleVelocity, follows "
                                   "valid SteerCmd frames as the kit would (CRC, rolling "
                                   "counter, 100 ms timeout), streams camera frames; the "
                                   "human takes over for 6 s when the car is >1 m off centre "
                                   "or commands time out (or on SIGUSR1: a driver override "
                                   "for fault tests). Writes a JSON report at the end.")
    add_bus_option(p, required=True)
    p.add_argument("--camera-out", metavar="SPEC", default=None,
                   help="camera stream to publish, e.g. zmq:tcp://127.0.0.1:5560 "
                        "(omit: no rendering)")
    p.add_argument("--truth-out", metavar="SPEC", default=None,
                   help="ground-truth stream for the reference controller, e.g. "
                        "zmq:tcp://127.0.0.1:5561")
    p.add_argument("--seed", type=seed, required=True)
    p.add_argument("--duration", type=duration, default=3600.0, metavar="S",
                   help="stop after S seconds (default 3600, at most a day; Ctrl-C/SIGTERM "
                        "stops earlier)")
    p.add_argument("--size", type=_size, default=None, metavar="WxH")
    # invehicle.sim.plant.CAMERA_FPS, spelled out: the parser must not import the simulator
    p.add_argument("--camera-fps", type=int, choices=(20, 10, 5), default=20, metavar="FPS",
                   help="camera frames per second, one of 20 (default: the rate the models "
                        "were trained on), 10, 5: for a CPU that cannot render and infer at "
                        "20 FPS, such as the emulated vcan VM; the kit's checks do not change")
    p.add_argument("--report", default="sim_report.json", metavar="FILE",
                   help="JSON report (default sim_report.json)")
    p.add_argument("--bus-log", default=None, metavar="FILE",
                   help="candump -L of the traffic seen and sent (default: beside the report)")
    add_force_option(p, "an existing --report or --bus-log file")
    _add_realtime(p)
    p.set_defaults(func=_run)


def _add_controller(sub) -> None:
    p = sub.add_parser("controller", help="steer the plant from ground truth over the bus",
                       description="Reference controller (pure pursuit on the lane centre, "
                                   "from the plant's ground truth and the road rebuilt from "
                                   "the seed) sending SteerCmd at 50 Hz; --mode zigzag weaves.")
    add_bus_option(p, required=True)
    p.add_argument("--truth", required=True, metavar="SPEC", help="the plant's --truth-out")
    p.add_argument("--seed", type=seed, required=True)
    p.add_argument("--mode", choices=("reference", "zigzag"), default="reference")
    p.add_argument("--rate", type=number(lo=1.0, hi=200.0, unit="Hz"), default=50.0,
                   metavar="HZ", help="command rate, 1 to 200 Hz (default 50)")
    p.add_argument("--duration", type=duration, default=3600.0, metavar="S",
                   help="stop after S seconds (default 3600, at most a day)")
    p.add_argument("--truth-wait", type=duration, default=DEFAULT_TRUTH_WAIT_S, metavar="S",
                   help="give up when no ground truth arrives within S seconds (default "
                        f"{DEFAULT_TRUTH_WAIT_S:g}): no plant is publishing on --truth")
    _add_realtime(p)
    p.set_defaults(func=_controller)


def _add_realtime(p) -> None:
    add_realtime_option(p, PLANT_PRIORITY, "as control loops on a car run; advisable on a "
                                           "busy machine")


def _maybe_realtime(args: argparse.Namespace) -> str:
    return request_realtime(PLANT_PRIORITY) if args.realtime else "normal"


def _calib(size):
    from ..camera.calib import load_camera_calib

    calib = load_camera_calib()
    return calib.scaled(*size) if size else calib


def _generate(args: argparse.Namespace) -> int:
    from ..outputs import check_output_folder
    from ..sim.generate import generate_drive

    check_output_folder(args.output, option="--output")
    command = "invehicle " + shlex.join(sys.argv[1:])
    result = generate_drive(args.output, minutes=args.minutes, seed=args.seed,
                            calib=_calib(args.size), jobs=args.jobs, progress=not args.quiet,
                            command=command, labels=tuple(dict.fromkeys(args.labels or ())),
                            view_offset_m=args.view_offset)
    print(f"{result.root}: {result.frames} frames, {result.can_frames} CAN frames, "
          f"{result.sim_seconds:.0f} s of drive in {result.wall_seconds:.1f} s "
          f"({result.frames_per_s:.0f} frames/s, {result.realtime_ratio:.1f}x real time)",
          file=sys.stderr)
    return 0


def _stop_on_signals(target) -> None:
    def handler(signum, frame):  # noqa: ARG001 - signal handler signature
        target.stop()
    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def _run(args: argparse.Namespace) -> int:
    from ..bus.spec import check_bus_options, open_bus, parse_bus_spec
    from ..camera.stream import FramePublisher
    from ..outputs import check_output
    from ..sim.plant import Plant, PlantConfig
    from ..sim.truth import TruthPublisher

    calib = _calib(args.size)
    report = Path(args.report)
    bus_log = Path(args.bus_log) if args.bus_log else report.with_suffix(".can.log")
    check_output(report, option="--report", force=args.force)
    check_output(bus_log, option="--bus-log", inputs=[report], force=args.force)
    check_bus_options(parse_bus_spec(args.bus))
    cfg = PlantConfig(seed=args.seed, duration_s=args.duration, calib=calib, bus_log=bus_log,
                      report=report, scheduling=_maybe_realtime(args),
                      camera_fps=args.camera_fps)
    camera = truth = bus = None
    try:
        camera = FramePublisher(args.camera_out, quality=calib.jpeg_quality) \
            if args.camera_out else None
        truth = TruthPublisher(args.truth_out) if args.truth_out else None
        bus = open_bus(args.bus)
        plant = Plant(cfg, bus, camera=camera, truth=truth)
        _stop_on_signals(plant)
        signal.signal(signal.SIGUSR1, lambda *_: plant.request_takeover())  # fault tests
        freeze_startup_objects()  # no full collection walks the world mid-frame
        summary = plant.run()
    finally:
        for closable in (camera, truth):
            if closable is not None:
                closable.close()
        if bus is not None:
            bus.shutdown()
    print(json.dumps({k: summary[k] for k in ("distance_m", "time_s", "interventions",
                                               "autonomy_pct", "bad_crc", "bad_rc",
                                               "timeouts")}), file=sys.stderr)
    print(f"report: {report}; bus log: {bus_log}", file=sys.stderr)
    return 0


def _controller(args: argparse.Namespace) -> int:
    from ..bus.spec import open_bus
    from ..sim.controller import Controller, ControllerConfig
    from ..sim.truth import TruthSubscriber

    cfg = ControllerConfig(seed=args.seed, mode=args.mode, rate_hz=args.rate,
                           duration_s=args.duration)
    scheduling = _maybe_realtime(args)
    truth = TruthSubscriber(args.truth)
    bus = None
    try:
        bus = open_bus(args.bus)
        controller = _Stopper(Controller(cfg, bus, truth))
        _stop_on_signals(controller)
        _wait_for_truth(truth, args.truth, args.truth_wait, controller)
        summary = controller.target.run()
    finally:
        truth.close()
        if bus is not None:
            bus.shutdown()
    print(json.dumps({**summary, "scheduling": scheduling}), file=sys.stderr)
    if not summary.get("truth_records") and not controller.requested:
        raise ConfigError(f"--truth {args.truth}: no ground truth arrived; nothing was steered")
    return 0


class _Stopper:
    """Remembers that a stop was asked for (a signal), and passes it on to ``target``."""

    def __init__(self, target) -> None:
        self.target = target
        self.requested = False

    def stop(self) -> None:
        self.requested = True
        self.target.stop()


def _wait_for_truth(truth, spec: str, wait_s: float, controller) -> None:
    """Block until the plant's ground truth flows (a record is read and dropped: the
    controller takes the next one), or refuse: steering from nothing for an hour, then
    exiting 0, would hide a wrong --truth endpoint."""
    import time

    end = time.monotonic() + wait_s
    while not controller.requested:
        left = end - time.monotonic()
        if left <= 0:
            raise ConfigError(f"--truth {spec}: no ground truth within {wait_s:g} s (is "
                              "'invehicle sim run --truth-out' publishing there?)")
        if truth.read(timeout=min(left, 0.2)) is not None:
            return


# -- sim drive: the lock-step closed-loop evaluator (invehicle/sim/lockstep.py) -------------
DRIVE_SIZE = (320, 240)  # the demo's camera size (invehicle demo runs the plant at 320x240)
# spelled out, not imported: building the parser must not import the runtime (start-up time);
# the handler checks them against invehicle.sim.controller.MODES and runtime.predictor.PREDICTORS
_DRIVE_CONTROLLERS = ("reference", "zigzag")
_DRIVE_PREDICTORS = ("streaming", "recompute", "conv-recompute")


def _add_drive(sub) -> None:
    p = sub.add_parser(
        "drive", help="closed loop in one process, in simulated time (lock-step evaluator)",
        description="Drive the simulated car with a model (or a reference controller) through "
                    "the runtime's own decision path (Kalman state, alignment, predictor, "
                    "safety and limits, SteerCmd through the kit's rules) tick by tick in "
                    "simulated time, as fast as the CPU allows, deterministic for a seed. "
                    "Scores like the bus loop: interventions (1 m off centre or a kit "
                    "timeout: 6 s human takeover), autonomy, lateral offset, km per "
                    "intervention. Prints one table; -o writes results.json.")
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint", metavar="CKPT", help="the model that drives")
    who.add_argument("--controller", choices=_DRIVE_CONTROLLERS,
                     help="drive with the reference controller (pure pursuit on ground truth) "
                          "or its zig-zag, through the same runtime path: no model needed")
    p.add_argument("--seeds", default="1000", metavar="LIST",
                   help="seeds, e.g. 1000-1019 or 1000,1003 (default 1000)")
    p.add_argument("--duration", type=duration, default=60.0, metavar="S",
                   help="simulated seconds per seed (default 60)")
    p.add_argument("--jobs", type=number(lo=1, hi=64, integer=True), default=1, metavar="N",
                   help="seeds in N worker processes (results identical for any N)")
    p.add_argument("-o", "--out", metavar="DIR", default=None,
                   help="write DIR/results.json (and, with --plots, DIR/seed_S/); DIR must be "
                        "new or empty unless --force")
    add_force_option(p, "the files in an existing non-empty -o DIR")
    p.add_argument("--plots", action="store_true",
                   help="with -o: road.png and angles.png per seed, and the runtime's run "
                        "folder they are drawn from (DIR/seed_S/run)")
    p.add_argument("--record", metavar="DIR", default=None,
                   help="record what was driven as drive folders DIR/seed_S (frames, can.log, "
                        "pose.csv, expert.csv labels), for DAgger; DIR must be new or empty")
    p.add_argument("--beta", type=number(lo=0.0, hi=1.0), default=0.0, metavar="P",
                   help="with --checkpoint: in each --beta-window the expert's command "
                        "replaces the model's with probability P (seeded; DAgger's mixing)")
    p.add_argument("--beta-window", type=number(lo=0.05, hi=3600.0, unit="s"), default=1.0,
                   metavar="S", help="length of the windows --beta draws for (default 1 s)")
    p.add_argument("--model-latency", type=number(lo=0.0, hi=45.0, unit="ms"), default=0.0,
                   metavar="MS", help="capture to prediction on the board (default 0: the next "
                                      "command tick carries it, the runtime's typical case)")
    p.add_argument("--predictor", choices=_DRIVE_PREDICTORS, default="streaming",
                   help="how the model is stepped, as for invehicle run (default streaming)")
    p.add_argument("--size", type=_size, default=DRIVE_SIZE, metavar="WxH",
                   help="camera resolution (default 320x240, the demo's)")
    p.add_argument("--safety", metavar="FILE", default=None,
                   help="safety limits (default calib/safety.toml; auto-engage always)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=_drive)


def _drive(args: argparse.Namespace) -> int:
    from ..control.limits import load_safety_config
    from ..outputs import check_output_folder
    from ..sim.lockstep import LockstepConfig
    from ..sim.sweep import aggregate, parse_seeds, run_seeds, table_lines

    seeds = parse_seeds(args.seeds)
    out = Path(args.out) if args.out else None
    if args.plots and out is None:
        raise ConfigError("--plots needs -o DIR (the figures are written there)")
    if out is not None:
        if out.exists() and not out.is_dir():
            raise ConfigError(f"-o {out}: exists and is not a folder")
        if not args.force:
            check_output_folder(out, option="-o")
    record = Path(args.record) if args.record else None
    if record is not None:
        check_output_folder(record, option="--record")
        if out is not None and record.resolve() == out.resolve():
            raise ConfigError(f"--record {record}: must not be the -o folder")
    load_safety_config(args.safety, auto_engage=True)  # a bad file fails before any work
    base = LockstepConfig(seed=seeds[0], duration_s=args.duration, checkpoint=args.checkpoint,
                          controller=args.controller, predictor=args.predictor,
                          size=tuple(args.size), model_latency_s=args.model_latency / 1e3,
                          beta=args.beta, beta_window_s=args.beta_window, safety=args.safety,
                          command="invehicle " + shlex.join(sys.argv[1:]))
    base.check()
    if args.checkpoint is not None:
        from ..runtime.predictor import load_predictor

        load_predictor(args.checkpoint, args.predictor)  # a bad checkpoint: one line, now
    who = args.controller or args.checkpoint
    print(f"invehicle sim drive: {len(seeds)} seed{'s' * (len(seeds) != 1)} x "
          f"{args.duration:g} s, {who}, lock-step in simulated time, {args.jobs} job"
          f"{'s' * (args.jobs != 1)}", file=sys.stderr, flush=True)
    runs = run_seeds(base, seeds, jobs=args.jobs, out=out, plots=args.plots, record=record,
                     progress=not args.quiet)
    agg = aggregate(runs)
    for line in table_lines(runs, agg):
        print(line)
    if out is not None:
        import dataclasses

        from ..runtime.runfolder import write_json_atomic

        out.mkdir(parents=True, exist_ok=True)
        config = {k: v for k, v in dataclasses.asdict(base).items()
                  if k not in ("seed", "record", "run_folder")}
        write_json_atomic(out / "results.json", {
            "command": base.command, "seeds": seeds, "config": config, "aggregate": agg,
            "runs": runs})
        print(f"results: {out / 'results.json'}", file=sys.stderr)
    if record is not None:
        print(f"recorded drives: {record}/seed_<S> (expert labels in expert.csv)",
              file=sys.stderr)
    return 0
