"""Regenerate every released ONNX file: models/NAME.onnx from models/NAME.pt.

The runtime runs a checkpoint on ONNX Runtime (no torch in the process) only when the
``.onnx`` beside it was exported from exactly that file (its metadata holds the checkpoint's
SHA-256; invehicle/runtime/onnx_predictor.py). So whenever a ``.pt`` in models/ is replaced
(a retrained release), run

    .venv/bin/python tools/export_models.py            # every models/*.pt
    .venv/bin/python tools/export_models.py models/deep_steering_sim.pt

and commit the ``.onnx`` files with it. Each file is written beside its name and moved into
place only once onnxruntime matches PyTorch within 1e-5 on random inputs (``invehicle export``
does the same, one file at a time); a stale export would otherwise just be ignored, and the
car would run on torch.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from invehicle.model.export import check_onnx, export_checkpoint
from invehicle.outputs import atomic_path
from invehicle.paths import models_dir

TOLERANCE = 1e-5


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="*", type=Path,
                        help="default: every models/*.pt")
    args = parser.parse_args(argv)
    paths = args.checkpoints or sorted(models_dir().glob("*.pt"))
    failed = 0
    for ckpt in paths:
        out = ckpt.with_suffix(".onnx")
        try:
            with atomic_path(out, force=True) as tmp:
                export_checkpoint(ckpt, tmp)
                worst = check_onnx(ckpt, tmp)
                if not worst <= TOLERANCE:
                    raise RuntimeError(f"onnxruntime differs from PyTorch by {worst:.2e}")
        except Exception as exc:  # noqa: BLE001 - report every file, then fail
            failed += 1
            print(f"{out}: NOT written: {exc}", file=sys.stderr)
            continue
        print(f"{out}: written, onnxruntime vs PyTorch max |diff| {worst:.2e} "
              f"({out.stat().st_size / 1e6:.1f} MB)")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
