"""CPU per CAN frame of the runtime's reader side: what the Notifier thread does for each frame.

Every SteerReport1 (100 Hz) and VehicleVelocity (50 Hz) the runtime receives is validated (CRC,
counter), decoded, turned into fields, and moves the Kalman filter forward by its own ``dt``
before the field is measured; the input board notes it. That chain runs on one thread holding
the GIL, 150 times a second, beside the camera, model and commander threads, and in the
emulated vcan guest it decides whether the reader keeps up with the bus at all.

The frames are the plant's own (``Plant.tick`` on a python-can virtual bus, simulated time, a
human driving), fed in process to a real :class:`~invehicle.runtime.pipeline.Runtime`'s reader
with the callbacks ``Runtime.start`` subscribes. Measured in CPU time on one pinned core, per
frame, median of ``--passes`` interleaved passes, against a baseline in the same run: the
Kalman transition built as before commit e035ee8, through filterpy's
``Q_continuous_white_noise`` and scipy's ``block_diag`` (the estimator's numbers are the same
bit for bit either way). The commander's tick (safety step, encode, send on the virtual bus) is
timed the same way, for scale.

    .venv/bin/python tools/bench/reader.py [--seconds S] [--passes N] [--json]
"""

from __future__ import annotations

import argparse
import datetime
import json
import statistics
import tempfile
import time
from pathlib import Path

import can
import numpy as np
from machine import describe_machine, pin_one_core

from invehicle.camera.calib import load_camera_calib
from invehicle.control.limits import load_safety_config
from invehicle.control.safety import Safety
from invehicle.runtime.pipeline import Runtime
from invehicle.runtime.runfolder import RunFolder
from invehicle.sim.plant import Plant, PlantConfig
from invehicle.sim.report import RunLog
from invehicle.sim.world import SIM_DT
from invehicle.vehicle.profile import load_profile
from invehicle.vehicle.state import StateEstimator


def plant_frames(seconds: float, seed: int = 7) -> list[can.Message]:
    """What the plant sends in ``seconds`` of simulated driving (no camera)."""
    tx = can.Bus(interface="virtual", channel="bench-reader", receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel="bench-reader")
    try:
        plant = Plant(PlantConfig(seed=seed, duration_s=seconds + 1,
                                  calib=load_camera_calib()), tx)
        runlog = RunLog(started=0.0)
        for k in range(int(seconds / SIM_DT)):
            plant.tick(k, k * SIM_DT, runlog)
        frames = []
        while (msg := rx.recv(timeout=0.0)) is not None:
            frames.append(msg)
    finally:
        tx.shutdown()
        rx.shutdown()
    return frames


def _filterpy_transition(self: StateEstimator, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The transition as it was built before: filterpy's Q blocks through scipy's block_diag."""
    from filterpy.common import Q_continuous_white_noise
    from scipy.linalg import block_diag

    f = np.eye(5)
    f[0, 1] = f[2, 3] = dt
    q = block_diag(Q_continuous_white_noise(2, dt, self.params.angle_psd),
                   Q_continuous_white_noise(2, dt, self.params.speed_psd),
                   [[self.params.torque_psd * dt]])
    return f, q


class _NoCamera:
    def read(self, timeout: float | None = None) -> None:  # noqa: ARG002 - CameraSource
        return None

    def close(self) -> None:
        """Nothing to close."""


class _NoModel:
    receptive_frames = 1

    def step(self, *args) -> None:
        return None

    def reset(self) -> None:
        """Nothing to reset."""


def _runtime(baseline: bool) -> tuple[Runtime, can.BusABC]:
    profile = load_profile("dbw")
    bus = can.Bus(interface="virtual", channel=f"bench-reader-cmd-{baseline}")
    folder = RunFolder(Path(tempfile.mkdtemp(prefix="bench-reader-")) / "run", channel="can0")
    estimator = StateEstimator(profile)
    if baseline:
        estimator.transition = _filterpy_transition.__get__(estimator)
    runtime = Runtime(profile, bus, _NoCamera(), _NoModel(),
                      Safety(load_safety_config(None), profile.override_torque), folder,
                      estimator=estimator)
    runtime.reader.subscribe_fields(runtime._on_field)  # what Runtime.start subscribes
    runtime.reader.subscribe(runtime.e2e.on_verdict)
    return runtime, bus


def one_pass(frames: list[can.Message], baseline: bool) -> dict[str, float]:
    """CPU us per frame of the reader chain, and per commander tick, with a fresh runtime."""
    runtime, bus = _runtime(baseline)
    base = time.time() - frames[-1].timestamp - 1.0  # the frames end a second ago
    stamped = [can.Message(timestamp=base + m.timestamp, arbitration_id=m.arbitration_id,
                           is_extended_id=m.is_extended_id, data=m.data) for m in frames]
    try:
        t0 = time.process_time()
        for msg in stamped:
            runtime.reader.on_message_received(msg)
        reader_us = (time.process_time() - t0) / len(stamped) * 1e6
        health = runtime.reader.health()
        assert health.accepted == len(stamped), health.as_dict()  # every frame, none rejected
        ticks = 500
        t0 = time.process_time()
        for _ in range(ticks):
            runtime.commander.tick(0.0)
        tick_us = (time.process_time() - t0) / ticks * 1e6
    finally:
        bus.shutdown()
    return {"reader_us": reader_us, "tick_us": tick_us}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=40.0, help="simulated driving (40)")
    parser.add_argument("--passes", type=int, default=5, help="interleaved passes (5)")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    core = pin_one_core()
    frames = plant_frames(args.seconds)
    runs: dict[str, list[dict]] = {"now": [], "filterpy Q (before)": []}
    for _ in range(args.passes):
        for name in runs:
            runs[name].append(one_pass(frames, baseline=name != "now"))
    table = {name: {key: statistics.median(r[key] for r in rs) for key in rs[0]}
             for name, rs in runs.items()}
    now, before = table["now"], table["filterpy Q (before)"]
    print(f"{describe_machine()}; {core}; {datetime.date.today()}")
    print(f"{len(frames)} plant frames ({args.seconds:g} s of driving), median of "
          f"{args.passes} interleaved passes, CPU time")
    print("| | reader chain per CAN frame | share of a core at 150 frames/s | commander tick |")
    print("|---|---:|---:|---:|")
    for name, row in table.items():
        print(f"| {name} | {row['reader_us']:.0f} us | {row['reader_us'] * 150 / 1e4:.1f}% | "
              f"{row['tick_us']:.0f} us |")
    print(f"reader chain: {before['reader_us'] / now['reader_us']:.2f}x cheaper than before")
    if args.json:
        print(json.dumps({"machine": describe_machine(), "date": str(datetime.date.today()),
                          "frames": len(frames), "passes": args.passes, "table": table,
                          "ratio": before["reader_us"] / now["reader_us"]}))


if __name__ == "__main__":
    main()
