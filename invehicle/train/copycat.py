"""How much a measured-feedback model copies its input instead of reading the road.

    python -m invehicle.train.copycat CKPT [CKPT ...] --data drive:DIR [--delta-deg 5]

The fed-back previous angle explains most of the next one, so a network can learn to copy it
(the "copycat" or "inertia" problem: Wen et al. 2020, de Haan et al. 2019, Codevilla et al.
2019). Two numbers per model, on the same frames, streamed as in the car:

* **feedback gain**: the change in the predicted angle per unit change of the fed-back angle
  alone (every fed-back angle moved by ``delta``, the images unchanged). 1.0 is a pure copy of
  the input; a driver that reads the road should not follow a wrong measurement one for one.
* **image effect**: the RMS change (deg) in the predicted angle when the images are replaced by
  those of another stretch of the same drive (the fed-back state unchanged). Near 0 means the
  image hardly matters: the model steers from its input alone.

Both are printed as a table (and JSON with ``--json``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace

import numpy as np

from ..data.clips import Sequence, load_data
from ..model.checkpoint import load_model
from ..model.streaming import preprocess_of
from .evaluate import ModelUnderTest, predict_sequence

__all__ = ["copycat_measures"]


def copycat_measures(m: ModelUnderTest, seqs: list[Sequence], delta_rad: float) -> dict:
    """Feedback gain and image effect (see the module docstring) over ``seqs``."""
    base, moved, swapped = [], [], []
    for seq in seqs:
        fed = seq.fed_back.copy()
        fed[:, 2] += delta_rad
        half = len(seq) // 2
        other = np.roll(seq.frames, half, axis=0)  # another stretch of the same road
        base.append(predict_sequence(m, seq)[:, 2])
        moved.append(predict_sequence(m, replace(seq, feedback=fed))[:, 2])
        swapped.append(predict_sequence(m, replace(seq, frames=other,
                                                   feedback=seq.fed_back))[:, 2])
    b, mv, sw = (np.concatenate(x) for x in (base, moved, swapped))
    ok = np.isfinite(b) & np.isfinite(mv) & np.isfinite(sw)
    gain = float(np.mean((mv[ok] - b[ok]) / delta_rad)) if ok.any() else math.nan
    image = float(np.degrees(np.sqrt(np.mean((sw[ok] - b[ok]) ** 2)))) if ok.any() else math.nan
    return {"frames": int(ok.sum()), "feedback_gain": gain, "image_effect_deg": image,
            "delta_deg": math.degrees(delta_rad)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m invehicle.train.copycat",
                                description=__doc__.split("\n\n")[1])
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--data", required=True, help="drive:DIR or expert:DIR")
    p.add_argument("--delta-deg", type=float, default=5.0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    rows = {}
    for path in args.checkpoints:
        model, ckpt = load_model(path)
        m = ModelUnderTest(path, model, ckpt.norm, ckpt.feedback_mode)
        seqs = load_data(args.data, preprocess_of(model))
        rows[path] = copycat_measures(m, seqs, math.radians(args.delta_deg))
    if args.json:
        sys.stdout.write(json.dumps(rows, indent=1) + "\n")
        return 0
    lines = [f"| model | feedback gain (per {args.delta_deg:g} deg) | image effect (deg RMS) | "
             "frames |", "|---|---|---|---|"]
    lines += [f"| {k} | {v['feedback_gain']:.2f} | {v['image_effect_deg']:.2f} | "
              f"{v['frames']} |" for k, v in rows.items()]
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
