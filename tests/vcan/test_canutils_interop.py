"""can-utils and cantools against invehicle on a real vcan0, in both directions.

One playback per module (the emulated guest starts a Python process in 5-30 s, so the readers
are started once and together): the simulator's drive (``invehicle sim generate``, built on the
host) is played by ``canplayer -I <drive>/can.log vcan0=can0`` while three processes listen on
vcan0: ``candump -L``, ``invehicle dump --bus socketcan:vcan0 --vehicle dbw`` (live decode) and
``invehicle record``. Then the files go the other way: ``python -m cantools decode`` and
can-utils' ``log2asc`` read invehicle's recording; ``invehicle decode`` reads candump's.

Directions covered: invehicle -> can-utils (canplayer plays the generated can.log; log2asc
converts the recorded .log), invehicle -> cantools (decode of the recorded .log), can-utils ->
invehicle (candump's capture and asc2log/log2asc output through LogReader and
``invehicle decode``); every comparison is exact frame equality.
"""

from __future__ import annotations

import itertools
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from invehicle.bus.timeline import AHEAD_S
from invehicle.cli._common import summary_line
from invehicle.paths import dbc_dir
from invehicle.vehicle.profile import load_profile
from invehicle.vehicle.stream import StateStream, decode_log

from .helpers import (
    Frame,
    Proc,
    cantools_line,
    cantools_signals,
    check_within_lifetime,
    first_mismatch,
    invehicle,
    one_cpu,
    patience_s,
    read_frames,
    run,
    spawn,
    start_listening,
    timing,
    timing_text,
)

pytestmark = pytest.mark.vcan

LISTEN_S = 600  # the readers' own --duration: a bound, they stop at --count / -n long before


@dataclass
class Playback:
    """What one canplayer run of the drive left behind."""

    folder: Path
    log: Path  # the drive's can.log (written by invehicle sim generate)
    sent: list[Frame]
    candump: Proc
    dump: Proc
    record: Path
    canplayer_s: float
    behind_s: float  # from canplayer's end until the last reader had every frame
    file_readers: dict[str, Proc]  # started after the playback, checked by the tests


@pytest.fixture(scope="module")
def playback(vcan_iface, sim_drive, tmp_path_factory) -> Playback:
    folder = tmp_path_factory.mktemp("drive_playback")
    log = Path(sim_drive["can_log"])
    sent = read_frames(log)
    n = str(len(sent))
    record = folder / "record.log"
    bus = f"socketcan:{vcan_iface}"
    # The Python readers get an 8 MiB receive buffer (the bus spec's rcvbuf option): the loaded
    # host preempts the emulated guest for seconds at a time, and a Python process decoding and
    # printing every frame there may fall behind 150 frames/s for a while; with the kernel's
    # default ~200 KiB (about 1.5 s of this traffic) it would lose frames instead of catching up.
    # candump is given the same (-r).
    listen = f"{bus},rcvbuf={8 << 20}"
    # cantools' CLI imports matplotlib.pyplot for its plot command at start-up (20-40 s in the
    # emulated guest) and runs without it (plot is then unavailable): blocked for this run
    # only, the decode is `python -m cantools decode` exactly as runpy runs it for -m. It
    # starts now, so its start-up overlaps the playback, and reads the recording from a pipe.
    no_plot = ("import runpy, sys; sys.modules['matplotlib'] = None; "
               "runpy.run_module('cantools', run_name='__main__', alter_sys=True)")
    started: list[Proc] = []
    try:
        cantools = spawn("cantools", [sys.executable, "-c", no_plot, "decode", "--single-line",
                                      "--no-decode-choices", str(dbc_dir() / "dbw.dbc")],
                         folder, pipe=True)
        started.append(cantools)
        candump, dump, recorder = start_listening([
            ("candump.log", ["candump", "-L", "-n", n, "-r", str(8 << 20), vcan_iface]),
            ("dump", invehicle("dump", "--bus", listen, "--vehicle", "dbw", "--count", n,
                               "--duration", str(LISTEN_S))),
            ("record", invehicle("record", "--bus", listen, "-o", str(record), "--count", n,
                                 "--duration", str(LISTEN_S))),
        ], vcan_iface, folder)
        started += [candump, dump, recorder]
        start = time.monotonic()
        run(one_cpu(["canplayer", "-I", str(log), f"{vcan_iface}=can0"]), timeout=patience_s(300))
        canplayer_s = time.monotonic() - start
        for proc in (candump, dump, recorder):
            assert proc.wait(timeout=patience_s(300)) == 0, f"{proc.name}: {proc.err()[-2000:]}"
        behind = time.monotonic() - start - canplayer_s  # how long the readers took to catch up
        cantools.feed(record.read_bytes())  # invehicle's recording -> cantools
        readers = {
            "cantools": cantools,
            "decode": spawn("decode", invehicle("decode", str(candump.stdout), "--vehicle", "dbw",
                                                "--channel", vcan_iface, "-o",
                                                str(folder / "decode.jsonl"), "--stats",
                                                str(folder / "decode.stats.json")), folder),
        }
        started.append(readers["decode"])
        yield Playback(folder, log, sent, candump, dump, record, canplayer_s, behind, readers)
    finally:  # also when the playback failed: nothing may outlive the module
        for proc in started:
            proc.stop()


