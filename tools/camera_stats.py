"""How the real camera's frames differ from the generated ones: the figures behind the ranges
of invehicle/train/camera_response.py.

    .venv/bin/python tools/camera_stats.py runs/sim2real/views/seed_* [--every 10] [--json FILE]

Per frame: mean luma, luma standard deviation (contrast), mean HSV saturation and mean blue
over mean green; then mean, standard deviation and the 5-95% span over frames, for:

* the shared HMB_3 frames' *training part* only (the first HMB3_PARTS[0] of the timeline: the
  validation and test parts choose and judge models, so they choose no range);
* the generated views given (Udacity-layout folders, as ``python -m invehicle.train.sim2real``
  writes them);
* the same generated frames through randomised cameras (one response drawn per frame from
  ``RANGES``, seeded), which should span the HMB_3 column.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from invehicle.paths import shared_data_dir  # noqa: E402
from invehicle.train.camera_response import CameraResponse  # noqa: E402
from invehicle.train.results import HMB3_PARTS  # noqa: E402

STATS = ("luma", "contrast", "saturation", "blue_over_green")


def frame_stats(image: np.ndarray) -> tuple[float, float, float, float]:
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    sat = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)[..., 1]
    b, g, _ = image.reshape(-1, 3).mean(axis=0)
    return float(grey.mean()), float(grey.std()), float(sat.mean()), float(b / max(g, 1e-6))


def summarise(rows: list[tuple[float, ...]]) -> dict[str, dict[str, float]]:
    a = np.asarray(rows, np.float64)
    return {name: {"mean": round(float(a[:, k].mean()), 2), "std": round(float(a[:, k].std()), 2),
                   "p5": round(float(np.percentile(a[:, k], 5)), 2),
                   "p95": round(float(np.percentile(a[:, k], 95)), 2)}
            for k, name in enumerate(STATS)}


def _frames(folder: Path) -> list[Path]:
    frames = sorted((folder / "frames").glob("*.jpg"), key=lambda p: int(p.stem))
    if not frames:
        raise SystemExit(f"camera_stats: {folder}: no frames/<ns>.jpg")
    return frames


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("views", nargs="+", type=Path, help="Udacity-layout folders of generated views")
    p.add_argument("--hmb3", type=Path, default=shared_data_dir() / "udacity-hmb3")
    p.add_argument("--every", type=int, default=10, help="use every Nth frame (default 10)")
    p.add_argument("--json", type=Path, help="also write the figures here (a new file)")
    args = p.parse_args(argv)
    if args.every < 1:
        raise SystemExit("camera_stats: --every must be at least 1")
    if args.json is not None and args.json.exists():
        raise SystemExit(f"camera_stats: {args.json} exists; not overwritten")
    real = _frames(args.hmb3)
    real = real[: int(len(real) * HMB3_PARTS[0])][:: args.every]
    generated = [f for v in args.views for f in _frames(v)[:: args.every]]
    rng = np.random.default_rng(2026)
    columns: dict[str, list] = {"HMB_3 training part": [], "generated views": [],
                                "generated, randomised camera": []}
    for path in real:
        columns["HMB_3 training part"].append(frame_stats(cv2.imread(str(path))))
    for path in generated:
        image = cv2.imread(str(path))
        columns["generated views"].append(frame_stats(image))
        randomised = CameraResponse.draw(rng).apply(image, rng)
        columns["generated, randomised camera"].append(frame_stats(randomised))
    result = {name: summarise(rows) for name, rows in columns.items()}
    counts = {name: len(rows) for name, rows in columns.items()}
    print("| statistic | " + " | ".join(f"{n} ({counts[n]} frames)" for n in result) + " |")
    print("|---|" + "---|" * len(result))
    for stat in STATS:
        cells = [f"{s[stat]['mean']:.2f} +- {s[stat]['std']:.2f} ({s[stat]['p5']:.2f}-"
                 f"{s[stat]['p95']:.2f})" for s in result.values()]
        print(f"| {stat} | " + " | ".join(cells) + " |")
    if args.json is not None:
        args.json.write_text(json.dumps({"frames": counts, "stats": result}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
