"""``invehicle export``: the streaming step of a checkpoint as ONNX, checked with onnxruntime."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "export"


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        NAME, help="export a checkpoint's per-frame step as ONNX",
        description="Write the per-frame streaming step (caches and recurrent state as explicit "
                    "inputs/outputs; see invehicle/model/export.py) as ONNX, then run it through "
                    "onnxruntime on random inputs and compare with PyTorch.")
    p.add_argument("--checkpoint", required=True, type=Path, metavar="CKPT")
    p.add_argument("-o", "--output", type=Path, help="default: CKPT with .onnx")
    p.add_argument("--tolerance", type=float, default=1e-4,
                   help="largest allowed |onnxruntime - PyTorch| (default 1e-4)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..errors import ModelError
    from ..model.export import check_onnx, export_checkpoint

    out = export_checkpoint(args.checkpoint, args.output or args.checkpoint.with_suffix(".onnx"))
    worst = check_onnx(args.checkpoint, out)
    print(f"{out}: onnxruntime vs PyTorch max |diff| {worst:.2e}", file=sys.stderr)
    if not worst <= args.tolerance:
        raise ModelError(f"{out}: onnxruntime differs from PyTorch by {worst:.2e} "
                         f"(> {args.tolerance:g})")
    return 0
