"""Frame-to-command latency of the runtime: ONNX Runtime vs torch streaming, early ticks vs
commands on the grid only, the commander's phase lock vs a fixed phase, and the full-clip
recomputation baseline.

A replayed drive (``invehicle replay DRIVE``: CAN and frames re-timed to now, as a live car)
feeds ``invehicle run --engage auto`` in another process, over udp_multicast (or --bus),
with a bus recorder (``invehicle record``) as a third process. Each round replays the same
drive once per configuration, interleaved, so all see the same machine load:

* ``onnx``: ``--engine onnx`` (no torch in the process), phase-locked commands, a fresh
  prediction bringing its tick forward by up to half a period, and a tick that finds nothing
  fresh held up to half a period for a prediction the camera's rhythm says is due (the
  defaults);
* ``onnx-nohold``: ``onnx`` without the holds (``hold_ms = 0``; early ticks alone, the
  defaults until 2026-12-25): the lock puts the two frames of each pair on the two edges of
  the window, and the frames' jitter makes one of them wait;
* ``onnx-grid``: ``onnx`` with every command on the grid (a copy of calib/safety.toml with
  ``early_ms = 0``): of each pair of frames one waits about 10 ms more for its tick, as
  before early ticks;
* ``torch``: ``--engine torch``, the torch streaming predictor, the defaults;
* ``torch-fixed``: the same with ``--fixed-phase`` and ``early_ms = 0`` (the grid keeps its
  phase at start: the command waits 0-20 ms for its tick, as before the lock);
* ``recompute``: torch, the whole network over the last 15-frame clip per frame;
* ``onnx-10ms``: ``onnx`` with SteerCmd every 10 ms (100 Hz, openpilot's control rate) instead
  of the DBC's 20 ms: a copy of calib/safety.toml with ``period_ms = 10``. Frames come every
  50 ms, which 10 ms divides, so the phase lock can put a tick just after every prediction;
  on the 20 ms grid alone (``onnx-grid``) one prediction of each pair waits 10 ms more, and
  early ticks take most of that off (docs/runtime.md).

Figures, per configuration, over every commanded frame of every round:

* latency: a frame's capture time to the send time of the first SteerCmd carrying its
  prediction (the runtime's frames.csv ``lat_total_ms``), p50/p99; ``to prediction``: capture
  to the prediction (the same without the wait for the commander's 20 ms grid);
* model step p50/p99 (``lat_model_ms``);
* command-period jitter p99: |interval between consecutive SteerCmd frames on the bus - the
  run's command period (its run.toml)|, from the recorder's kernel receive times, and the
  shortest and longest of those intervals: early ticks make them 10-30 ms by design (every
  20 ms period still carries one command), so there the commander's own tick lateness (how
  late each tick went out after it was due) is the scheduling jitter;
* bus delivery: the recorder's receive time minus the runtime's send time for the same frame;
* per stage, p50/p99 (frames.csv): receive (capture -> the runtime has the frame), align,
  queue, model, tick wait; and "runtime share": receipt to command (align + queue + model +
  tick wait);
* the runtime process: start-up (process start -> "run folder" printed, model loaded and
  warmed up) and resident memory (VmRSS at the end of the replay, VmHWM the peak), split
  into anonymous memory (RssAnon: the process's own heap, arenas, buffers) and file-backed
  pages (RssFile: the mapped code of Python, numpy, OpenCV, onnxruntime...). The file-backed
  part depends on how the kernel's page cache holds those libraries, not on the runtime: on
  Linux 6.18, libraries freshly written by ``pip install`` sit in large folios that are mapped
  whole, about 40 MB more RSS for the same process than once they have been read back from
  disk (docs/runtime.md); RssAnon does not move.

Replayed frames are published at their capture time, so camera-side delay (exposure,
readout, encoding; the simulated plant's render) is not in these figures; the demo's and the
HIL tests' closed-loop figures include it.

    .venv/bin/python tools/bench/runtime.py [--drive DIR] [--rounds N] [--json]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
import uuid
from pathlib import Path

import numpy as np
from machine import describe_machine

from invehicle.bus.logio import LogReader
from invehicle.bus.spec import private_udp_spec
from invehicle.control.limits import load_safety_config
from invehicle.paths import calib_dir, project_root
from invehicle.runtime.report import read_table

CONFIGS = {  # label: invehicle run options ({safety_...}: a safety file the bench writes)
    "onnx": ("--engine", "onnx"),
    "onnx-nohold": ("--engine", "onnx", "--safety", "{safety_nohold}"),
    "onnx-grid": ("--engine", "onnx", "--safety", "{safety_grid}"),
    "torch": ("--engine", "torch"),
    "torch-fixed": ("--engine", "torch", "--fixed-phase", "--safety", "{safety_grid}"),
    "recompute": ("--engine", "torch", "--predictor", "recompute"),
    "onnx-10ms": ("--engine", "onnx", "--safety", "{safety_10ms}"),
}
SAFETY_VARIANTS = {"{safety_grid}": {"early_ms": 0}, "{safety_nohold}": {"hold_ms": 0},
                   "{safety_10ms}": {"period_ms": 10}}
STAGES = ("receive", "align", "queue", "model", "tick")
TARGET_P99_MS = 50.0  # one frame period at 20 FPS
# issue 14's targets on this 2-core machine: capture to command, and receipt to command
TARGETS_P99_MS = {"latency": 25.0, "share": 8.0}
TARGET_RSS_MB = 150.0  # the ONNX runtime process
CMD_ID = 0x210




def safety_variant(tmp: Path, name: str, period_ms: int | None = None,
                   early_ms: int | None = None, hold_ms: int | None = None) -> Path:
    """calib/safety.toml with only ``[command] period_ms``, ``early_ms`` and/or ``hold_ms``
    changed, checked by the loader; written to ``tmp/safety-NAME.toml``."""
    text = (calib_dir() / "safety.toml").read_text(encoding="utf-8")
    pattern = r"(?m)^period_ms\s*=\s*\d+"
    line = re.search(pattern, text)
    if line is None or len(re.findall(pattern, text)) != 1:
        raise SystemExit(f"{calib_dir() / 'safety.toml'}: expected one period_ms line")
    new = line.group(0) if period_ms is None else f"period_ms = {period_ms}"
    if early_ms is not None:
        new += f"\nearly_ms = {early_ms}"
    if hold_ms is not None:
        new += f"\nhold_ms = {hold_ms}"
    path = tmp / f"safety-{name}.toml"
    path.write_text(re.sub(pattern, new, text), encoding="utf-8")
    cfg = load_safety_config(path)
    if (period_ms is not None and round(cfg.command_period_s * 1e3) != period_ms) or \
            (early_ms is not None and round(cfg.early_s * 1e3) != early_ms) or \
            (hold_ms is not None and round(cfg.hold_s * 1e3) != hold_ms):
        raise SystemExit(f"{path}: period_ms = {period_ms}, early_ms = {early_ms}, "
                         f"hold_ms = {hold_ms} did not take")
    return path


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


def _memory_kb(pid: int) -> dict[str, int]:
    out = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM", "RssAnon", "RssFile"):
                out[key] = int(value.split()[0])
    except OSError:
        pass
    return out


def one_run(drive: Path, config: str, checkpoint: Path, tmp: Path, realtime: bool,
            bus: str | None) -> Path:
    """Replay ``drive`` once into a runtime run with ``config``; returns its run folder."""
    bus = bus or _bus()
    tag = f"{config}-{uuid.uuid4().hex[:6]}"
    run_dir, rec, camera = tmp / f"run-{tag}", tmp / f"rec-{tag}.log", f"zmq:ipc://{tmp}/{tag}.sock"
    logs = {name: open(tmp / f"{name}-{tag}.txt", "w") for name in ("rec", "run", "replay")}
    procs = []
    try:
        procs.append(subprocess.Popen(_cli("record", "--bus", bus, "-o", str(rec)),
                                      stdout=logs["rec"], stderr=subprocess.STDOUT))
        started = time.perf_counter()
        options = list(CONFIGS[config])
        for i, option in enumerate(options):  # written once per bench, beside the runs
            if option in SAFETY_VARIANTS:
                safety = tmp / f"safety-{option.strip('{}')}.toml"
                if not safety.is_file():
                    safety = safety_variant(tmp, option.strip("{}"), **SAFETY_VARIANTS[option])
                options[i] = str(safety)
        runtime = subprocess.Popen(_cli("run", "--bus", bus, "--camera", camera, "--checkpoint",
                                        str(checkpoint), *options, "--engage",
                                        "auto", "--out", str(run_dir),
                                        *(["--realtime"] if realtime else [])),
                                   stdout=logs["run"], stderr=subprocess.STDOUT)
        procs.append(runtime)
        _wait_line(tmp / f"run-{tag}.txt", "run folder", runtime, 600)
        startup = time.perf_counter() - started
        time.sleep(1.0)  # the recorder and the runtime's subscriber are connected
        subprocess.run(_cli("replay", str(drive), "--bus", bus, "--camera-out", camera, "-q",
                            *(["--realtime"] if realtime else [])),
                       stdout=logs["replay"], stderr=subprocess.STDOUT, check=True, timeout=900)
        time.sleep(0.3)
        memory = _memory_kb(runtime.pid)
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
    (run_dir / "process.json").write_text(json.dumps({"startup_s": startup, **memory}))
    return run_dir


def measure(run_dirs: list[Path]) -> dict:
    total, to_pred, model, jitter, delivery, lateness = [], [], [], [], [], []
    intervals: list[float] = []
    stages: dict[str, list[float]] = {k: [] for k in (*STAGES, "share")}
    procs = []
    for run_dir in run_dirs:
        frames = read_table(run_dir / "frames.csv")
        done = np.isfinite(frames["lat_total_ms"])
        total += list(frames["lat_total_ms"][done])
        share = np.zeros(int(done.sum()))
        for stage in STAGES:
            values = frames[f"lat_{stage}_ms"][done]
            stages[stage] += list(values[np.isfinite(values)])
            if stage != "receive":
                share += np.nan_to_num(values)
        stages["share"] += list(share)
        procs.append(json.loads((run_dir / "process.json").read_text()))
        to_pred += list(frames["lat_to_prediction_ms"][done])
        model += list(frames["lat_model_ms"][np.isfinite(frames["lat_model_ms"])])
        cmds = read_table(run_dir / "commands.csv")
        lateness += list(cmds["lateness_ms"][np.isfinite(cmds["lateness_ms"])])
        bus_t, bus_data = _commands_on_bus(run_dir / "recorder.log")
        intervals += list(np.diff(bus_t) * 1e3)
        jitter += list(np.abs(np.diff(bus_t) * 1e3 - _period_ms(run_dir)))
        delivery += _delivery(run_dir / "bus.log", bus_t, bus_data)
    return {"frames": len(total), "latency_p50_ms": _p(total, 50),
            "latency_p99_ms": _p(total, 99), "latency_max_ms": _p(total, 100),
            "to_prediction_p99_ms": _p(to_pred, 99), "model_step_p50_ms": _p(model, 50),
            "model_step_p99_ms": _p(model, 99), "command_jitter_p99_ms": _p(jitter, 99),
            "command_interval_min_ms": _p(intervals, 0),
            "command_interval_max_ms": _p(intervals, 100),
            "tick_lateness_p99_ms": _p(lateness, 99), "bus_delivery_p50_ms": _p(delivery, 50),
            "bus_delivery_p99_ms": _p(delivery, 99),
            "stages": {k: {"p50_ms": _p(v, 50), "p99_ms": _p(v, 99)} for k, v in stages.items()},
            "startup_s": round(float(np.median([p["startup_s"] for p in procs])), 2),
            "rss_mb": _mb([p.get("VmRSS") for p in procs]),
            "rss_peak_mb": _mb([p.get("VmHWM") for p in procs]),
            "rss_anon_mb": _mb([p.get("RssAnon") for p in procs]),
            "rss_file_mb": _mb([p.get("RssFile") for p in procs])}


_PROBE = r"""
import sys, time
t = time.perf_counter()
if sys.argv[3] == "stats":  # as before invehicle.vehicle.kalman deferred it: the baseline
    import filterpy.stats
