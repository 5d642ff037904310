#!/usr/bin/env python3
"""Convert a text dump of panda ``can_recv()`` blocks to a candump -L log.

The input is the ``repr`` of a list of blocks, each a list of ``(address, bus_time, data, bus)``
tuples, as early panda firmware returned them (``data`` a ``bytearray``). It is parsed as a
Python literal (``bytearray(b'...')`` read as the bytes inside), never executed.

``bus_time`` is the CAN controller's 16-bit time stamp, which counts CAN bit times: 2 us at
500 kbit/s (``--tick``). It wraps every 65,536 ticks (131 ms at 500 kbit/s), so it is unwrapped
frame by frame; that is exact as long as no two consecutive frames are 131 ms or more apart,
which a busy powertrain bus guarantees (``--max-gap`` refuses a log where it fails). Time
starts at ``--start`` seconds at the first frame kept. Bus ``n`` becomes channel ``can<n>``.

``--skip-blocks`` leaves out the first blocks: a panda that was read late returns its full
buffer first (blocks of 256 frames), and the frames it could not hold are lost at the end of
that backlog, a gap the 16-bit time cannot measure.

    python tools/panda_dump_to_candump.py --skip-blocks 17 steering.dump | gzip -9 -n > can.log.gz
"""

from __future__ import annotations

import argparse
import ast
import re
import sys

_BYTEARRAY = re.compile(r"bytearray\((b'(?:[^'\\]|\\.)*'|b\"(?:[^\"\\]|\\.)*\")\)")


def frames(text: str, skip_blocks: int = 0):
    """The (address, bus_time, data, bus) tuples of the dump, in order, from block ``skip_blocks``."""
    blocks = ast.literal_eval(_BYTEARRAY.sub(r"\1", text))
    for block in blocks[skip_blocks:]:
        yield from block


def convert(text: str, tick: float, start: float, max_gap: int, skip_blocks: int = 0):
    last = None
    ticks = 0
    for address, bus_time, data, bus in frames(text, skip_blocks):
        if last is not None:
            step = (bus_time - last) % 65536
            if step > max_gap:
                raise ValueError(f"frame {address:#x}: {step} ticks after the one before it "
                                 "(a gap or a reordering the 16-bit time cannot resolve)")
            ticks += step
        last = bus_time
        can_id = f"{address:08X}" if address > 0x7FF else f"{address:03X}"
        yield f"({start + ticks * tick:.6f}) can{bus} {can_id}#{bytes(data).hex().upper()}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dump")
    parser.add_argument("--tick", type=float, default=2e-6, help="seconds per bus-time tick")
    parser.add_argument("--start", type=float, default=0.0, help="time of the first frame")
    parser.add_argument("--skip-blocks", type=int, default=0,
                        help="leave out this many can_recv blocks at the start")
    parser.add_argument("--max-gap", type=int, default=32768,
                        help="largest step between consecutive frames, in ticks")
    args = parser.parse_args(argv)
    with open(args.dump, encoding="ascii") as fh:
        text = fh.read()
    for line in convert(text, args.tick, args.start, args.max_gap, args.skip_blocks):
        sys.stdout.write(line + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
