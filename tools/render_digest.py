"""SHA-256 of every rendered frame over many drives: the check that a renderer change is
byte-identical.

Models are trained on the renderer's frames, so a speed-up must not move a single pixel. This
script draws camera states from several seeded, human-driven drives (forest, suburbs,
tunnels, dusk, traffic: whatever the seeds hold), renders each at several sizes and writes
one digest per frame. Run it once on the old code and once on the new, then compare:

    mkdir /tmp/ref && git archive HEAD invehicle | tar -x -C /tmp/ref   # the code before
    mv /tmp/ref/invehicle /tmp/ref/invehicle_ref     # beside the installed package
    .venv/bin/python tools/render_digest.py --save-states /tmp/states.pkl -o /tmp/new.json
    PYTHONPATH=/tmp/ref INVEHICLE_HOME=$PWD .venv/bin/python tools/render_digest.py \
        --package invehicle_ref --states /tmp/states.pkl -o /tmp/ref.json
    .venv/bin/python tools/render_digest.py --compare /tmp/ref.json /tmp/new.json

The states are pickled so that both runs render exactly the same inputs. ``--order shuffled``
renders them in a seeded random order with one renderer per seed and size (caches must not
change a frame: :meth:`Renderer.render` is a pure function of its state).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import pickle
import random
import sys
import time
from pathlib import Path

import cv2

SEEDS = (0, 1, 2, 3, 4, 5, 6, 7, 11, 12, 1000, 1001, 1002, 1300, 2023, 2026)
SIZES = ((640, 480), (320, 240), (160, 120), (200, 150))


def make_states(seeds, seconds: float, every: int) -> dict[int, list]:
    """Every ``every``-th 20 FPS camera state of a ``seconds`` drive per seed."""
    from invehicle.sim.world import SIM_DT, World

    out = {}
    ticks = int(round(0.05 / SIM_DT))
    for seed in seeds:
        world = World(seed, seconds + 5.0)
        states, frame = [], 0
        for k in range(int(seconds / SIM_DT)):
            world.step()
            if k % ticks == 0:
                state = world.frame_state(frame)  # every frame: auto-exposure as in a drive
                if frame % every == 0:
                    states.append(state)
                frame += 1
        out[seed] = states
    return out


def digests(states: dict[int, list], seconds: float, sizes, order: str,
            size_every: dict, package: str = "invehicle") -> dict:
    """{seed: {"seed/WxH/index": sha256 of the frame's bytes}}; the scene is the world's own
    (``World(seed, seconds + 5)`` builds it from the drive's duration)."""
    calib = importlib.import_module(f"{package}.camera.calib")
    Renderer = importlib.import_module(f"{package}.sim.render").Renderer  # noqa: N806
    World = importlib.import_module(f"{package}.sim.world").World  # noqa: N806

    cv2.setNumThreads(1)
    base = calib.load_camera_calib()
    result: dict[str, dict[str, str]] = {}
    for seed, seq in states.items():
        scene = World(seed, seconds + 5.0).scene
        out = result.setdefault(str(seed), {})
        for w, h in sizes:
            items = seq[::size_every.get((w, h), 1)]
            if order == "shuffled":
                items = list(items)
                random.Random(seed).shuffle(items)
            renderer = Renderer(scene, base.scaled(w, h))
            for state in items:
                img = renderer.render(state)
                out[f"{seed}/{w}x{h}/{state.index}"] = hashlib.sha256(img.tobytes()).hexdigest()
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=150.0, help="drive length per seed")
    parser.add_argument("--every", type=int, default=3, help="keep every N-th camera frame")
    parser.add_argument("--seeds", default=",".join(map(str, SEEDS)))
    parser.add_argument("--states", type=Path, help="render these pickled states")
    parser.add_argument("--save-states", type=Path, help="pickle the states drawn here")
    parser.add_argument("--order", choices=("drive", "shuffled"), default="drive")
    parser.add_argument("--package", default="invehicle",
                        help="render with this copy of the package (e.g. the old code "
                             "unpacked as invehicle_ref on PYTHONPATH)")
    parser.add_argument("-o", "--out", type=Path)
    parser.add_argument("--compare", nargs=2, type=Path, metavar=("A", "B"))
    args = parser.parse_args(argv)
    if args.compare:
        a, b = (json.loads(p.read_text()) for p in args.compare)
        fa = {k: v for seed in a["frames"].values() for k, v in seed.items()}
        fb = {k: v for seed in b["frames"].values() for k, v in seed.items()}
        common = sorted(set(fa) & set(fb))
        bad = [k for k in common if fa[k] != fb[k]]
        print(f"{len(common)} frames in both ({len(fa)} / {len(fb)}), {len(bad)} differ")
        for k in bad[:20]:
            print("  differs:", k)
        return 1 if bad or not common else 0
    if args.states:
        payload = pickle.loads(args.states.read_bytes())
    else:
        seeds = [int(s) for s in args.seeds.split(",")]
        payload = {"seconds": args.seconds, "states": make_states(seeds, args.seconds,
                                                                   args.every)}
    if args.save_states:
        args.save_states.write_bytes(pickle.dumps(payload))
    t0 = time.process_time()
    frames = digests(payload["states"], payload["seconds"], SIZES, args.order, {(640, 480): 2, (200, 150): 3}, args.package)
    n = sum(len(v) for v in frames.values())
    total = hashlib.sha256("".join(v for seed in frames.values()
                                   for _, v in sorted(seed.items())).encode()).hexdigest()
    print(f"{n} frames rendered in {time.process_time() - t0:.1f} CPU s; digest {total}")
    if args.out:
        args.out.write_text(json.dumps({"digest": total, "frames": frames}) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
