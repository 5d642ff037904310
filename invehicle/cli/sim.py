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
from ..realtime import PLANT_PRIORITY, request_realtime
from ._common import add_bus_option, add_realtime_option, positive_float

NAME = "sim"


def add_subparser(subparsers) -> None:
    parser = subparsers.add_parser(
        NAME, help="synthetic driving world: generate drives, run the car on a bus",
        description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="sim_command", metavar="SIMCOMMAND", required=True)
    _add_generate(sub)
    _add_run(sub)
    _add_controller(sub)


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer seed, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"seed must be >= 0, got {text!r}")
    return value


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
    p.add_argument("--minutes", type=positive_float, required=True, help="drive length")
    p.add_argument("--seed", type=_seed, required=True)
    p.add_argument("--size", type=_size, default=None, metavar="WxH",
                   help="camera resolution (default: calib/camera.toml's, 640x480)")
    p.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="render in N worker processes (output identical for any N)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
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
    p.add_argument("--seed", type=_seed, required=True)
    p.add_argument("--duration", type=positive_float, default=3600.0, metavar="S",
                   help="stop after S seconds (default 3600; Ctrl-C/SIGTERM stops earlier)")
    p.add_argument("--size", type=_size, default=None, metavar="WxH")
    p.add_argument("--report", default="sim_report.json", metavar="FILE",
                   help="JSON report (default sim_report.json)")
    p.add_argument("--bus-log", default=None, metavar="FILE",
                   help="candump -L of the traffic seen and sent (default: beside the report)")
    _add_realtime(p)
    p.set_defaults(func=_run)


def _add_controller(sub) -> None:
    p = sub.add_parser("controller", help="steer the plant from ground truth over the bus",
                       description="Reference controller (pure pursuit on the lane centre, "
                                   "from the plant's ground truth and the road rebuilt from "
                                   "the seed) sending SteerCmd at 50 Hz; --mode zigzag weaves.")
    add_bus_option(p, required=True)
    p.add_argument("--truth", required=True, metavar="SPEC", help="the plant's --truth-out")
    p.add_argument("--seed", type=_seed, required=True)
    p.add_argument("--mode", choices=("reference", "zigzag"), default="reference")
    p.add_argument("--rate", type=positive_float, default=50.0, metavar="HZ")
    p.add_argument("--duration", type=positive_float, default=3600.0, metavar="S")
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
    from ..sim.generate import generate_drive

    if args.jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {args.jobs}")
    command = "invehicle " + shlex.join(sys.argv[1:])
    result = generate_drive(args.output, minutes=args.minutes, seed=args.seed,
                            calib=_calib(args.size), jobs=args.jobs, progress=not args.quiet,
                            command=command)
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
    from ..bus.spec import open_bus
    from ..camera.stream import FramePublisher
    from ..sim.plant import Plant, PlantConfig
    from ..sim.truth import TruthPublisher

    calib = _calib(args.size)
    report = Path(args.report)
    bus_log = Path(args.bus_log) if args.bus_log else report.with_suffix(".can.log")
    cfg = PlantConfig(seed=args.seed, duration_s=args.duration, calib=calib, bus_log=bus_log,
                      report=report, scheduling=_maybe_realtime(args))
    camera = truth = bus = None
    try:
        camera = FramePublisher(args.camera_out, quality=calib.jpeg_quality) \
            if args.camera_out else None
        truth = TruthPublisher(args.truth_out) if args.truth_out else None
        bus = open_bus(args.bus)
        plant = Plant(cfg, bus, camera=camera, truth=truth)
        _stop_on_signals(plant)
        signal.signal(signal.SIGUSR1, lambda *_: plant.request_takeover())  # fault tests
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
        controller = Controller(cfg, bus, truth)
        _stop_on_signals(controller)
        summary = controller.run()
    finally:
        truth.close()
        if bus is not None:
            bus.shutdown()
    print(json.dumps({**summary, "scheduling": scheduling}), file=sys.stderr)
    return 0
