"""``invehicle replay`` of the real Toyota log onto vcan0, recorded by can-utils' candump.

The slice (the first 2.5 s of both channels of the comma2k19 RAV4 log, about 5,650 frames,
2,260 frames/s with bursts of up to 73 frames in 10 ms) is played with both logged channels
mapped onto vcan0, while ``candump -L`` records the interface. candump's file, read back by
the project's LogReader, must hold every frame in order with the same IDs, DLCs and payloads,
on a timeline that follows the log's (kernel receive times against log times / speed) as
closely as the player's own measured lateness says it can: every frame's offset and the drift
within its largest lateness, the end within its end error (:func:`.helpers.check_player_timing`;
the absolute figures are reported). A starved guest makes the player late, which it measures;
a schedule that is not the log's fails.

Speed 0.1, because the player is Python in an emulated CPU whose speed swings threefold with
the host's load: flat out, ``invehicle replay`` sent 1,216 frames/s in the guest at host load
6, and only ~335 frames/s in a run at a heavier moment (2026-12-12), so speed 1 (2,260
frames/s) would only measure the emulation; at 0.25 and 0.2 it ended 0.3-8.5 s late. At 0.1
(226 frames/s, 25 s) it keeps time even then; on real hardware the same test passes at any
speed (``INVEHICLE_VCAN_REPLAY_SPEED``).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from .helpers import (
    check_player_timing,
    first_mismatch,
    invehicle,
    read_frames,
    replay_summary,
    run,
    start_listening,
    timing,
    timing_text,
)

pytestmark = pytest.mark.vcan

SPEED = float(os.environ.get("INVEHICLE_VCAN_REPLAY_SPEED", "0.1"))


def test_replay_of_the_real_log_is_captured_by_candump_frame_for_frame(
        vcan_iface, rav4_slice, tmp_path, record_property):
    log = Path(rav4_slice["path"])
    sent = read_frames(log)
    assert len(sent) == rav4_slice["frames"] and {f.channel for f in sent} == {"can0", "can1"}
    # -n: candump exits by itself after the last frame; -r: a receive buffer that outlasts any
    # stall of the emulated guest (candump records here; it is not what is under test)
    [candump] = start_listening(
        [("candump.log", ["candump", "-L", "-n", str(len(sent)), "-r", str(8 << 20), vcan_iface])],
        vcan_iface, tmp_path)
    try:
        start = time.monotonic()
        # --allow-commands: the real log carries 0x210, which is dbw's SteerCmd ID, and every
        # frame of it is to cross the bus here (a test bus, nothing steers)
        replay = run(invehicle("replay", str(log), "--bus", f"socketcan:{vcan_iface}",
                               "--map", f"{vcan_iface}=can0", "--map", f"{vcan_iface}=can1",
                               "--speed", str(SPEED), "--allow-commands", "-q"), timeout=300)
        wall = time.monotonic() - start
        # the player's own account first: a frame it could not send is not candump's to miss
        assert " 0 send errors" in replay.stderr, replay.stderr[-3000:]
        own = replay_summary(replay.stderr)
        assert own["sent"] == len(sent), replay.stderr[-3000:]
        try:
            candump.wait(timeout=60)
        except AssertionError as exc:
            lines = len(candump.stdout.read_text(errors="replace").splitlines())
            raise AssertionError(f"{exc}; it has {lines} of the {len(sent)} frames the player "
                                 f"sent ({replay.stderr.strip().splitlines()[-1]})") from None
    finally:
        candump.stop()
    got = read_frames(candump.stdout)
    assert not (problem := first_mismatch(sent, got)), problem
    assert {f.channel for f in got} == {vcan_iface}
    t = timing(sent, got, SPEED)
    record_property("vcan", (
        f"replay: {len(sent)} real RAV4 frames ({t['log_span']:.1f} s, can0+can1 -> "
        f"{vcan_iface}, speed {SPEED:g}) all captured by candump in order; {timing_text(t)}, "
        f"end {t['end'] * 1e3:+.1f} ms; invehicle replay took {wall:.1f} s incl. start-up "
        f"and said: {replay.stderr.strip().splitlines()[-1]}"))
    check_player_timing("invehicle replay", t, own["max_late_s"], own["end_error_s"])
