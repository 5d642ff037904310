"""Synthetic-world speed: rendered frames per second against real time (20 FPS), and the
throughput of ``invehicle sim generate``.

Pins itself to one core, simulates a drive (the human driving, traffic on) and keeps its
20 FPS camera states in ``--chunks`` runs of consecutive frames spread over the drive (20 s
apart, so forest, open fields, suburbs, tunnels and changing light are all in the sample),
then times, per resolution:

* render: :meth:`Renderer.render` of every state (the figure issue 14's targets are about:
  >= 10x real time at 640x480 and >= 20x at 320x240, i.e. <= 5.0 and <= 2.5 ms per frame;
  the table says whether each is met);
* JPEG: ``cv2.imencode`` at the calibrated quality of the same frames (reported separately);
* generate: a whole short ``sim generate`` (world at 100 Hz, CAN encoding and logging, render,
  JPEG, files, pose.csv, contact sheet and map) at 640x480.

Times are CPU seconds of this process (``time.process_time``) on the pinned core, so another
job sharing the machine does not make the renderer look slower than it is; wall-clock figures
are printed beside them. The baseline is real time: 20 frames per second of drive.

``--baseline-package NAME`` also times another copy of the renderer on the same states in
the same run (interleaved in turns of 20 frames, so both see the same load: this machine's
speed swings by half within seconds) and checks that every frame is byte-identical; the
speed-up is their ratio. The table gives the median pass and the fastest and slowest. The copy is the old code unpacked beside the
installed package, e.g.::

    mkdir -p /tmp/ref && git archive HEAD invehicle | tar -x -C /tmp/ref
    mv /tmp/ref/invehicle /tmp/ref/invehicle_ref
    PYTHONPATH=/tmp/ref .venv/bin/python tools/bench/sim.py --baseline-package invehicle_ref

    .venv/bin/python tools/bench/sim.py [--frames N] [--seed S] [--generate-s S] [--json]
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from machine import describe_machine, emit, pin_one_core

from invehicle.camera.calib import load_camera_calib
from invehicle.sim.generate import generate_drive
from invehicle.sim.render import Renderer
from invehicle.sim.world import SIM_DT, World

REALTIME_FPS = 20.0
SIZES = ((640, 480), (320, 240))
# issue 14's targets for the renderer alone on one core: times real time, per size
TARGETS = {"640x480": 10.0, "320x240": 20.0}
GAP_S = 20.0  # drive between two chunks of kept frames


def _states(seed: int, frames: int, chunks: int):
    """``frames`` camera states at 20 FPS of a human-driven drive, in ``chunks`` runs of
    consecutive frames (caches such as the sky panorama then behave as in a drive)."""
    chunks = max(1, min(chunks, frames))
    per = [frames // chunks + (i < frames % chunks) for i in range(chunks)]
    world = World(seed, sum(per) / REALTIME_FPS + chunks * GAP_S + 5.0)
    every = int(round(1.0 / REALTIME_FPS / SIM_DT))
    out, index = [], 0
    for n in per:
        for _ in range(int(GAP_S / SIM_DT)):
            world.step()
        for k in range(n * every):
            world.step()
            if k % every == 0:
                out.append(world.frame_state(index))
                index += 1
    return world, out


def _time(fn, items, repeats: int) -> tuple[float, float, float, float]:
    """(median CPU s, median wall s, fastest and slowest pass's CPU s) per item over
    ``repeats`` passes."""
    return _time_many([fn], items, repeats)[0]


CHUNK = 20  # items per turn when several functions are timed together


def _time_many(fns, items, repeats: int) -> list[tuple[float, float, float, float]]:
    """:func:`_time` for several functions, interleaved by turns of :data:`CHUNK` items
    (the order of the functions rotating from turn to turn): this machine's speed swings by
    half within seconds, and whole passes one after the other would see different speeds,
    where turns a few tens of milliseconds long see the same."""
    cpu: list[list[float]] = [[] for _ in fns]
    wall: list[list[float]] = [[] for _ in fns]
    for rep in range(repeats):
        c_tot, w_tot = [0.0] * len(fns), [0.0] * len(fns)
        for turn, at in enumerate(range(0, len(items), CHUNK)):
            chunk = items[at:at + CHUNK]
            first = (turn + rep) % len(fns)
            for k in list(range(first, len(fns))) + list(range(first)):
                c0, w0 = time.process_time(), time.perf_counter()
                for item in chunk:
                    fns[k](item)
                c_tot[k] += time.process_time() - c0
                w_tot[k] += time.perf_counter() - w0
        for k in range(len(fns)):
            cpu[k].append(c_tot[k] / len(items))
            wall[k].append(w_tot[k] / len(items))
    return [(statistics.median(c), statistics.median(w), min(c), max(c))
            for c, w in zip(cpu, wall, strict=True)]


def measure(seed: int, frames: int, repeats: int, generate_s: float, chunks: int,
            baseline: str | None = None) -> dict:
    pinned = pin_one_core()
    load0 = os.getloadavg()[0]
    cv2.setNumThreads(1)
    world, states = _states(seed, frames, chunks)
    base = load_camera_calib()
    old_cls = importlib.import_module(f"{baseline}.sim.render").Renderer if baseline else None
    rows = {}
    for w, h in SIZES:
        calib = base.scaled(w, h)
        renderer = Renderer(world.scene, calib)
        renderer.render(states[0])  # warm caches (panorama, haze) as a running drive has them
        images = [renderer.render(s) for s in states]
        fns = [renderer.render]
        if old_cls is not None:
            old = old_cls(world.scene, calib)
            old.render(states[0])
            same = all(np.array_equal(old.render(s), im) for s, im in zip(states, images,
                                                                         strict=True))
            fns.append(old.render)
        timed = _time_many(fns, states, repeats)
        r_cpu, r_wall, r_fast, r_slow = timed[0]
        params = [cv2.IMWRITE_JPEG_QUALITY, calib.jpeg_quality]
        j_cpu, j_wall, _, _ = _time(lambda im, p=params: cv2.imencode(".jpg", im, p), images,
                                    repeats)
        rows[f"{w}x{h}"] = row = {
            "render_ms_cpu": r_cpu * 1e3, "render_ms_wall": r_wall * 1e3,
            "render_ms_cpu_passes": [r_fast * 1e3, r_slow * 1e3],
            "render_fps_cpu": 1.0 / r_cpu, "render_fps_wall": 1.0 / r_wall,
            "jpeg_ms_cpu": j_cpu * 1e3, "jpeg_ms_wall": j_wall * 1e3,
            "realtime_ratio": 1.0 / r_cpu / REALTIME_FPS,
            "realtime_ratio_wall": 1.0 / r_wall / REALTIME_FPS,
            "realtime_ratio_with_jpeg": 1.0 / (r_cpu + j_cpu) / REALTIME_FPS,
            "target_ratio": TARGETS[f"{w}x{h}"],
            "target_ms_cpu": 1e3 / (TARGETS[f"{w}x{h}"] * REALTIME_FPS),
            "target_met": 1.0 / r_cpu / REALTIME_FPS >= TARGETS[f"{w}x{h}"],
        }
        if old_cls is not None:
            b_cpu = timed[1][0]
            row.update({"baseline_render_ms_cpu": b_cpu * 1e3,
                        "baseline_realtime_ratio": 1.0 / b_cpu / REALTIME_FPS,
                        "speedup_vs_baseline": b_cpu / r_cpu, "identical_to_baseline": same})
    gen = _generate(seed, generate_s, base)
    return {
        "machine": describe_machine(f"OpenCV {cv2.__version__}"), "cpu": pinned, "date": datetime.date.today().isoformat(),
        # other work on the machine slows even CPU-time figures (shared caches and cores)
        "loadavg_1min": [round(load0, 2), round(os.getloadavg()[0], 2)],
        "seed": seed, "frames": frames, "chunks": chunks, "repeats": repeats,
        "baseline_fps": REALTIME_FPS, "baseline_package": baseline,
        "rows": rows, "generate": gen,
        "realtime_ratio_640x480": rows["640x480"]["realtime_ratio"],
        "realtime_ratio_320x240": rows["320x240"]["realtime_ratio"],
        "generate_fps_640x480": gen["fps_cpu"],
        "generate_minutes10_640x480_s": 12000.0 / gen["fps_cpu"],
    }


def _generate(seed: int, seconds: float, calib) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-sim-") as tmp:
        c0, w0 = time.process_time(), time.perf_counter()
        result = generate_drive(Path(tmp) / "drive", minutes=seconds / 60.0, seed=seed,
                                calib=calib, progress=False, command="tools/bench/sim.py")
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    return {"sim_s": seconds, "frames": result.frames, "cpu_s": cpu, "wall_s": wall,
            "fps_cpu": result.frames / cpu, "fps_wall": result.frames / wall,
            "realtime_ratio_cpu": seconds / cpu}


def table(r: dict) -> str:
    lines = [f"synthetic world, seed {r['seed']}, {r['frames']} frames in {r['chunks']} runs "
             f"over the drive, x {r['repeats']} repeats, {r['cpu']}; baseline = real time, "
             f"{r['baseline_fps']:.0f} FPS",
             f"machine: {r['machine']}; {r['date']}"
             + (f"; load average {r['loadavg_1min'][0]:.2f} -> {r['loadavg_1min'][1]:.2f}"
                if "loadavg_1min" in r else ""),
             f"{'size':<9} {'render ms':>10} {'render fps':>11} {'x real time':>12} "
             f"{'jpeg ms':>8} {'x incl jpeg':>12} {'(wall fps)':>11}", "-" * 79]
    for size, row in r["rows"].items():
        lines.append(f"{size:<9} {row['render_ms_cpu']:>10.2f} {row['render_fps_cpu']:>11.0f} "
                     f"{row['realtime_ratio']:>11.1f}x {row['jpeg_ms_cpu']:>8.2f} "
                     f"{row['realtime_ratio_with_jpeg']:>11.1f}x {row['render_fps_wall']:>11.0f}")
    if r.get("baseline_package"):
        lines += ["-" * 79, f"against {r['baseline_package']} (same states, same run):"]
        for size, row in r["rows"].items():
            lines.append(f"{size:<9} {row['baseline_render_ms_cpu']:>10.2f} ms "
                         f"({row['baseline_realtime_ratio']:.1f}x real time) -> "
                         f"{row['render_ms_cpu']:.2f} ms: {row['speedup_vs_baseline']:.2f}x "
                         f"faster; byte-identical: {row['identical_to_baseline']}")
    lines += ["-" * 79, "render ms per frame, fastest and slowest of the passes (the machine's "
              "speed swings):"]
    for size, row in r["rows"].items():
        if "render_ms_cpu_passes" in row:
            fast, slow = row["render_ms_cpu_passes"]
            lines.append(f"{size:<9} {fast:.2f} .. {slow:.2f} ms "
                         f"({1e3 / fast / r['baseline_fps']:.1f}x .. "
                         f"{1e3 / slow / r['baseline_fps']:.1f}x real time)")
    lines += ["-" * 79, "targets (render alone, CPU time, one core; median pass):"]
    for size, row in r["rows"].items():
        if "target_ratio" in row:
            verdict = "met" if row["target_met"] else (
                f"NOT met: {row['render_ms_cpu'] / row['target_ms_cpu']:.2f}x too slow")
            lines.append(f"{size:<9} >= {row['target_ratio']:.0f}x real time "
                         f"(<= {row['target_ms_cpu']:.2f} ms/frame): "
                         f"{row['realtime_ratio']:.1f}x, {verdict}")
    g = r["generate"]
    lines += ["-" * 79,
              f"sim generate 640x480, {g['sim_s']:.0f} s of drive: {g['frames']} frames in "
              f"{g['cpu_s']:.1f} CPU s ({g['wall_s']:.1f} s wall) = {g['fps_cpu']:.0f} frames/s, "
              f"{g['realtime_ratio_cpu']:.1f}x real time",
              f"-> --minutes 10 at 640x480: about {r['generate_minutes10_640x480_s'] / 60:.1f} "
              f"min on one core"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=400, help="camera frames per size")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--chunks", type=int, default=8,
                        help="runs of consecutive frames, 20 s of drive apart")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--generate-s", type=float, default=30.0,
                        help="seconds of drive for the generate figure")
    parser.add_argument("--baseline-package", metavar="NAME",
                        help="also time this copy of the package's renderer (old code)")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    parser.add_argument("--out", type=Path, help="also write the JSON result here")
    args = parser.parse_args(argv)
    if args.frames < 1 or args.repeats < 1 or args.chunks < 1 or args.generate_s <= 0:
        parser.error("--frames, --chunks, --repeats and --generate-s must be positive")
    result = measure(args.seed, args.frames, args.repeats, args.generate_s, args.chunks,
                     args.baseline_package)
    return emit(table(result), result, args.out, args.json)


if __name__ == "__main__":
    sys.exit(main())