from invehicle.runtime.build import open_runtime  # what invehicle run imports
from invehicle.runtime.predictor import load_predictor
import numpy as np
p = load_predictor(sys.argv[1], engine=sys.argv[2])
for _ in range(10):
    p.step(np.zeros((240, 320, 3), np.uint8), (10.0, 0.0, 0.0))
status = {k: int(v.split()[0]) for k, _, v in
          (line.partition(":") for line in open("/proc/self/status"))
          if k in ("VmRSS", "VmHWM", "RssAnon", "RssFile")}
print(time.perf_counter() - t, status["VmRSS"], status["VmHWM"], int("torch" in sys.modules),
      status["RssAnon"], status["RssFile"])
"""


def startup_probe(checkpoint: str, rounds: int = 3) -> dict:
    """Start-up (imports + model load + 10 steps) and RSS of the model side of ``invehicle
    run`` per engine, in fresh processes, alternated ``rounds`` times. ``onnx+stats``: the ONNX
    path with filterpy.stats (and so scipy.stats) imported first, as every runtime process did
    before :mod:`invehicle.vehicle.kalman` deferred it: what that saves, in the same run."""
    got: dict[str, list[list[float]]] = {"onnx": [], "onnx+stats": [], "torch": []}
    for _ in range(rounds):
        for config in got:
            engine, _, stats = config.partition("+")
            out = subprocess.run([sys.executable, "-c", _PROBE, checkpoint, engine, stats or "-"],
                                 capture_output=True, text=True, check=True, timeout=600)
            got[config].append([float(v) for v in out.stdout.split()])
    return {engine: {"startup_s": round(float(np.median([r[0] for r in rows])), 2),
                     "rss_mb": round(float(np.median([r[1] for r in rows])) / 1024, 1),
                     "rss_peak_mb": round(float(np.median([r[2] for r in rows])) / 1024, 1),
                     "rss_anon_mb": round(float(np.median([r[4] for r in rows])) / 1024, 1),
                     "rss_file_mb": round(float(np.median([r[5] for r in rows])) / 1024, 1),
                     "torch_imported": bool(rows[0][3])} for engine, rows in got.items()}


def _period_ms(run_dir: Path) -> float:
    """The command period the run used (its run.toml), what the jitter is measured against."""
    info = tomllib.loads((run_dir / "run.toml").read_text(encoding="utf-8"))
    return float(info["safety"]["command_period_s"]) * 1e3


def page_cache_probe(checkpoint: str) -> dict:
    """The ONNX probe with the page cache as found, then after the installed libraries (every
    shared object under this Python's prefix) were dropped from it (``POSIX_FADV_DONTNEED``:
    read-only, clean pages only, so they are read back from disk on the next start). What it
    shows: how much of the runtime's RSS is the page cache's layout of the libraries, not the
    runtime (module docstring). Right after ``make venv`` the first row is the fresh-install
    layout."""
    def probe() -> list[float]:
        out = subprocess.run([sys.executable, "-c", _PROBE, checkpoint, "onnx", "-"],
                             capture_output=True, text=True, check=True, timeout=600)
        return [float(v) for v in out.stdout.split()]

    found = probe()
    dropped = 0
    for lib in Path(sys.prefix).resolve().rglob("*.so*"):
        if not lib.is_file():
            continue
        fd = os.open(lib, os.O_RDONLY)
        try:
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
            dropped += 1
        finally:
            os.close(fd)
    reread = probe()
    return {"as_found": _rss_row(found), "reread": _rss_row(reread),
            "libraries_dropped": dropped}


def _rss_row(probe: list[float]) -> dict[str, float]:
    """A probe's memory figures (kB in its output) in MB."""
    return {"rss_mb": round(probe[1] / 1024, 1), "rss_anon_mb": round(probe[4] / 1024, 1),
            "rss_file_mb": round(probe[5] / 1024, 1)}


