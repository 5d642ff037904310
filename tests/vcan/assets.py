"""Input files of the vcan tests, built on the host before the VM group starts.

The guest CPU is emulated (15-20x slower here), so nothing that can be prepared outside runs
inside: the real-log slice, the simulator's drive and the full-load log are written into the
session folder under the repository (which the VM mounts read-write) by the host session, and
the guest's fixtures find them there. Each builder is idempotent (a ``meta.json`` marks a
finished asset) and returns that metadata; a builder that cannot run here raises
:class:`AssetUnavailable`, whose reason the guest turns into a skip.

Every asset is built from the real components: the real Toyota log, ``invehicle sim generate``
(the command users run) and the dbw profile's FrameEncoder (CRC and rolling counters).
"""

from __future__ import annotations

import gzip
import json
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from invehicle.paths import project_root, shared_data_dir

__all__ = ["AssetUnavailable", "BUILDERS", "build", "load", "SLICE_S", "DRIVE_MINUTES",
           "FULLLOAD_RATE", "FULLLOAD_S", "FILLER_IDS", "ANGLE_OFFSET"]

SLICE_S = 2.5  # seconds of the real log (both channels, ~5,650 frames) replayed onto vcan0
DRIVE_MINUTES = 0.25  # the generated drive: 15 s, 2,250 frames (SteerReport1 + VehicleVelocity)
DRIVE_SEED = 11
FULLLOAD_RATE = 7407  # frames/s: 100% of a 1 Mbit/s bus, 8-byte frames, worst-case stuffing
FULLLOAD_S = 30
FILLER_IDS = range(0x300, 0x380)  # not in dbc/dbw.dbc
ANGLE_OFFSET = 8191  # SteerReport1 carries seq as ANGLE raw = seq - 8191 (-8192 is "invalid")
_LOG_T0 = 1_700_000_000.0  # timestamps of the generated full-load log (any epoch works)


class AssetUnavailable(Exception):
    """This asset cannot be built here (a component is missing); the message says which."""


def _real_log() -> Path:
    """The full minute from ../shared/data, else the 4 s excerpt vendored in the repository."""
    full = shared_data_dir() / "comma2k19-rav4" / "can.log.gz"
    return full if full.is_file() else project_root() / "tests/fixtures/rav4/can.log.gz"


def build_rav4_slice(folder: Path) -> dict:
    """The first SLICE_S seconds of the real RAV4 log, both channels, as a plain candump file.

    Plain text (not .gz) so both the player and the comparison read it without gzip in the
    emulated guest; the lines are copied unchanged, so the slice is the real traffic.
    """
    source = _real_log()
    out = folder / "rav4_slice.log"
    count, first, last = 0, None, None
    with gzip.open(source, "rt") as src, open(out, "w") as dst:
        for line in src:
            ts = float(line[1:line.index(")")])
            first = ts if first is None else first
            if ts - first > SLICE_S:
                break
            dst.write(line)
            count, last = count + 1, ts
    return {"path": str(out), "source": str(source), "frames": count,
            "span_s": (last or 0.0) - (first or 0.0)}


def build_sim_drive(folder: Path) -> dict:
    """A drive from ``invehicle sim generate`` (the simulator's own command), small frames."""
    drive = folder / "drive"
    cmd = [sys.executable, "-m", "invehicle.cli", "sim", "generate", "-o", str(drive),
           "--minutes", str(DRIVE_MINUTES), "--seed", str(DRIVE_SEED), "--size", "64x48", "-q"]
    probe = subprocess.run([sys.executable, "-m", "invehicle.cli", "sim", "generate", "--help"],
                           capture_output=True, text=True, timeout=120)
    if probe.returncode != 0:
        raise AssetUnavailable("`invehicle sim generate` is not available in this checkout "
                               f"(the simulator): {probe.stderr.strip().splitlines()[-1:]}")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr}")
    log = drive / "can.log"
    frames = sum(1 for line in log.open() if line.startswith("("))
    return {"path": str(drive), "can_log": str(log), "frames": frames}


