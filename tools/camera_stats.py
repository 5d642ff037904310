"""How the real camera's frames differ from the generated ones: the figures behind the ranges
of invehicle/train/camera_response.py.

    .venv/bin/python tools/camera_stats.py runs/sim2real/views/seed_* [--every 10] [--json FILE]
        [--sheet PNG]

Per frame: mean luma, luma standard deviation (contrast), mean HSV saturation and mean blue
over mean green; then mean, standard deviation and the 5-95% span over frames, for:

* the shared HMB_3 frames' *training part* only (the first HMB3_PARTS[0] of the timeline: the
  validation and test parts choose and judge models, so they choose no range);
* the generated views given (Udacity-layout folders, as ``python -m invehicle.train.sim2real``
  writes them);
* the same generated frames through randomised cameras (one response drawn per frame from
  ``RANGES``, seeded), which should span the HMB_3 column.

``--sheet`` draws a contact sheet, one row each: HMB_3 training-part frames, generated views,
the same views through randomised cameras (evenly spaced frames), for looking rather than
reading.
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


def _sheet(path: Path, real: list[Path], generated: list[Path], rng: np.random.Generator,
           per_row: int = 5, size: tuple[int, int] = (256, 192)) -> None:
    def pick(frames: list[Path]) -> list[np.ndarray]:
        idx = np.linspace(0, len(frames) - 1, per_row).round().astype(int)
        return [cv2.resize(cv2.imread(str(frames[i])), size, interpolation=cv2.INTER_AREA)
                for i in idx]

    views = pick(generated)
    rows = [pick(real), views, [CameraResponse.draw(rng).apply(v, rng) for v in views]]
    labels = ("HMB_3 training part", "generated views", "generated, randomised camera")
    for row, label in zip(rows, labels, strict=True):
        cv2.rectangle(row[0], (0, 0), (12 + 9 * len(label), 26), (0, 0, 0), -1)
        cv2.putText(row[0], label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                    cv2.LINE_AA)
    if not cv2.imwrite(str(path), np.vstack([np.hstack(r) for r in rows])):
        raise SystemExit(f"camera_stats: {path}: could not write the sheet")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("views", nargs="+", type=Path, help="Udacity-layout folders of generated views")
    p.add_argument("--hmb3", type=Path, default=shared_data_dir() / "udacity-hmb3")
    p.add_argument("--every", type=int, default=10, help="use every Nth frame (default 10)")
    p.add_argument("--json", type=Path, help="also write the figures here (a new file)")
    p.add_argument("--sheet", type=Path, help="also draw a contact sheet here (a new .png)")
    args = p.parse_args(argv)
    if args.every < 1:
        raise SystemExit("camera_stats: --every must be at least 1")
    for path in (args.json, args.sheet):
        if path is not None and path.exists():
            raise SystemExit(f"camera_stats: {path} exists; not overwritten")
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
    if args.sheet is not None:
        _sheet(args.sheet, real, generated, rng)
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