def _mb(values: list[int | None]) -> float | None:
    kb = [v for v in values if v]
    return round(float(np.median(kb)) / 1024.0, 1) if kb else None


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
    parser.add_argument("--configs", default=",".join(CONFIGS),
                        help=f"which runtimes, in order (default {','.join(CONFIGS)}; onnx "
                             "needs CKPT.onnx: python tools/export_models.py)")
    parser.add_argument("--no-realtime", action="store_true",
                        help="run the runtime without --realtime")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    args = parser.parse_args()
    if not Path(args.checkpoint).is_file():
        raise SystemExit(f"{args.checkpoint}: checkpoint not found (--checkpoint CKPT)")
    with tempfile.TemporaryDirectory(prefix="bench-runtime-") as name:
        tmp = Path(name)
        drive = _drive(args, tmp)
        configs = [c for c in args.configs.split(",") if c]
        unknown = set(configs) - set(CONFIGS)
        if unknown:
            raise SystemExit(f"--configs: unknown {', '.join(sorted(unknown))}")
        runs: dict[str, list[Path]] = {c: [] for c in configs}
        for _ in range(args.rounds):
            for config in configs:
                runs[config].append(one_run(drive, config, Path(args.checkpoint), tmp,
                                            not args.no_realtime, args.bus))
        results = {p: measure(dirs) for p, dirs in runs.items()}
    probe = startup_probe(args.checkpoint) if "onnx" in results else None
    if probe is not None:
        probe["page_cache"] = page_cache_probe(args.checkpoint)
    report(results, args, probe)
    return 0