def _report_signals(seq: int) -> dict:
    return {"ANGLE": (seq - ANGLE_OFFSET) / 10, "LIMITING_VALUE": 0, "LIMITING_RATE": 0,
            "CMD_TYPE": 2, "CMD_ANGLE": 0, "TORQUE": 0, "EXTERNAL_CONTROL": 0,
            "OVERRIDE_ACTIVE": 0, "OVERRIDE_OTHER": 0, "OVERRIDE_LATCHED": 0, "READY": 1,
            "ENABLED": 0, "FAULT": 0, "TIMEOUT": 0, "BAD_CRC": 0, "BAD_RC": 0}


def build_fullload_log(folder: Path) -> dict:
    """FULLLOAD_S seconds at FULLLOAD_RATE frames/s as a candump -L log on channel can0.

    Millisecond ``b`` holds floor(rate * (b+1) / 1000) - floor(rate * b / 1000) frames: a
    SteerReport1 every 10 ms and a VehicleVelocity every 20 ms (the dbw kit's real rates, CRC and
    rolling counter from FrameEncoder, a sequence number in ANGLE / VEH_VEL_BRK so the reader
    can tell loss from reordering), the rest filler IDs carrying their own sequence number.
    canplayer sends every frame whose time has come each millisecond, so it holds the log's rate.
    """
    from invehicle.bus.codec import FrameEncoder
    from invehicle.vehicle.profile import load_profile

    encoder = FrameEncoder(load_profile("dbw").codec())
    counts = {"report": 0, "velocity": 0, "filler": 0}
    report_index: list[int] = []  # line numbers (0-based) of the SteerReport1 frames
    written = 0
    out = folder / "fullload.log"
    with open(out, "w") as fh:
        for b in range(FULLLOAD_S * 1000):
            n = FULLLOAD_RATE * (b + 1) // 1000 - FULLLOAD_RATE * b // 1000
            frames: list[tuple[int, bytes]] = []
            if b % 10 == 0:
                report_index.append(written)
                msg = encoder.frame("SteerReport1", _report_signals(counts["report"]))
                frames.append((msg.arbitration_id, bytes(msg.data)))
                counts["report"] += 1
            if b % 20 == 5:
                msg = encoder.frame("VehicleVelocity", {"VEH_VEL_BRK": counts["velocity"] / 100,
                                                        "VEH_VEL_PRPL": 0, "DIR_SRC": 0})
                frames.append((msg.arbitration_id, bytes(msg.data)))
                counts["velocity"] += 1
            while len(frames) < n:
                seq = counts["filler"]
                frames.append((FILLER_IDS[seq % len(FILLER_IDS)],
                               struct.pack("<II", seq, 0xA5A5A5A5)))
                counts["filler"] += 1
            base = _LOG_T0 + b / 1000
            for j, (can_id, data) in enumerate(frames):
                fh.write(f"({base + j * 1e-6:.6f}) can0 {can_id:03X}#{data.hex().upper()}\n")
            written += len(frames)
    total = sum(counts.values())
    return {"path": str(out), **counts, "frames": total, "seconds": FULLLOAD_S,
            "rate": FULLLOAD_RATE, "first_report_line": report_index[0],
            "last_report_line": report_index[-1]}


BUILDERS: dict[str, Callable[[Path], dict]] = {
    "rav4_slice": build_rav4_slice,
    "sim_drive": build_sim_drive,
    "fullload_log": build_fullload_log,
}


def build(name: str, root: Path) -> dict:
    """Build asset ``name`` under ``root`` unless done; returns its metadata (with ``build_s``).

    A missing component is recorded (``unavailable.txt``) and raised as AssetUnavailable, so
    the guest skips with the host's reason instead of trying again at emulated speed.
    """
    folder = root / name
    done = load(name, root)
    if done is not None:
        return done
    folder.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    try:
        meta = BUILDERS[name](folder)
    except AssetUnavailable as exc:
        (folder / "unavailable.txt").write_text(str(exc))
        raise
    meta["build_s"] = time.monotonic() - start
    (folder / "meta.json").write_text(json.dumps(meta))
    return meta


def load(name: str, root: Path) -> dict | None:
    """The metadata of a finished asset, None if not built; AssetUnavailable if it cannot be."""
    folder = root / name
    unavailable = folder / "unavailable.txt"
    if unavailable.is_file():
        raise AssetUnavailable(unavailable.read_text())
    meta = folder / "meta.json"
    return json.loads(meta.read_text()) if meta.is_file() else None
