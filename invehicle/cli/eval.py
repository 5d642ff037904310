"""``invehicle eval``: angle RMSE of a checkpoint and of Zero/Mean/Hold on the same frames."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..outputs import atomic_open, check_output
from ._common import add_force_option, threads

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
    add_force_option(p, "an existing --output or --plot file")
    p.add_argument("--threads", type=threads, help="torch threads (default: all cores)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from ..errors import ConfigError
    from ..train.session import cached_data
    from ..train.summary import evaluate_checkpoint

    inputs = [args.checkpoint, *_data_files(args.data)]
    plot = None if args.no_plot else args.plot or _default_plot(args)
    outputs = [check_output(path, option=option, inputs=inputs, force=args.force)
               for path, option in ((args.output, "--output"), (plot, "--plot")) if path]
    if len(outputs) == 2 and outputs[0].resolve() == outputs[1].resolve():
        raise ConfigError(f"--output and --plot are the same file ({args.output})")
    if args.threads:
        torch.set_num_threads(args.threads)
    result = evaluate_checkpoint(args.checkpoint, args.data, cached_data, frames=args.frames,
                                 plot=plot, force=args.force)
    text = json.dumps(result.json, indent=2) + "\n" if args.format == "json" else result.markdown
    if args.output:
        with atomic_open(args.output, encoding="utf-8", force=args.force) as fh:
            fh.write(text)
    else:
        sys.stdout.write(text)
    if result.plot:
        print(f"angle curve: {result.plot}", file=sys.stderr)
    return 0


def _data_files(specs: list[str]) -> list[Path]:
    """The label files of the data specs (an output must not replace them)."""
    files = []
    for spec in specs:
        root = Path(spec.partition(":")[2] if ":" in spec else spec)
        files += [root / "labels.csv", root / "drive.toml", root / "can.log"]
    return files


def _default_plot(args: argparse.Namespace) -> Path:
    data = Path(args.data[0].partition(":")[2] or args.data[0]).name or "data"
    return Path("runs") / "eval" / f"{args.checkpoint.stem}-{data}.png"
