"""Frame-to-command latency of the runtime, streaming model vs full-clip recomputation.

A replayed drive (``invehicle replay DRIVE``: CAN and frames re-timed to now, as a live car)
feeds ``invehicle run --engage auto`` in another process, over udp_multicast (or --bus),
with a bus recorder (``invehicle record``) as a third process. Each round replays the same
drive once per predictor, interleaved (streaming, recompute, streaming, ...), so both see the
same machine load. Figures, per predictor, over every commanded frame of every round:

* latency: a frame's capture time to the send time of the first SteerCmd carrying its
  prediction (the runtime's frames.csv ``lat_total_ms``), p50/p99; ``to prediction``: capture
  to the prediction (the same without the wait for the commander's 20 ms grid);
* model step p50/p99 (``lat_model_ms``);
* command-period jitter p99: |interval between consecutive SteerCmd frames on the bus - 20
  ms|, from the recorder's kernel receive times;
* bus delivery: the recorder's receive time minus the runtime's send time for the same frame.

Replayed frames are published at their capture time, so camera-side delay (exposure,
readout, encoding; the simulated plant's render) is not in these figures; the demo's and the
HIL tests' closed-loop figures include it.

    .venv/bin/python tools/bench/runtime.py [--drive DIR] [--rounds N] [--json]
"""

from __future__ import annotations

import argparse
import datetime
import json
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
from machine import describe_machine

from invehicle.bus.logio import LogReader
from invehicle.bus.spec import private_udp_spec
from invehicle.paths import project_root
from invehicle.runtime.report import read_table

PREDICTORS = ("streaming", "recompute")
TARGET_P99_MS = 50.0  # one frame period at 20 FPS
CMD_ID = 0x210




def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "invehicle.cli", *args]


def _bus() -> str:
    return private_udp_spec()


def _wait_line(log: Path, text: str, proc: subprocess.Popen, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while text not in log.read_text(errors="replace"):
        if proc.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"runtime did not start:\n{log.read_text()[-2000:]}")
        time.sleep(0.1)


def one_run(drive: Path, predictor: str, checkpoint: Path, tmp: Path, realtime: bool,
            bus: str | None) -> Path:
    """Replay ``drive`` once into a runtime using ``predictor``; returns its run folder."""
    bus = bus or _bus()
    tag = f"{predictor}-{uuid.uuid4().hex[:6]}"
    run_dir, rec, camera = tmp / f"run-{tag}", tmp / f"rec-{tag}.log", f"zmq:ipc://{tmp}/{tag}.sock"
    logs = {name: open(tmp / f"{name}-{tag}.txt", "w") for name in ("rec", "run", "replay")}
    procs = []
    try:
        procs.append(subprocess.Popen(_cli("record", "--bus", bus, "-o", str(rec)),
                                      stdout=logs["rec"], stderr=subprocess.STDOUT))
        runtime = subprocess.Popen(_cli("run", "--bus", bus, "--camera", camera, "--checkpoint",
                                        str(checkpoint), "--predictor", predictor, "--engage",
                                        "auto", "--out", str(run_dir),
                                        *(["--realtime"] if realtime else [])),
                                   stdout=logs["run"], stderr=subprocess.STDOUT)
        procs.append(runtime)
        _wait_line(tmp / f"run-{tag}.txt", "run folder", runtime, 120)
        time.sleep(1.0)  # the recorder and the runtime's subscriber are connected
        subprocess.run(_cli("replay", str(drive), "--bus", bus, "--camera-out", camera, "-q",
                            *(["--realtime"] if realtime else [])),
                       stdout=logs["replay"], stderr=subprocess.STDOUT, check=True, timeout=900)
        time.sleep(0.3)
        for proc in reversed(procs):
            proc.send_signal(signal.SIGINT)
            proc.wait(120)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        for fh in logs.values():
            fh.close()
    (run_dir / "recorder.log").write_bytes(rec.read_bytes())
    return run_dir


def measure(run_dirs: list[Path]) -> dict:
    total, to_pred, model, jitter, delivery, lateness = [], [], [], [], [], []
    for run_dir in run_dirs:
        frames = read_table(run_dir / "frames.csv")
        done = np.isfinite(frames["lat_total_ms"])
        total += list(frames["lat_total_ms"][done])
        to_pred += list(frames["lat_to_prediction_ms"][done])
        model += list(frames["lat_model_ms"][np.isfinite(frames["lat_model_ms"])])
        cmds = read_table(run_dir / "commands.csv")
        lateness += list(cmds["lateness_ms"][np.isfinite(cmds["lateness_ms"])])
        bus_t, bus_data = _commands_on_bus(run_dir / "recorder.log")
        jitter += list(np.abs(np.diff(bus_t) * 1e3 - 20.0))
        delivery += _delivery(run_dir / "bus.log", bus_t, bus_data)
    return {"frames": len(total), "latency_p50_ms": _p(total, 50),
            "latency_p99_ms": _p(total, 99), "latency_max_ms": _p(total, 100),
            "to_prediction_p99_ms": _p(to_pred, 99), "model_step_p50_ms": _p(model, 50),
            "model_step_p99_ms": _p(model, 99), "command_jitter_p99_ms": _p(jitter, 99),
            "tick_lateness_p99_ms": _p(lateness, 99), "bus_delivery_p50_ms": _p(delivery, 50),
            "bus_delivery_p99_ms": _p(delivery, 99)}


