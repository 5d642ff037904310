"""``invehicle export``: the streaming step of a checkpoint as ONNX, checked with onnxruntime."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..outputs import atomic_path, check_output
from ._common import add_force_option, positive_float

NAME = "export"


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        NAME, help="export a checkpoint's per-frame step as ONNX",
        description="Write the per-frame streaming step (caches and recurrent state as explicit "
                    "inputs/outputs; see invehicle/model/export.py) as ONNX, then run it through "
                    "onnxruntime on random inputs and compare with PyTorch.")
    p.add_argument("--checkpoint", required=True, type=Path, metavar="CKPT")
    p.add_argument("-o", "--output", type=Path, help="default: CKPT with .onnx")
    add_force_option(p, "an existing ONNX file")
    p.add_argument("--tolerance", type=positive_float, default=1e-4,
                   help="largest allowed |onnxruntime - PyTorch| (default 1e-4)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..errors import ModelError
    from ..model.export import check_onnx, export_checkpoint

    out = check_output(args.output or args.checkpoint.with_suffix(".onnx"), option="--output",
                       inputs=[args.checkpoint], force=args.force)
    # written beside its final name and moved there only once it matches PyTorch: a failed
    # export leaves no file that looks like a good one
    with atomic_path(out, force=args.force) as tmp:
        export_checkpoint(args.checkpoint, tmp)
        worst = check_onnx(args.checkpoint, tmp)
        if not worst <= args.tolerance:  # also true for NaN
            raise ModelError(f"{out}: not written: onnxruntime differs from PyTorch by "
                             f"{worst:.2e} (> {args.tolerance:g})")
    print(f"{out}: onnxruntime vs PyTorch max |diff| {worst:.2e}", file=sys.stderr)
    return 0
