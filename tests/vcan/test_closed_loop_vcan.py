"""The runtime and the simulated plant as separate processes on a real vcan bus.

See :mod:`.loop` for what runs (``invehicle run`` and ``invehicle sim run``, started with the
session because the runtime's start-up takes minutes in the emulated guest). Judged here:
candump, the independent witness, captured the runtime's SteerCmd stream; ``python -m
cantools decode dbc/dbw.dbc`` decodes every captured command; each passes invehicle's own E2E
checks; the commands the runtime logged as sent are exactly the frames the kernel carried; the
plant's kit received every one and accepted them all (no bad CRC, no bad counter); the runtime
read the plant's state through its kernel filters (nothing else reached it), every frame as
the plant sent it; it ran the ONNX engine (no torch in the guest) on the plant's camera
stream, engaged and steered: SteerCmd frames with ENABLE=1 on the wire, the kit engaged by
them (its own engagement count, ENABLED in its SteerReport1), following exactly the angles the
runtime commanded with ENABLE=1, the wheel moving towards them; and the last frame, after
SIGTERM, is ENABLE=0.

Not judged: the 50 Hz, nor that the runtime read every frame. Beside the other tests the
emulated guest starves both processes (the plant reported 13-35 s of stalls, the runtime a
command jitter p99 of 40-300 ms and 10-42 commands/s, and it read a fraction of the plant's
frames), so the rate is reported, not required. What is required of the timing holds at any
speed: every command the runtime counted as sent is on the bus, each inside its own tick's
send window, and every silence of the commander is one its own lateness record explains
(:func:`.helpers.check_commander_gaps`: a hung or dead commander fails, a starved one does
not); the runtime's timing and losslessness are measured where they mean something, by
tests/hil on the host.
"""

from __future__ import annotations

import functools
import json
import tomllib

import can
import cantools
import pytest

from invehicle.bus.validate import DecodedFrame, FrameValidator
from invehicle.paths import dbc_dir
from invehicle.vehicle.profile import load_profile

from .helpers import (
    cantools_line,
    cantools_signals,
    check_commander_gaps,
    commander_ticks,
    first_mismatch,
    in_stamp_order,
    read_frames,
)
from .loop import CAMERA_FPS, CMD_ID, MAX_RUN_S, ClosedLoop

pytestmark = pytest.mark.vcan
REPORT_ID = 0x100  # SteerReport1: the kit's state (ENABLED), the angle it follows, the wheel's


@functools.cache
def _dbw_dbc() -> cantools.database.Database:
    return cantools.database.load_file(dbc_dir() / "dbw.dbc")


def cantools_report(data: bytes) -> dict:
    """One SteerReport1 decoded by cantools itself (raw flags, scaled angles)."""
    return _dbw_dbc().decode_message(REPORT_ID, data, decode_choices=False)


def _in_order_within(small: list, big: list) -> bool:
    """``small`` is ``big`` with some items left out (order kept)."""
    it = iter(big)
    return all(any(x == y for y in it) for x in small)