def _p(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 2) if values else None


def _commands_on_bus(path: Path) -> tuple[np.ndarray, list[bytes]]:
    msgs = [m for m in LogReader(path) if m.arbitration_id == CMD_ID]
    return np.array([m.timestamp for m in msgs]), [bytes(m.data) for m in msgs]


def _delivery(our_log: Path, bus_t: np.ndarray, bus_data: list[bytes]) -> list[float]:
    """Recorder receive time - runtime send time, matching frames by content in order."""
    sent = [(m.timestamp, bytes(m.data)) for m in LogReader(our_log)
            if m.arbitration_id == CMD_ID and not m.is_rx]
    out, j = [], 0
    for t_sent, data in sent:
        while j < len(bus_data) and (bus_data[j] != data or bus_t[j] < t_sent - 0.001):
            j += 1
        if j < len(bus_data):
            out.append((bus_t[j] - t_sent) * 1e3)
            j += 1
    return out


def _drive(args, tmp: Path) -> Path:
    if args.drive:
        return Path(args.drive)
    drive = tmp / "drive"
    subprocess.run(_cli("sim", "generate", "-o", str(drive), "--minutes", str(args.minutes),
                        "--seed", str(args.seed), "--size", "320x240", "-q"), check=True)
    return drive


def _machine_with_torch() -> str:
    import torch

    return describe_machine(f"torch {torch.__version__}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", default=str(project_root() / "models" /
                                                    "deep_steering_sim.pt"))
    parser.add_argument("--drive", help="drive folder to replay (default: generate one)")
    parser.add_argument("--minutes", type=float, default=1 / 3, help="generated drive length")
    parser.add_argument("--seed", type=int, default=1300, help="generated drive's seed")
    parser.add_argument("--rounds", type=int, default=3,
                        help="replays per predictor (each starts at a new phase between the "
                             "camera and the 20 ms command grid)")
    parser.add_argument("--bus", help="bus spec (default: a udp_multicast group per run)")
    parser.add_argument("--no-realtime", action="store_true",
                        help="run the runtime without --realtime")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    if not Path(args.checkpoint).is_file():
        raise SystemExit(f"{args.checkpoint}: checkpoint not found (--checkpoint CKPT)")
    with tempfile.TemporaryDirectory(prefix="bench-runtime-") as name:
        tmp = Path(name)
        drive = _drive(args, tmp)
        runs: dict[str, list[Path]] = {p: [] for p in PREDICTORS}
        for _ in range(args.rounds):
            for predictor in PREDICTORS:
                runs[predictor].append(one_run(drive, predictor, Path(args.checkpoint), tmp,
                                               not args.no_realtime, args.bus))
        results = {p: measure(dirs) for p, dirs in runs.items()}
    report(results, args)
    return 0


def report(results: dict, args) -> None:
    rows = (("frames", "frames"), ("latency p50 (ms)", "latency_p50_ms"),
            ("latency p99 (ms)", "latency_p99_ms"), ("latency max (ms)", "latency_max_ms"),
            ("capture -> prediction p99 (ms)", "to_prediction_p99_ms"),
            ("model step p50 (ms)", "model_step_p50_ms"),
            ("model step p99 (ms)", "model_step_p99_ms"),
            ("command-period jitter p99 (ms)", "command_jitter_p99_ms"),
            ("commander tick lateness p99 (ms)", "tick_lateness_p99_ms"),
            ("bus delivery p50 / p99 (ms)", None))
    print(f"runtime latency, {args.rounds} round(s) per predictor, "
          f"{'SCHED_RR' if not args.no_realtime else 'normal priority'}")
    print(f"{'':34} {'streaming':>12} {'recompute':>12}")
    for label, key in rows:
        if key is None:
            cells = [f"{r['bus_delivery_p50_ms']} / {r['bus_delivery_p99_ms']}"
                     for r in results.values()]
        else:
            cells = [str(r[key]) for r in results.values()]
        print(f"{label:34} {cells[0]:>12} {cells[1]:>12}")
    stream = results["streaming"]
    summary = {"machine": _machine_with_torch(), "date": datetime.date.today().isoformat(),
               "checkpoint": args.checkpoint, "rounds": args.rounds,
               "latency_p50_ms": stream["latency_p50_ms"],
               "latency_p99_ms": stream["latency_p99_ms"],
               "command_jitter_p99_ms": stream["command_jitter_p99_ms"],
               "target_p99_ms": TARGET_P99_MS,
               "meets_target": (stream["latency_p99_ms"] or 1e9) < TARGET_P99_MS, **results}
    print(f"streaming p99 {stream['latency_p99_ms']} ms vs target {TARGET_P99_MS:g} ms; "
          f"{summary['machine']}; {summary['date']}")
    if args.json:
        print(json.dumps(summary))


if __name__ == "__main__":
    sys.exit(main())
