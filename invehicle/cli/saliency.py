"""``invehicle saliency``: VisualBackProp masks of chosen frames as overlays (PNG, MP4)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..outputs import check_output
from ._common import add_force_option

NAME = "saliency"


def _indices(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected frame indices like 100,900, got {text!r}") \
            from None
    if not values or min(values) < 0:
        raise argparse.ArgumentTypeError("expected non-negative frame indices")
    return values


def _range(text: str) -> tuple[int, int]:
    try:
        a, b = (int(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:STOP, got {text!r}") from None
    if not 0 <= a < b:
        raise argparse.ArgumentTypeError(f"expected 0 <= START < STOP, got {text!r}")
    return a, b


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        NAME, help="VisualBackProp saliency overlays for chosen frames",
        description="Which pixels drive the convolutions (VisualBackProp, Bojarski et al. "
                    "2016), as heat maps over the original frames.")
    p.add_argument("--checkpoint", required=True, type=Path, metavar="CKPT")
    p.add_argument("--data", required=True, metavar="SPEC", help="udacity:DIR or drive:DIR")
    p.add_argument("--frames", type=_indices, required=True, metavar="I,J,...",
                   help="frame indices in the (first) sequence")
    p.add_argument("-o", "--out", type=Path, default=Path("runs/saliency"),
                   help="folder for the per-frame PNGs")
    p.add_argument("--grid", type=Path, metavar="PNG", help="also write all frames in one PNG")
    p.add_argument("--mp4", type=Path, metavar="FILE", help="also write an MP4 of --mp4-range")
    p.add_argument("--mp4-range", type=_range, metavar="START:STOP")
    add_force_option(p, "existing overlay, --grid or --mp4 files")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..data.clips import load_data
    from ..errors import ConfigError
    from ..model.checkpoint import load_model
    from ..model.streaming import preprocess_of
    from ..train.overlays import write_overlays, write_video

    if args.mp4 and not args.mp4_range:
        raise ConfigError("--mp4 needs --mp4-range START:STOP")
    inputs = [args.checkpoint]
    for path, option in ((args.grid, "--grid"), (args.mp4, "--mp4")):
        if path is not None:
            check_output(path, option=option, inputs=inputs, force=args.force)
    if args.grid is not None and args.mp4 is not None and args.grid.resolve() == \
            args.mp4.resolve():
        raise ConfigError(f"--grid and --mp4 are the same file ({args.grid})")
    if args.out.exists() and not args.out.is_dir():
        raise ConfigError(f"--out {args.out}: exists and is not a folder")
    model, _ckpt = load_model(args.checkpoint)
    seq = load_data(args.data, preprocess_of(model))[0]
    written = write_overlays(model, seq, args.frames, args.out, args.grid, force=args.force)
    if args.mp4:
        written.append(write_video(model, seq, *args.mp4_range, args.mp4, force=args.force))
    for path in written:
        print(path)
    return 0
