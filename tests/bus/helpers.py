"""Shared helpers of the bus tests: where the real logs are, fuzz sizing, measurement lines.

Fuzz tests scale with ``INVEHICLE_FUZZ``: unset, the suite runs a few thousand hypothesis
examples in all; ``INVEHICLE_FUZZ=50`` runs fifty times as many. Hypothesis prints the failing
example and a ``@reproduce_failure`` blob on failure.
"""

from __future__ import annotations

import gzip
import os

from hypothesis import HealthCheck, settings

from invehicle.paths import project_root, shared_data_dir

EXCERPT = project_root() / "tests" / "fixtures" / "rav4" / "can.log.gz"
FULL = shared_data_dir() / "comma2k19-rav4" / "can.log.gz"
FUZZ_SCALE = float(os.environ.get("INVEHICLE_FUZZ", "1") or 1)

# Lines for the terminal summary (CPU use of the full-load test, drift of the replay test).
REPORT: list[str] = []


def fuzz_settings(examples: int) -> settings:
    """Hypothesis settings for ``examples`` cases, times INVEHICLE_FUZZ; no deadline (shared box)."""
    return settings(max_examples=max(1, int(examples * FUZZ_SCALE)), deadline=None,
                    print_blob=True, suppress_health_check=[HealthCheck.too_slow])


def report(line: str) -> None:
    """Add ``line`` to the terminal summary of this pytest run (and print it for -s)."""
    REPORT.append(line)
    print(line)


def candump_frames(path):
    """The (time, channel, ID, payload) of a gzipped candump -L log, parsed by hand (no
    python-can), as the independent side of a comparison with invehicle's reader."""
    with gzip.open(path, "rt") as fh:
        for line in fh:
            stamp, channel, frame = line.split()
            can_id, data = frame.split("#")
            yield float(stamp[1:-1]), channel, int(can_id, 16), bytes.fromhex(data)


def cantools_decode(db, frames):
    """cantools' own decode of ``frames`` (time, channel, ID, payload), the reference side of a
    comparison: the (t, channel, message, values) of every decodable frame of a message ``db``
    knows, and the payloads of those it refuses (``DecodeError``), by message name."""
    import cantools

    expected, undecodable = [], {}
    for t, channel, can_id, data in frames:
        try:
            message = db.get_message_by_frame_id(can_id)
        except KeyError:
            continue
        try:
            values = db.decode_message(can_id, data, decode_choices=False)
        except cantools.database.DecodeError:
            undecodable.setdefault(message.name, []).append(data)
            continue
        expected.append((t, channel, message.name, values))
    return expected, undecodable
