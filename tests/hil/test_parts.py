"""The runtime's own parts, in one process and without a bus (fast, no marker).

They sit beside the HIL tests, which run the same parts end to end; here each rule is pinned
down on its own: which command a frame's latency belongs to, the E2E peak between two ticks,
and what the run folder leaves on disk (including a torn line and NaN in the summary).
"""

from __future__ import annotations

import json
import math
import time

import can

from invehicle.bus.codec import FrameEncoder
from invehicle.control.commander import SentCommand
from invehicle.control.limits import load_safety_config
from invehicle.control.safety import EngageState, Safety, SteerCommand
from invehicle.runtime.latency import CommandMatcher, percentiles
from invehicle.runtime.pipeline import E2EWatch, Runtime
from invehicle.runtime.report import read_table
from invehicle.runtime.runfolder import FRAME_COLUMNS, RunFolder
from invehicle.vehicle.live import VehicleReader

from .helpers import PROFILE

REPORT = {"ANGLE": 1.5, "LIMITING_VALUE": 0, "LIMITING_RATE": 0, "CMD_TYPE": 2, "CMD_ANGLE": 0,
          "TORQUE": 0, "EXTERNAL_CONTROL": 0, "OVERRIDE_ACTIVE": 0, "OVERRIDE_OTHER": 0,
          "OVERRIDE_LATCHED": 0, "READY": 1, "ENABLED": 0, "FAULT": 0, "TIMEOUT": 0, "BAD_CRC": 0,
          "BAD_RC": 0}


def _sent(t: float, enable: bool = True, ok: bool = True) -> SentCommand:
    cmd = SteerCommand(t, enable, 3.0, EngageState.ENGAGED, (), 3.5)
    return SentCommand(t, cmd, can.Message(arbitration_id=0x210, data=bytes(8)), ok, 0.0)


def test_a_frame_belongs_to_the_first_command_that_carried_its_prediction():
    rows = []
    matcher = CommandMatcher(rows.append)
    for t in (100.00, 100.05):
        matcher.expect(t, {"t_frame": t, "t_received": t + 0.005, "t_predicted": t + 0.008})
    matcher.sent(_sent(100.06, ok=False), 100.0601, 100.05)  # a failed send carries nothing
    assert rows == []
    matcher.sent(_sent(100.07), 100.0702, 100.05)
    matcher.sent(_sent(100.09), 100.0902, 100.05)  # the second command: not the first
    assert [r["t_frame"] for r in rows] == [100.00, 100.05]
    superseded, carried = rows
    assert superseded["flags"] == "superseded" and "cmd_t" not in superseded
    assert carried["cmd_t"] == 100.0702 and carried["cmd_enable"] is True
    assert math.isclose(carried["lat_total_ms"], 20.2, abs_tol=1e-6)
    assert math.isclose(carried["lat_tick_ms"], 12.2, abs_tol=1e-6)
    assert math.isclose(carried["lat_share_ms"], 15.2, abs_tol=1e-6)  # receipt -> command
    matcher.expect(100.10, {"t_frame": 100.10, "t_received": 100.105, "t_predicted": 100.11})
    matcher.flush()
    assert rows[-1]["flags"] == "not_commanded"
    assert matcher.counts == {"commanded": 1, "superseded": 1, "not_commanded": 1}


def test_e2e_peak_between_two_ticks_is_seen_although_a_good_frame_reset_the_run():
    reader = VehicleReader(PROFILE, clock=time.time)
    watch = E2EWatch(reader, PROFILE.watched_messages)
    reader.subscribe(watch.on_verdict)
    encoder = FrameEncoder(PROFILE.codec())
    t = time.time()

    def feed(msg: can.Message) -> None:
        reader.on_message_received(msg)

    feed(encoder.frame("SteerReport1", REPORT, t))
    assert watch.take(reader.health().e2e_failure_runs) == (0, 0)
    good = encoder.frame("SteerReport1", REPORT, t + 0.01)
    bad = bytes([good.data[0] ^ 0x5A]) + bytes(good.data[1:])
    for k in range(6):
        feed(can.Message(timestamp=t + 0.011 + k * 1e-4, arbitration_id=good.arbitration_id,
                         data=bad, is_extended_id=False))
    feed(good)  # the run is back to 0 before the tick reads it
    assert reader.health().e2e_failure_runs == {}
    # the commander's one-period check looks without taking: the next tick still sees it
    assert watch.peek(reader.health().e2e_failure_runs) == (6, 6)
    assert watch.peek(reader.health().e2e_failure_runs) == (6, 6)
    assert watch.take(reader.health().e2e_failure_runs) == (6, 6)
    # the run peak is reported once per episode; the window still holds the six failures
    assert watch.take(reader.health().e2e_failure_runs) == (0, 6)


