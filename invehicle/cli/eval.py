"""``invehicle eval``: angle RMSE of a checkpoint and of Zero/Mean/Hold on the same frames."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

NAME = "eval"


def _frames(text: str) -> tuple[int | None, int | None]:
    a, sep, b = text.partition(":")
    try:
        if not sep:
            raise ValueError
        return (int(a) if a else None, int(b) if b else None)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:STOP frame indices, got {text!r}") \
            from None


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        NAME, help="evaluate a checkpoint against the Zero/Mean/Hold baselines",
        description="Stream every sequence through the model exactly as the car would (no "
                    "ground-truth angle reaches an autoregressive model's input) and report "
                    "the RMSE of the steering-wheel angle in rad (plus speed/torque where "
                    "labelled) for the model and the baselines on the same frames, with a PNG "
                    "of the angle curve.")
    p.add_argument("--checkpoint", required=True, type=Path, metavar="CKPT")
    p.add_argument("--data", action="append", required=True, metavar="SPEC",
                   help="udacity:DIR (any contiguous part of a drive) or drive:DIR; repeatable")
    p.add_argument("--format", choices=("json", "md"), default="md")
    p.add_argument("--frames", type=_frames, metavar="START:STOP",
                   help="only these frame indices of each sequence")
    p.add_argument("--plot", type=Path, metavar="PNG",
                   help="angle-curve figure (default runs/eval/<checkpoint>-<data>.png)")
    p.add_argument("--no-plot", action="store_true")
    p.add_argument("-o", "--output", type=Path, help="write the table/JSON here")
    p.add_argument("--threads", type=int)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from ..train.session import cached_data
    from ..train.summary import evaluate_checkpoint

    if args.threads:
        torch.set_num_threads(args.threads)
    result = evaluate_checkpoint(args.checkpoint, args.data, cached_data, frames=args.frames,
                                 plot=None if args.no_plot else args.plot or _default_plot(args))
    text = json.dumps(result.json, indent=2) + "\n" if args.format == "json" else result.markdown
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(text)
    else:
        sys.stdout.write(text)
    if result.plot:
        print(f"angle curve: {result.plot}", file=sys.stderr)
    return 0


def _default_plot(args: argparse.Namespace) -> Path:
    data = Path(args.data[0].partition(":")[2] or args.data[0]).name or "data"
    return Path("runs") / "eval" / f"{args.checkpoint.stem}-{data}.png"
