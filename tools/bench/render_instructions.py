"""Instructions per rendered frame, counted by valgrind: the renderer's cost free of the
machine's load and of its speed swings.

On this project's machine the CPU time of the same 400 frames moves by half from one pass to
the next, seconds apart (tools/bench/sim.py prints the fastest and slowest pass), so a change
of a few percent cannot be told from the swing in time. An instruction count can: it is the
same from run to run (the hash seed fixed, address-space randomisation off where ``setarch``
can). It is not time (OpenCV's vectorised loops do many instructions per cycle, Python's
dispatch few), so it says which way a change goes and by how much in work, not in
milliseconds.

For each size it runs valgrind's cachegrind (no cache simulation) on a child Python that
renders ``--frames`` of the bench's camera states (every k-th of tools/bench/sim.py's 400,
so the whole drive is sampled) and on one that renders none with the same set-up; their
difference per frame is the figure. ``--baseline-package NAME`` counts another copy of the
renderer too (the old code unpacked beside the package, as for tools/bench/sim.py) on the
same states, and the ratio::

    mkdir -p /tmp/ref && git archive HEAD invehicle | tar -x -C /tmp/ref
    mv /tmp/ref/invehicle /tmp/ref/invehicle_ref
    PYTHONPATH=/tmp/ref .venv/bin/python tools/bench/render_instructions.py \\
        --baseline-package invehicle_ref

    .venv/bin/python tools/bench/render_instructions.py [--frames N] [--sizes WxH,...] [--json]
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import os
import pickle
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from machine import describe_machine, emit

BENCH_FRAMES = 400  # tools/bench/sim.py's default states: 400 frames in 8 runs
_REFS = re.compile(r"I\s+refs:\s+([\d,]+)")


def _child(package: str, width: int, height: int, states_path: str, count: int,
           step: int) -> None:
    """Render ``count`` of the pickled states (every ``step``-th) with ``package``."""
    import cv2

    from invehicle.camera.calib import load_camera_calib

    cv2.setNumThreads(1)
    scene, states = pickle.loads(Path(states_path).read_bytes())
    renderer_cls = importlib.import_module(f"{package}.sim.render").Renderer
    renderer = renderer_cls(scene, load_camera_calib().scaled(width, height))
    renderer.render(states[0])  # warm caches (panorama, haze), as the time bench does
    for state in states[::step][:count]:
        renderer.render(state)


def _count(package: str, size: tuple[int, int], states: Path, count: int, step: int) -> int:
    """Instructions of one child run (valgrind's total for the whole process)."""
    cmd = ["valgrind", "--tool=cachegrind", "--cache-sim=no",
           "--cachegrind-out-file=/dev/null", sys.executable, str(Path(__file__).resolve()),
           "--child", package, f"{size[0]}x{size[1]}", str(states), str(count), str(step)]
    if shutil.which("setarch"):
        cmd = ["setarch", os.uname().machine, "-R"] + cmd
    env = dict(os.environ, PYTHONHASHSEED="0", OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=3600)
    found = _REFS.search(done.stderr)
    if done.returncode != 0 or found is None:
        tail = done.stderr.strip().splitlines()[-1:] or ["no output"]
        raise RuntimeError(f"valgrind run of {package} at {size[0]}x{size[1]} failed: "
                           f"{tail[0]}")
    return int(found.group(1).replace(",", ""))


def measure(frames: int, seed: int, sizes: list[tuple[int, int]],
            baseline: str | None) -> dict:
    from sim import _states

    step = max(1, BENCH_FRAMES // frames)
    world, states = _states(seed, BENCH_FRAMES, 8)
    packages = ["invehicle"] + ([baseline] if baseline else [])
    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="bench-instr-") as tmp:
        path = Path(tmp) / "states.pkl"
        path.write_bytes(pickle.dumps((world.scene, states)))
        count = len(states[::step][:frames])
        for size in sizes:
            row: dict = {}
            for package in packages:
                full = _count(package, size, path, count, step)
                setup = _count(package, size, path, 0, step)
                row[package] = (full - setup) / count
            if baseline:
                row["ratio"] = row[baseline] / row["invehicle"]
            rows[f"{size[0]}x{size[1]}"] = row
    return {"machine": describe_machine(), "date": datetime.date.today().isoformat(),
            "seed": seed, "frames": count, "every": step, "baseline_package": baseline,
            "rows": rows}


def table(r: dict) -> str:
    lines = [f"instructions per rendered frame (valgrind cachegrind), seed {r['seed']}, "
             f"{r['frames']} frames (1 in {r['every']} of tools/bench/sim.py's states)",
             f"machine: {r['machine']}; {r['date']}"]
    base = r["baseline_package"]
    head = f"{'size':<9} {'now, M':>10}"
    if base:
        head += f" {base + ', M':>18} {'old / now':>10}"
    lines += [head, "-" * len(head)]
    for size, row in r["rows"].items():
        line = f"{size:<9} {row['invehicle'] / 1e6:>10.3f}"
        if base:
            line += f" {row[base] / 1e6:>18.3f} {row['ratio']:>9.3f}x"
        lines.append(line)
    return "\n".join(lines)


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not WIDTHxHEIGHT") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise argparse.ArgumentTypeError(f"{text!r}: width and height must be 16..4096")
    return w, h


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        package, size, states, count, step = argv[1:6]
        width, height = _size(size)
        _child(package, width, height, states, int(count), int(step))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=100,
                        help=f"frames per size, spread over the bench's {BENCH_FRAMES}")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--sizes", default="640x480,320x240",
                        type=lambda t: [_size(s) for s in t.split(",") if s])
    parser.add_argument("--baseline-package", metavar="NAME",
                        help="also count this copy of the package's renderer (old code)")
    parser.add_argument("--json", action="store_true", help="last line: one JSON object")
    parser.add_argument("--out", type=Path, help="also write the JSON result here")
    args = parser.parse_args(argv)
    if not 1 <= args.frames <= BENCH_FRAMES:
        parser.error(f"--frames must be 1..{BENCH_FRAMES}")
    if shutil.which("valgrind") is None:
        print("render_instructions.py: valgrind is not installed (apt install valgrind)",
              file=sys.stderr)
        return 2
    if args.baseline_package:
        try:
            importlib.import_module(f"{args.baseline_package}.sim.render")
        except ImportError as exc:
            parser.error(f"--baseline-package {args.baseline_package}: {exc}")
    try:
        result = measure(args.frames, args.seed, args.sizes, args.baseline_package)
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        print(f"render_instructions.py: {exc}", file=sys.stderr)
        return 1
    return emit(table(result), result, args.out, args.json)


if __name__ == "__main__":
    sys.exit(main())
