"""Bad time, a broken commander, a speed-cap drop and hidden E2E failures, on a real loop.

One closed loop over a real multi-process bus (a host-local udp_multicast group of this
test's own): the plant (``invehicle sim run``), the runtime with switchable faults
(faulty_runtime.py), a bus recorder (``invehicle record``) and, for the E2E pattern, an
injector process (injector.py). Each fault is injected once the runtime has been ENGAGED for
a second, held for about a second, then cleared:

* ``future_one``: one camera frame stamped an hour ahead. It must be dropped and counted
  (``future``), and must not stop the frames after it (it once made every later frame
  "out of order", freezing the prediction while steering went on);
* ``future_frames``: every frame stamped an hour ahead: the camera watchdog must fire;
* ``encode_error``: every ENABLE=1 frame fails to encode: the same tick must put ENABLE=0 on
  the bus and fault with ``commander_error``;
* ``speed_x4``: VehicleVelocity reports four times the speed (valid CRC): the speed cap drops
  under the command, which must then ramp within the rate limit, never jump;
* ``four_bad``: four CRC-corrupted copies after every genuine SteerReport1, which never
  makes five failures in a row: the window count must fault.

Timing is asserted in frames, which holds at any machine speed: the first SteerCmd after a
fault the commander itself detects is ENABLE=0; for faults that arrive through the bus or the
camera, at most ``1 + ceil(p99 tick lateness / period)`` ENABLE=1 frames may follow the
fault's first moment (the tick in flight, plus the lateness this very run measured).
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from invehicle.bus.logio import LogReader
from invehicle.bus.validate import FrameValidator
from invehicle.control.limits import load_safety_config
from invehicle.runtime.report import read_table

from .conftest import note
from .helpers import (
    CMD_ID,
    CMD_SPEC,
    CODEC,
    REPORT_ID,
    BusLog,
    Procs,
    bus_spec,
    cli,
    events,
    script,
    send_signal,
    transitions,
    wait_engaged,
)

pytestmark = [pytest.mark.hil, pytest.mark.slow]

HOLD_S = 1.0
SEED = 1301
ATTEMPTS = 3
SAFETY = load_safety_config()
PERIOD_S = SAFETY.command_period_s
STEP_DEG = SAFETY.limits.max_rate_deg_s * PERIOD_S
QUANTUM_DEG = 0.1  # CMD_ANGLE's DBC resolution
TOGGLES = {"future_frames": 0, "future_one": 1, "encode_error": 2, "speed_x4": 3}
EXPECTED = {
    "future_frames": {"camera_timeout", "prediction_timeout"},
    "encode_error": {"commander_error"},
    "four_bad": {"e2e_failures"},
}


@pytest.fixture(scope="module")
def loop(tmp_path_factory, checkpoint):
    tmp = tmp_path_factory.mktemp("failsafe")
    bus = bus_spec()
    cam = f"ipc://{tmp}/cam.sock"
    run_dir = tmp / "run"
    procs = Procs(tmp)
    out = {"tmp": tmp, "run": run_dir, "procs": procs, "faults": {}}
    try:
        procs.spawn("recorder", cli("record", "--bus", bus, "-o", str(tmp / "bus.log")))
        runtime = procs.spawn("runtime", script("faulty_runtime.py", bus, f"zmq:{cam}",
                                                str(checkpoint), str(run_dir),
                                                str(tmp / "events.jsonl"), "400"), ready=True)
        procs.spawn("plant", cli("sim", "run", "--bus", bus, "--camera-out", f"zmq:{cam}",
                                 "--seed", str(SEED), "--duration", "400", "--size", "320x240",
                                 "--realtime", "--report", str(tmp / "plant.json")))
        wait_engaged(run_dir, HOLD_S, 90, procs)
        _sequence(out, procs, runtime, bus, tmp)
        out["runtime_rc"] = procs.stop("runtime", signal.SIGINT)
        procs.stop("plant", signal.SIGINT)
        procs.stop("recorder", signal.SIGINT)
        out["bus"] = BusLog.read(tmp / "bus.log")
        out["commands"] = _commands(tmp / "bus.log")
        out["summary"] = json.loads((run_dir / "summary.json").read_text())
        out["transitions"] = transitions(run_dir)
        out["events"] = events(tmp / "events.jsonl")
        yield out
    finally:
        procs.close()


def _sequence(out: dict, procs: Procs, runtime, bus: str, tmp: Path) -> None:
    def step(name: str, inject, clear, hold: float = HOLD_S) -> None:
        for attempt in range(1, ATTEMPTS + 1):
            since = wait_engaged(out["run"], HOLD_S, 60, procs)
            t_on = inject()
            time.sleep(hold)
            t_off = clear()
            recovered = wait_engaged(out["run"], 0.0, 60, procs)
            first = next((t for t in transitions(out["run"])
                          if t["t"] >= since and t["from"] == "engaged"), None)
            if name not in EXPECTED or (first and _checks(first) & EXPECTED[name]):
                break
            note(f"{name}: attempt {attempt} disturbed ({first and first['reason']}); again")
        out["faults"][name] = {"on": t_on, "off": t_off, "recovered": recovered,
                               "attempts": attempt, "first_exit": first, "since": since}

    def toggle(name: str):
        return lambda: send_signal(runtime, signal.SIGRTMIN + TOGGLES[name])

    step("future_one", toggle("future_one"), time.time)
    for name in ("future_frames", "encode_error", "speed_x4"):
        step(name, toggle(name), toggle(name))

    def inject() -> float:
        t = time.time()
        procs.spawn("four_bad", script("injector.py", bus, "four_bad", str(HOLD_S),
                                       str(tmp / "four_bad.json")), ready=True)
        return t

    def clear() -> float:
        procs.procs["four_bad"].wait(30)
        return time.time()

    step("four_bad", inject, clear, hold=0.0)


def _checks(transition: dict) -> set[str]:
    return {part.split(":", 1)[0] for part in transition["reason"].split("; ")}


def _commands(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every SteerCmd on the bus: receive time, ENABLE, CMD_ANGLE (deg)."""
    t, enable, angle = [], [], []
    for msg in LogReader(path):
        if msg.arbitration_id == CMD_ID:
            sig = CMD_SPEC.message.decode(bytes(msg.data), decode_choices=False)
            t.append(msg.timestamp)
            enable.append(int(sig["ENABLE"]))
            angle.append(float(sig["CMD_ANGLE"]))
    return np.asarray(t), np.asarray(enable), np.asarray(angle)