def test_canplayer_plays_the_generated_drive_and_candump_captures_it_exactly(
        playback, vcan_iface, record_property):
    """invehicle -> can-utils (canplayer reads sim's can.log) and can-utils -> invehicle."""
    got = read_frames(playback.candump.stdout)
    assert not (problem := first_mismatch(playback.sent, got)), problem
    assert {f.channel for f in got} == {vcan_iface}
    t = timing(playback.sent, got)
    record_property("vcan", (
        f"canplayer: the generated drive's {len(got)} frames ({t['log_span']:.1f} s) captured "
        f"by candump in order; {timing_text(t)}; canplayer took {playback.canplayer_s:.1f} s, "
        f"the readers (candump, invehicle dump, invehicle record) were done "
        f"{playback.behind_s:.1f} s after it"))
    # canplayer measures no lateness of its own: its offsets are reported (docs/vcan.md), and
    # what this run can check of its timing is that the capture fits in its lifetime
    check_within_lifetime("canplayer", t, playback.canplayer_s)


def test_invehicle_dump_decodes_the_drive_live_with_zero_rejections(playback):
    """The live decode on socketcan equals the offline decode of the file, frame by frame."""
    lines = playback.dump.out().splitlines()
    n = len(playback.sent)
    assert len(lines) == n
    wire = [line.split()[2] for line in lines]  # ID#DATA of candump's format
    assert wire == [f"{f.can_id:03X}#{f.data.hex().upper()}" for f in playback.sent]
    assert all(line.endswith("  ok") for line in lines), next(
        line for line in lines if not line.endswith("  ok"))
    offline = StateStream(load_profile("dbw"))
    for _ in decode_log(playback.log, offline):
        pass
    summary = playback.dump.err().strip().splitlines()[-1]
    assert summary == f"{n} frames, {n} shown; {summary_line(offline.stats())}"
    assert "rejected: none" in summary and "anomalies: none" in summary


def test_invehicle_record_equals_candump_to_the_microsecond(playback):
    """Both read the same kernel receive timestamps; the files must agree frame for frame."""
    ours, theirs = read_frames(playback.record), read_frames(playback.candump.stdout)
    assert not (problem := first_mismatch(theirs, ours)), problem
    worst = max(abs(a.t - b.t) for a, b in zip(ours, theirs, strict=True))
    assert worst <= 2e-6, f"timestamps differ by up to {worst * 1e6:.1f} us"


def test_log2asc_and_asc2log_read_invehicle_files_and_invehicle_reads_theirs(playback, vcan_iface):
    """can-utils converts invehicle's recording to ASC and back; invehicle reads both."""
    asc, back = playback.folder / "record.asc", playback.folder / "back.log"
    run(["log2asc", "-I", str(playback.record), "-O", str(asc), vcan_iface],
        timeout=patience_s(120))
    run(["asc2log", "-I", str(asc), "-O", str(back)], timeout=patience_s(120))
    recorded = read_frames(playback.record)
    for path in (asc, back):
        frames = read_frames(path)
        assert not (problem := first_mismatch(recorded, frames)), f"{path.name}: {problem}"
    # ASC keeps times relative to the first frame: the recording's timeline, to the microsecond
    frames = read_frames(asc)
    drift = max(abs((a.t - frames[0].t) - (b.t - recorded[0].t))
                for a, b in zip(frames, recorded, strict=True))
    assert drift <= 2e-6


def _dump_signals(line: str) -> tuple[str, dict[str, float]]:
    cols = line.split("  ")  # candump text, message + signals, verdict
    name, *pairs = cols[1].split(" ")
    sigs = {}
    for pair in pairs:
        if "=" in pair:
            key, value = pair.split("=")
            sigs[key] = float(value)
    return name, sigs


def test_cantools_decodes_the_invehicle_recording_like_invehicle_dump(playback):
    """invehicle -> cantools: ``python -m cantools decode dbc/dbw.dbc`` on our .log file."""
    proc = playback.file_readers["cantools"]
    assert proc.wait(timeout=patience_s(300)) == 0, proc.err()
    decoded = [cantools_line(line) for line in proc.out().splitlines()]
    assert len(decoded) == len(playback.sent) and all(decoded), proc.out()[:500]
    live = [_dump_signals(line) for line in playback.dump.out().splitlines()]
    for i, (match, (name, sigs)) in enumerate(zip(decoded, live, strict=True)):
        theirs = cantools_signals(match["sigs"])
        assert match["name"] == name and theirs.keys() == sigs.keys(), (i, match[0])
        for key, value in sigs.items():  # dump prints %g: six significant digits
            assert theirs[key] == pytest.approx(value, rel=1e-5, abs=1e-9), (i, key)


def test_invehicle_decode_reads_the_candump_capture_like_the_original(playback, vcan_iface):
    """can-utils -> invehicle: ``invehicle decode`` of candump's file = decode of the drive."""
    proc = playback.file_readers["decode"]
    assert proc.wait(timeout=patience_s(300)) == 0, proc.err()
    stats = json.loads((playback.folder / "decode.stats.json").read_text())
    records = [json.loads(line) for line in
               (playback.folder / "decode.jsonl").read_text().splitlines()]
    offline = StateStream(load_profile("dbw"))
    reference = [u for _m, _v, updates in decode_log(playback.log, offline) for u in updates]
    assert [(r["field"], r["value"], r["message"]) for r in records] == [
        (u.field, u.value, u.message) for u in reference]
    assert {r["channel"] for r in records} == {vcan_iface}
    # The capture's clock is the guest kernel's: where the starved guest held canplayer back
    # for longer than AHEAD_S, its file has a silence the generated log does not, and decode
    # names it a (forward) clock step; that many, counted from the capture's own times, and
    # nothing else may differ.
    captured = [f.t for f in read_frames(playback.candump.stdout)]
    silences = sum(b - a > AHEAD_S for a, b in itertools.pairwise(captured))
    expected = json.loads(json.dumps(offline.stats()))
    assert expected["anomalies"] == {}, expected  # the generated drive has no clock step
    expected["anomalies"] = {"clock_step": silences} if silences else {}
    assert stats == expected and stats["rejected"] == {}