def report(results: dict, args, probe: dict | None = None) -> None:
    rows = (("frames", "frames"), ("latency p50 (ms)", "latency_p50_ms"),
            ("latency p99 (ms)", "latency_p99_ms"), ("latency max (ms)", "latency_max_ms"),
            ("capture -> prediction p99 (ms)", "to_prediction_p99_ms"),
            ("model step p50 (ms)", "model_step_p50_ms"),
            ("model step p99 (ms)", "model_step_p99_ms"),
            ("command-period jitter p99 (ms)", "command_jitter_p99_ms"),
            ("SteerCmd interval min (ms)", "command_interval_min_ms"),
            ("SteerCmd interval max (ms)", "command_interval_max_ms"),
            ("commander tick lateness p99 (ms)", "tick_lateness_p99_ms"),
            ("bus delivery p50 / p99 (ms)", None))
    names = list(results)
    print(f"runtime latency, {args.rounds} round(s) per configuration, "
          f"{'SCHED_RR' if not args.no_realtime else 'normal priority'}")
    print(f"{'':36}" + "".join(f"{n:>14}" for n in names))
    for label, key in rows:
        if key is None:
            cells = [f"{r['bus_delivery_p50_ms']} / {r['bus_delivery_p99_ms']}"
                     for r in results.values()]
        else:
            cells = [str(r[key]) for r in results.values()]
        print(f"{label:36}" + "".join(f"{c:>14}" for c in cells))
    for stage in (*STAGES, "share"):
        label = "runtime share (receipt -> cmd)" if stage == "share" else f"stage {stage}"
        cells = [f"{r['stages'][stage]['p50_ms']} / {r['stages'][stage]['p99_ms']}"
                 for r in results.values()]
        print(f"{label + ' p50/p99 (ms)':36}" + "".join(f"{c:>14}" for c in cells))
    for label, key in (("start-up (s)", "startup_s"), ("RSS at end (MB)", "rss_mb"),
                       ("  of it anonymous (MB)", "rss_anon_mb"),
                       ("  of it file-backed (MB)", "rss_file_mb"),
                       ("RSS peak (MB)", "rss_peak_mb")):
        print(f"{label:36}" + "".join(f"{str(r[key]):>14}" for r in results.values()))
    targets = {}
    for name, r in results.items():
        got = {"latency": r["latency_p99_ms"], "share": r["stages"]["share"]["p99_ms"]}
        targets[name] = {k: got[k] is not None and got[k] < v for k, v in TARGETS_P99_MS.items()}
        print(f"{name}: capture -> command p99 {got['latency']} ms (target < "
              f"{TARGETS_P99_MS['latency']:g}: {'met' if targets[name]['latency'] else 'NOT met'}), "
              f"runtime share p99 {got['share']} ms (target < {TARGETS_P99_MS['share']:g}: "
              f"{'met' if targets[name]['share'] else 'NOT met'})")
    for name, r in results.items():
        if name.startswith("onnx") and r["rss_mb"] is not None:
            print(f"{name}: RSS at the end {r['rss_mb']} MB (target < {TARGET_RSS_MB:g}: "
                  f"{'met' if r['rss_mb'] < TARGET_RSS_MB else 'NOT met'}; anonymous "
                  f"{r['rss_anon_mb']}, file-backed {r['rss_file_mb']})")
    summary = {"machine": describe_machine(), "date": datetime.date.today().isoformat(),
               "checkpoint": args.checkpoint, "rounds": args.rounds,
               "target_p99_ms": TARGET_P99_MS, "targets_p99_ms": TARGETS_P99_MS,
               "targets_met": targets, **results}
    base = results.get("torch")
    if base:
        for name, r in results.items():
            if name == "torch":
                continue
            summary[f"{name}_vs_torch"] = {
                "latency_p99_ratio": _ratio(r["latency_p99_ms"], base["latency_p99_ms"]),
                "model_step_p50_ratio": _ratio(r["model_step_p50_ms"], base["model_step_p50_ms"]),
                "rss_saved_mb": _diff(base["rss_mb"], r["rss_mb"]),
                "startup_saved_s": _diff(base["startup_s"], r["startup_s"])}
            v = summary[f"{name}_vs_torch"]
            print(f"{name} vs torch: latency p99 x{v['latency_p99_ratio']}, model step p50 "
                  f"x{v['model_step_p50_ratio']}, RSS {v['rss_saved_mb']} MB less, start-up "
                  f"{v['startup_saved_s']} s less")
    if probe:
        summary["startup_probe"] = probe
        o, t, s = probe["onnx"], probe["torch"], probe["onnx+stats"]
        print(f"model side of invehicle run in a fresh process (imports, load, 10 steps; median "
              f"of 3): onnx {o['startup_s']} s, {o['rss_mb']} MB RSS ({o['rss_anon_mb']} "
              f"anonymous, {o['rss_file_mb']} file-backed), torch imported: "
              f"{o['torch_imported']}; torch {t['startup_s']} s, {t['rss_mb']} MB RSS -> "
              f"{t['rss_mb'] - o['rss_mb']:.0f} MB and {t['startup_s'] - o['startup_s']:.1f} s "
              f"saved; onnx with scipy.stats imported (as before it was deferred) "
              f"{s['startup_s']} s, {s['rss_mb']} MB RSS -> {s['rss_mb'] - o['rss_mb']:.0f} MB "
              f"and {s['startup_s'] - o['startup_s']:.1f} s saved by deferring it")
        pc = probe["page_cache"]
        print(f"the same onnx probe, page cache as found: {pc['as_found']['rss_mb']} MB RSS "
              f"({pc['as_found']['rss_file_mb']} file-backed); after dropping "
              f"{pc['libraries_dropped']} libraries from it: {pc['reread']['rss_mb']} MB "
              f"({pc['reread']['rss_file_mb']} file-backed)")
    print(f"{summary['machine']}; {summary['date']}")
    if args.json:
        print(json.dumps(summary))


def _ratio(a, b):
    return round(a / b, 2) if a and b else None


def _diff(a, b):
    return round(a - b, 1) if a is not None and b is not None else None


if __name__ == "__main__":
    sys.exit(main())