def test_e2e_window_counts_four_bad_one_good_which_never_makes_a_run_of_five():
    reader = VehicleReader(PROFILE, clock=time.time)
    watch = E2EWatch(reader, PROFILE.watched_messages, window=50)
    reader.subscribe(watch.on_verdict)
    encoder = FrameEncoder(PROFILE.codec())
    t = time.time()
    peaks = []
    for k in range(20):  # 100 frames: 4 bad, 1 good, repeated
        for j in range(5):
            good = encoder.frame("SteerReport1", REPORT, t + (5 * k + j) * 1e-3)
            if j < 4:
                good = can.Message(timestamp=good.timestamp, arbitration_id=good.arbitration_id,
                                   data=bytes([good.data[0] ^ 0x5A]) + bytes(good.data[1:]),
                                   is_extended_id=False)
            reader.on_message_received(good)
        peaks.append(watch.take(reader.health().e2e_failure_runs))
    assert max(run for run, _ in peaks) == 4  # the consecutive limit (5) is never reached
    assert peaks[-1][1] == 40  # 40 of the last 50 frames failed: the window trips


def test_run_folder_files_read_back_and_survive_a_torn_line(tmp_path):
    folder = RunFolder(tmp_path, summary=lambda: {"x": math.nan, "latency_p99_ms": 12.5},
                       flush_s=0.05, summary_s=0.05).start()
    for k in range(5):
        folder.frame({"capture_ns": 10**18 + k, "t_frame": 1.7e9 + k / 20,
                      "lat_total_ms": 20.0 + k, "flags": "gap" if k else ""})
    folder.command({"t": 1.7e9, "enable": True, "angle_deg": 1.0}, None)
    folder.transition({"t": 1.7e9, "from": "ready", "to": "engaged", "reason": "auto-engage"})
    time.sleep(0.3)
    summary = json.loads((tmp_path / "summary.json").read_text())  # written while running
    assert summary["x"] is None and summary["latency_p99_ms"] == 12.5
    folder.close()
    with open(tmp_path / "frames.csv", "a") as fh:
        fh.write("123,4")  # what a kill mid-write leaves
    frames = read_table(tmp_path / "frames.csv")
    assert frames.rows == 5 and frames.torn == 1
    assert list(frames["lat_total_ms"]) == [20.0, 21.0, 22.0, 23.0, 24.0]
    assert frames["t_frame"][1] == 1.7e9 + 0.05  # microseconds kept
    header = (tmp_path / "frames.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == FRAME_COLUMNS
    assert json.loads((tmp_path / "transitions.jsonl").read_text())["to"] == "engaged"
    assert folder.counts["frames"] == 5 and folder.counts["commands"] == 1


def test_percentiles_ignore_missing_values():
    assert percentiles([]) == {"n": 0}
    out = percentiles([1.0, None, math.nan, 3.0])
    assert out["n"] == 2 and out["p50"] == 2.0 and out["max"] == 3.0


def test_a_worker_thread_that_raises_is_counted_and_logged(caplog):
    """A bug in the camera or model thread ends that thread, but not silently: it is counted
    (summary.json) and logged with its traceback; the safety layer then faults on the
    input's timeout (tested end to end by the fault tests)."""
    from collections import Counter
    from types import SimpleNamespace

    from invehicle.runtime.pipeline import Runtime

    def broken() -> None:
        raise ZeroDivisionError("a bug")

    fake = SimpleNamespace(counts=Counter(), _died={})
    Runtime._guarded(fake, "model", broken)
    assert fake.counts["thread_died"] == 1
    assert fake._died == {"model": "ZeroDivisionError: a bug"}  # what the supervisor reports
    assert "the model thread died" in caplog.text and "ZeroDivisionError" in caplog.text


def test_the_commanders_check_between_ticks_takes_nothing_from_the_next_tick(tmp_path):
    """Runtime._peek_inputs (the one-period check after an early tick) sees a bus error and
    the E2E peak as the next tick will, and leaves both for that tick to act on."""
    bus = can.Bus(interface="virtual", channel=f"peek-{time.monotonic_ns()}")
    safety = Safety(load_safety_config(auto_engage=True), PROFILE.override_torque)
    runtime = Runtime(PROFILE, bus, None, None, safety, RunFolder(tmp_path / "run"))
    try:
        assert runtime.commander.early_s == safety.config.early_s > 0
        assert runtime.commander.hold_s == safety.config.hold_s > 0  # the runtime holds too
        runtime.reader.subscribe(runtime.e2e.on_verdict)  # as Runtime.start wires it
        encoder = FrameEncoder(PROFILE.codec())
        t = time.time()
        good = encoder.frame("SteerReport1", REPORT, t)
        runtime.reader.on_message_received(good)
        bad = bytes([good.data[0] ^ 0x5A]) + bytes(good.data[1:])
        for k in range(6):
            runtime.reader.on_message_received(can.Message(
                timestamp=t + 0.001 + k * 1e-4, arbitration_id=good.arbitration_id, data=bad,
                is_extended_id=False))
        runtime.reader.on_message_received(encoder.frame("SteerReport1", REPORT, t + 0.002))
        runtime.reader.on_error(can.CanError("interface down"))
        now = time.time()
        for _ in range(2):  # looking twice changes nothing
            peeked = runtime._peek_inputs(now)
            assert peeked.e2e_failure_run == 6 and peeked.bus_error_t == now
        taken = runtime._inputs(now)  # the tick itself still gets both
        assert taken.e2e_failure_run == 6 and taken.bus_error_t == now
        after = runtime._peek_inputs(now + 0.01)  # ... and, having acted, only once
        assert after.e2e_failure_run == 0 and after.bus_error_t == now
    finally:
        runtime.folder.close()
        bus.shutdown()
