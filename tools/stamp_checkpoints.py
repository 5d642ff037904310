"""Check checkpoints, or stamp ones written before checkpoints carried a weights hash.

    python tools/stamp_checkpoints.py models/*.pt           # check: hash, finite weights, config
    python tools/stamp_checkpoints.py --stamp models/*.pt   # add weights_sha256 where missing

Stamping loads each file and saves it again with ``weights_sha256`` added and nothing else
changed (invehicle.model.checkpoint.stamp_checkpoint); a file whose weights are not finite, or
whose existing hash does not match, is not stamped. Only stamp a file you trust: the hash
vouches for the weights as they are now.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from invehicle.errors import ModelError
from invehicle.model.checkpoint import load_model, stamp_checkpoint


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--stamp", action="store_true",
                        help="add weights_sha256 to files that have none")
    parser.add_argument("files", nargs="+", type=Path, metavar="CKPT")
    args = parser.parse_args(argv)
    status = 0
    for path in args.files:
        try:
            done = f"weights_sha256 {stamp_checkpoint(path)}" if args.stamp else "ok"
            load_model(path)  # and it loads: hash, finite weights and statistics, config
            print(f"{path}: {done}")
        except ModelError as exc:
            print(f"error: {exc}", file=sys.stderr)
            status = 2
    return status


if __name__ == "__main__":
    sys.exit(main())