def test_runtime_commands_on_vcan_are_captured_decoded_and_accepted_by_the_plant(
        closed_loop: ClosedLoop, record_property):
    loop = closed_loop
    # its own bounds: the plant's and the runtime's start-up waits, the run until engaged, the
    # stop (the thread ends by then)
    loop.wait(timeout=2 * loop.ready_wait + MAX_RUN_S + 180)
    tails = "\n".join(f"--- {n} ---\n{p.err()[-1500:]}" for n, p in loop.procs.items())
    assert loop.error is None, f"{loop.error}\n{tails}"
    assert loop.rc == {"runtime": 0, "plant": 0}, tails
    summary = json.loads((loop.run_dir / "summary.json").read_text())
    plant = json.loads((loop.folder / "plant.json").read_text())

    # candump's kernel filter: SteerCmd only; in the order sent (helpers.in_stamp_order)
    captured = in_stamp_order(read_frames(loop.capture))
    ticks = commander_ticks(loop.run_dir)
    # every command the runtime counts as sent (its ticks and stop's final ENABLE=0) is there
    assert len(captured) == sum(ticks.sent) == summary["commander"]["sent"] >= 2, (
        len(captured), sum(ticks.sent), summary["commander"])
    assert {f.can_id for f in captured} == {CMD_ID}
    rate = (len(captured) - 1) / (captured[-1].t - captured[0].t)
    validator = FrameValidator(load_profile("dbw").codec(), channels=None)
    verdicts = [validator.check(can.Message(timestamp=f.t, arbitration_id=f.can_id,
                                            is_extended_id=f.extended, data=f.data))
                for f in captured]
    assert all(isinstance(v, DecodedFrame) for v in verdicts), validator.health.as_dict()

    cantools = loop.procs["cantools"]
    assert cantools.wait(timeout=300) == 0, cantools.err()
    decoded = [cantools_line(line) for line in cantools.out().splitlines()]
    assert len(decoded) == len(captured) and all(m and m["name"] == "SteerCmd" for m in decoded)
    decoded.sort(key=lambda m: float(m["t"]))  # candump's lines, in stamp order as captured
    signals = [cantools_signals(m["sigs"]) for m in decoded]
    assert [m["wire"] for m in decoded] == [f"{f.can_id:03X}#{f.data.hex().upper()}"
                                             for f in captured]
    assert all(s["CMD_TYPE"] == 2 for s in signals)  # angle commands, as the profile says
    assert signals[-1]["ENABLE"] == 0  # a clean stop ends disabled
    assert [int(sig["ENABLE"]) for sig in signals] == [e for e, ok in
                                                   zip(ticks.enable, ticks.sent, strict=True) if ok]
    period = summary["commander"]["period_ms"] / 1e3
    gaps = check_commander_gaps([f.t for f in captured], ticks, period)  # a live commander

    logged = read_frames(loop.run_dir / "bus.log")
    ours = [f for f in logged if f.can_id == CMD_ID]
    assert not (problem := first_mismatch(ours, captured)), problem
    assert {f.can_id for f in logged} == {CMD_ID, 0x100, 0x107}  # kernel filters: state only
    # What reached the runtime is what the plant sent, in order, nothing altered. A starved
    # reader loses frames (its socket overflows), and a 2-bit rolling counter that comes round
    # to the same value after a loss is a repeat to the kit's rule: bad_counter is the only
    # rejection such a loss can cause, and the only one allowed here. "In order" is by the
    # kernel's receive stamps (helpers.in_stamp_order); the estimator drops and counts a frame
    # handed over after a newer one (out_of_order).
    received = in_stamp_order(f for f in logged if f.can_id != CMD_ID)
    state = [(f.can_id, f.data) for f in received]
    plant_log = [f for f in read_frames(loop.folder / "plant.can.log") if f.can_id != CMD_ID]
    sent = [(f.can_id, f.data) for f in plant_log]
    assert state and _in_order_within(state, sent), "the runtime got frames the plant never sent"
    meanwhile = sum(1 for f in plant_log if captured[0].t <= f.t <= captured[-1].t)
    rejected = summary["reader"]["rejected"]
    assert set(rejected) <= {"bad_counter"}, rejected
    kit = plant["kit"]
    assert plant["plant"]["rx_frames"] == len(captured) == kit["valid"], plant["plant"]
    assert plant["bad_crc"] == 0 and plant["bad_rc"] == 0, kit
    engine = tomllib.loads((loop.run_dir / "run.toml").read_text())["model"]["engine"]
    assert engine == "onnx"  # the released model's export: no torch in the guest's runtime

    # It engaged and steered: what the kit did, from the plant's own log of its reports.
    enabled_cmds = {round(s["CMD_ANGLE"], 1) for s in signals if s["ENABLE"] == 1}
    assert summary["engaged_s"] > 0 and enabled_cmds, (summary["engaged_s"], summary["faults"])
    assert kit.get("engagements", 0) >= 1, kit
    reports = [(f.t, cantools_report(f.data)) for f in read_frames(loop.folder / "plant.can.log")
               if f.can_id == REPORT_ID]
    enabled = [(t, r) for t, r in reports if r["ENABLED"] == 1]
    following = [r for _, r in enabled]
    assert following, "the kit never reported ENABLED"
    echoed = {round(r["CMD_ANGLE"], 1) for r in following}
    assert echoed <= enabled_cmds, sorted(echoed - enabled_cmds)[:10]  # only what was sent
    off = sorted(abs(r["ANGLE"] - r["CMD_ANGLE"]) for r in following)
    median_off = off[len(off) // 2]
    # The wheel went where it was told: from one ENABLED report to the next (10 ms apart, 50 ms
    # at most) it moves towards the command whenever it is 1 deg or more away. How close it gets
    # is no fixed number here: the kit's column lags and is rate-limited, the starved guest's
    # engagements last tens to hundreds of milliseconds, and short ones that fall on a curve end
    # far off (median offsets of 0.3-5.8 deg in fresh-clone runs on 2026-12-25; in the 5.8 one
    # the wheel moved towards the command in 50 of 50 such steps).
    moves = [(b["ANGLE"] - a["ANGLE"]) * (a["CMD_ANGLE"] - a["ANGLE"])
             for (ta, a), (tb, b) in zip(enabled, enabled[1:], strict=False)
             if tb - ta <= 0.05 and abs(a["CMD_ANGLE"] - a["ANGLE"]) >= 1.0]
    towards = sum(move > 0 for move in moves)
    assert moves or median_off < 1.0, (median_off, len(following))  # nothing to judge: on it
    assert towards >= 0.9 * len(moves), (median_off, towards, len(moves))
    assert plant["plant"]["frames_published"] > 0 and summary["frames"]["predictions"] > 0
    record_property("vcan", (
        f"closed loop on {loop.iface}: the runtime was up {loop.ready_after:.0f} s after start "
        f"({engine} engine, imports and the model in the emulated guest), then ran "
        f"{loop.ran_s:.0f} s on {CAMERA_FPS} camera frames/s "
        f"({summary['frames']['predictions']} predictions); "
        f"candump captured "
        f"{len(captured)} SteerCmd ({rate:.1f}/s, longest gap {gaps['max_gap_s']:.2f} s, "
        f"tick lateness up to {gaps['max_lateness_s']:.2f} s: the guest starves the 50 Hz "
        f"commander; every gap explained by its record with {gaps['margin_s'] * 1e3:.1f} ms to "
        f"spare at the tightest, row {gaps['tightest_row']} of {gaps['rows']}), all decoded "
        f"by cantools, accepted by invehicle's checks and "
        f"equal to the runtime's own bus.log; plant kit {kit}; the runtime read {len(state)} "
        f"state frames of the {meanwhile} the plant sent while it ran (in order, unaltered; "
        f"rejected {rejected}), "
        f"engaged {summary['engaged_s']} s ({kit.get('engagements', 0)} kit engagements, "
        f"{len(following)} SteerReport1 ENABLED, wheel within {median_off:.1f} deg of the "
        f"command at the median, moving towards it in {towards} of {len(moves)} steps 1 deg "
        f"or more away; {len(enabled_cmds)} distinct ENABLE=1 angles); runtime "
        f"faults {summary['faults']}"))