def _first_event(r: dict, fault: str, after: float) -> float | None:
    first = [e["t"] for e in r["events"] if e["event"] == "first" and e["fault"] == fault
             and e["t"] >= after - 0.5]
    return min(first) if first else None


def _allowed_late_frames(r: dict) -> int:
    """ENABLE=1 frames that may follow a fault arriving from outside the commander: the tick
    in flight, plus as many periods as this run's own p99 tick lateness."""
    p99_ms = r["summary"]["commander"]["lateness"].get("p99_ms", 0.0)
    return 1 + math.ceil(p99_ms / 1e3 / PERIOD_S)


def _enabled_frames_before_disable(r: dict, t_fault: float) -> int:
    t, enable, _ = r["commands"]
    after = np.flatnonzero(t >= t_fault)
    assert after.size, "no SteerCmd after the fault"
    off = after[enable[after] == 0]
    assert off.size, "no ENABLE=0 after the fault"
    return int((enable[after[0]:off[0]] == 1).sum())


def test_one_future_frame_is_dropped_and_the_frames_after_it_flow(loop):
    f = loop["faults"]["future_one"]
    t_first = _first_event(loop, "future_one", f["on"])
    assert t_first is not None, loop["procs"].tail("runtime")
    assert loop["summary"]["sync"].get("future", 0) >= 1
    frames = read_table(loop["run"] / "frames.csv", text_columns=("flags",))
    later = (frames["t_received"] > t_first) & (frames["t_received"] < t_first + 0.8)
    aligned = later & np.isfinite(frames["t_aligned"])
    note(f"future_one: {int(aligned.sum())} of {int(later.sum())} frames in the 0.8 s after it "
         f"aligned")
    assert aligned.sum() >= 0.75 * later.sum() > 0  # no longer 'out of order' from here on
    exits = [t for t in loop["transitions"] if t_first <= t["t"] <= t_first + 0.8
             and t["from"] == "engaged" and _checks(t) & EXPECTED["future_frames"]]
    assert exits == []  # one dropped frame does not starve the watchdogs


def test_a_stream_of_future_frames_trips_the_camera_watchdog(loop):
    r, f = loop, loop["faults"]["future_frames"]
    t_first = _first_event(r, "future_frames", f["on"])
    assert t_first is not None
    frames = read_table(r["run"] / "frames.csv", text_columns=("flags",))
    good = np.isfinite(frames["t_aligned"]) & (frames["t_received"] < t_first)
    t_watchdog = float(np.max(frames["t_frame"][good])) + SAFETY.camera_timeout_s
    late = _enabled_frames_before_disable(r, t_watchdog)
    note(f"future_frames: {late} ENABLE=1 frames after the camera watchdog's deadline "
         f"(allowed {_allowed_late_frames(r)})")
    assert late <= _allowed_late_frames(r)
    assert r["bus"].enabled_between(t_watchdog + 0.5, f["off"]) == 0
    assert r["summary"]["sync"].get("future", 0) >= 10  # about 20 of them, all counted
    assert _checks(f["first_exit"]) & EXPECTED["future_frames"], f["first_exit"]


def test_an_encode_failure_sends_enable_0_in_the_same_tick_and_faults(loop):
    r, f = loop, loop["faults"]["encode_error"]
    t_fault = _first_event(r, "encode_error", f["on"])
    assert t_fault is not None
    t, enable, _ = r["commands"]
    first_after = np.flatnonzero(t >= t_fault)
    assert first_after.size and enable[first_after[0]] == 0  # the failing tick's own frame
    assert r["bus"].enabled_between(t_fault, f["off"]) == 0
    assert "commander_error" in _checks(f["first_exit"]), f["first_exit"]
    assert "tick failed: ValueError: injected" in f["first_exit"]["reason"]
    assert r["summary"]["commander"]["tick_errors"] >= 1


def test_a_speed_cap_drop_ramps_within_the_rate_limit(loop):
    r, f = loop, loop["faults"]["speed_x4"]
    assert _first_event(r, "speed_x4", f["on"]) is not None
    frames = read_table(r["run"] / "frames.csv", text_columns=("flags",))
    before = frames["state_speed"][(frames["t_received"] < f["on"])
                                   & (frames["t_received"] > f["on"] - 2)]
    during = frames["state_speed"][(frames["t_received"] > f["on"] + 0.3)
                                   & (frames["t_received"] < f["off"])]
    assert np.nanmax(during) > 3 * np.nanmedian(before)  # the estimator took the new speed
    t, enable, angle = r["commands"]
    both = (enable[1:] == 1) & (enable[:-1] == 1)
    steps = np.abs(np.diff(angle))[both]
    note(f"rate limit on the bus over the whole run: largest step {steps.max():.2f} deg "
         f"(limit {STEP_DEG:.2f} deg per frame) over {int(both.sum())} steps")
    assert steps.max() <= STEP_DEG + QUANTUM_DEG + 1e-6


def test_four_bad_one_good_trips_the_e2e_window(loop):
    r, f = loop, loop["faults"]["four_bad"]
    t_fault = _window_trip(r["tmp"] / "bus.log", f["on"])
    assert t_fault is not None
    late = _enabled_frames_before_disable(r, t_fault)
    note(f"four_bad: {late} ENABLE=1 frames after the window tripped "
         f"(allowed {_allowed_late_frames(r)})")
    assert late <= _allowed_late_frames(r)
    assert "e2e_failures" in _checks(f["first_exit"]), f["first_exit"]
    # The injector is a separate process: on a loaded machine its copies of two genuine
    # frames can arrive back to back, a run of 8. Only where the bus shows no run of five
    # before the fault did the window have to catch it on its own; then it must have.
    longest = _longest_run(r["tmp"] / "bus.log", f["on"], f["first_exit"]["t"])
    note(f"four_bad: longest run of failures before the fault {longest}; reason "
         f"{f['first_exit']['reason']!r}")
    if longest < SAFETY.e2e_failure_limit:
        assert "of the last" in f["first_exit"]["reason"]  # the window, not the run limit


def _e2e_verdicts(path: Path):
    """(receive time, failed) of every SteerReport1 on the bus, in order."""
    validator = FrameValidator(CODEC)
    for msg in LogReader(path):
        if msg.arbitration_id == REPORT_ID:
            reason = getattr(validator.check(msg), "reason", None)
            yield float(msg.timestamp), reason in ("bad_crc", "bad_counter")


def _window_trip(path: Path, since: float) -> float | None:
    """When SteerReport1's failures among its last ``e2e_window`` frames reached the limit."""
    window: list[bool] = []
    for t, failed in _e2e_verdicts(path):
        window = (window + [failed])[-SAFETY.e2e_window:]
        if t >= since and sum(window) >= SAFETY.e2e_window_failures:
            return t
    return None


def _longest_run(path: Path, t0: float, t1: float) -> int:
    longest = run = 0
    for t, failed in _e2e_verdicts(path):
        run = run + 1 if failed else 0
        if t0 <= t <= t1:
            longest = max(longest, run)
    return longest


def test_the_runtime_recovers_after_each_fault_and_ends_with_enable_0(loop):
    for name, f in loop["faults"].items():
        assert loop["bus"].first_enable_after(f["off"]) is not None, name
    assert loop["runtime_rc"] == 0, loop["procs"].tail("runtime")
    assert loop["bus"].cmd_enable[-1] == 0


def test_a_nan_camera_offset_is_refused_before_anything_is_sent(tmp_path, checkpoint):
    bus = bus_spec()
    recorder = Procs(tmp_path)
    try:
        recorder.spawn("recorder", cli("record", "--bus", bus, "-o", str(tmp_path / "b.log")))
        time.sleep(0.5)
        result = subprocess.run(cli("run", "--bus", bus, "--camera", "zmq:ipc:///nonexistent",
                                    "--checkpoint", str(checkpoint), "--camera-offset", "nan",
                                    "--out", str(tmp_path / "run")),
                                capture_output=True, text=True, timeout=120)
        time.sleep(0.3)
        recorder.stop("recorder", signal.SIGINT)
    finally:
        recorder.close()
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and "error:" in lines[0], result.stderr
    assert "camera-offset" in lines[0]
    assert not any(m.arbitration_id == CMD_ID for m in LogReader(tmp_path / "b.log"))
    assert not (tmp_path / "run").exists()
