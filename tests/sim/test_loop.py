"""Closed loop over a real multi-process bus (udp_multicast): plant + controllers.

Three runs go at once (they are real time, so the suite waits for the longest only):
the reference controller must drive with 100% autonomy; the zig-zag controller must get
interventions counted (and that plant is stopped with SIGINT, which must still write the
report); a third plant gets commands from tests/sim/injector.py (its own process): valid, then
bad CRC, then valid, then a stuck rolling counter, and must ignore the bad ones, flag them, time
out and hand the car to the human each time, as the kit would. The plants and controllers ask
for real-time scheduling (--realtime), as control loops on a car do: this machine is shared.

Counts are judged against what the same run recorded, never against wall-clock rates: the
plant ticks a fixed number of times (simulated time), its kit must accept every command it
received, the camera stream's frames must come in order stamped on the Unix-epoch clock
within the run, and the faulty controller's bad frames are checked against what it says it
sent in each phase. How many arrive per second depends on the machine's load and is reported.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from invehicle.bus.spec import private_udp_spec
from invehicle.camera.stream import FrameSubscriber
from invehicle.sim.world import SIM_DT
from invehicle.vehicle.profile import load_profile
from invehicle.vehicle.stream import StateStream, decode_log

pytestmark = [pytest.mark.hil, pytest.mark.slow]

REFERENCE_S = 40.0
ZIGZAG_S = 25.0
FAULT_S = 22.0
PROFILE = load_profile("dbw")


def _bus_spec() -> str:
    """A multicast group and port of this test run's own (no cross-talk with parallel runs)."""
    return private_udp_spec()


INJECTOR = Path(__file__).with_name("injector.py")


def _cli(*args: str, log: Path) -> subprocess.Popen:
    return _spawn([sys.executable, "-m", "invehicle.cli", "sim", *args, "--realtime"], log)


def _spawn(cmd: list[str], log: Path) -> subprocess.Popen:
    fh = open(log, "w")  # noqa: SIM115 - closed when the process is reaped
    proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT)
    proc.log_file = fh  # type: ignore[attr-defined]
    return proc


def _reap(procs: list[subprocess.Popen], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    for proc in procs:
        try:
            proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        proc.log_file.close()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("loop")
    specs = {name: _bus_spec() for name in ("reference", "zigzag", "fault")}
    procs: list[subprocess.Popen] = []
    out: dict = {"tmp": tmp}
    camera = f"zmq:ipc://{tmp}/cam.sock"
    sub = FrameSubscriber(camera)
    out["launched_epoch"] = time.time()  # the camera's capture times must come after this
    try:
        procs.append(_cli("run", "--bus", specs["reference"], "--seed", "21",
                          "--duration", str(REFERENCE_S), "--size", "160x120",
                          "--camera-out", camera, "--truth-out", f"zmq:ipc://{tmp}/t1.sock",
                          "--report", str(tmp / "reference.json"), log=tmp / "p1.log"))
        zig_spawned = time.monotonic()
        zig_plant = _cli("run", "--bus", specs["zigzag"], "--seed", "22", "--duration", "600",
                         "--truth-out", f"zmq:ipc://{tmp}/t2.sock",
                         "--report", str(tmp / "zigzag.json"), log=tmp / "p2.log")
        procs.append(zig_plant)
        procs.append(_cli("run", "--bus", specs["fault"], "--seed", "23",
                          "--duration", str(FAULT_S), "--report", str(tmp / "fault.json"),
                          "--truth-out", f"zmq:ipc://{tmp}/t3.sock", log=tmp / "p3.log"))
        procs.append(_cli("controller", "--bus", specs["reference"], "--seed", "21",
                          "--truth", f"zmq:ipc://{tmp}/t1.sock",
                          "--duration", str(REFERENCE_S + 20), log=tmp / "c1.log"))
        procs.append(_cli("controller", "--bus", specs["zigzag"], "--seed", "22", "--mode",
                          "zigzag", "--truth", f"zmq:ipc://{tmp}/t2.sock",
                          "--duration", str(ZIGZAG_S + 20), log=tmp / "c2.log"))
        procs.append(_spawn([sys.executable, str(INJECTOR), specs["fault"],
                             f"zmq:ipc://{tmp}/t3.sock", "23", str(FAULT_S - 3.0),
                             str(tmp / "injector.json"), "--realtime"], tmp / "inj.log"))
        launched = time.monotonic()
        out["frames"] = _watch_camera(sub, 8.0)
        time.sleep(max(0.0, launched + ZIGZAG_S + 3.0 - time.monotonic()))
        zig_plant.send_signal(signal.SIGINT)
        try:
            zig_plant.wait(timeout=60)
        except subprocess.TimeoutExpired:
            pass
        out["zig_lifetime_s"] = time.monotonic() - zig_spawned
        _reap(procs, REFERENCE_S + 30)
    finally:
        sub.close()
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    for name in ("reference", "zigzag", "fault", "injector"):
        path = tmp / f"{name}.json"
        out[name] = json.loads(path.read_text()) if path.is_file() else None
    out["controller"] = _last_json(tmp / "c1.log")
    out["returncodes"] = [p.returncode for p in procs]
    return out


def _last_json(log: Path) -> dict | None:
    """The JSON summary a ``sim controller`` prints last on its stderr."""
    lines = [line for line in log.read_text().splitlines() if line.startswith("{")]
    return json.loads(lines[-1]) if lines else None


def _received_commands(r: dict) -> int:
    """SteerCmd frames a plant received (not its own echoes, not other IDs)."""
    return r["plant"]["rx_frames"] - r["plant"]["rx_other_ids"]


def _watch_camera(sub: FrameSubscriber, span: float) -> list:
    """Frames for ``span`` s from the first one (the plant may take a while to start)."""
    first = sub.read(timeout=40.0)
    if first is None:
        return []
    frames, end = [], time.monotonic() + span
    while time.monotonic() < end:
        frame = sub.read(timeout=0.5)
        if frame is not None:
            frames.append((time.time(), frame.capture_ns, frame.seq, frame.image.shape))
    return frames


def _logs(runs) -> str:
    return "\n".join(f"--- {p.name}\n{p.read_text()[-2000:]}"
                     for p in sorted(runs["tmp"].glob("*.log")))


def test_reference_controller_drives_with_full_autonomy(runs):
    r, ctrl = runs["reference"], runs["controller"]
    assert r is not None and ctrl is not None, _logs(runs)
    # The steering never fails: no off-centre takeover. A kit timeout is allowed only where the
    # controller measured that it could not send for longer than the kit's timeout (a starved
    # machine, real-time scheduling or not: seen once with two other jobs and the vcan VM on
    # the 2-core host); without such a stall, 100% autonomy.
    assert r["engaged"] and set(r["interventions_by_reason"]) <= {"timeout"}, (r, _logs(runs))
    assert r["interventions"] <= ctrl["late_sends"], (r, ctrl)
    if ctrl["late_sends"] == 0:
        assert r["interventions"] == 0 and r["autonomy_pct"] == 100.0, (r, ctrl)
    assert r["scheduling"] != "normal"
    # the plant ran its whole duration in simulated time (a tick count, whatever the load)
    assert r["ticks"] == round(REFERENCE_S / SIM_DT) and r["distance_m"] > 150.0, r
    # engaged on every scored tick (but those after an allowed timeout), and the scored time
    # covers every one of them
    engaged = r["engaged_ticks"]
    assert 0 < engaged == r["lateral_offset_m"]["n"] <= r["lateral_offset_all_m"]["n"], r
    if r["interventions"] == 0:
        assert engaged == r["lateral_offset_all_m"]["n"], r
    # elapsed runs on the wall clock from the first engaged tick, which may itself have been
    # late by up to the run's largest tick lag (a stall past 50 ms pauses the clock instead);
    # the report rounds to 1 ms
    late_s = r["plant"]["max_tick_lag_ms"] / 1e3
    assert r["elapsed_s"] >= (engaged - 1) * SIM_DT - late_s - 1e-3, r
    assert r["lateral_offset_m"]["max_abs"] < 0.6
    assert r["bad_crc"] == 0 and r["bad_rc"] == 0
    # the kit accepted every command it received, none the controller did not send
    assert ctrl["send_errors"] == 0, _logs(runs)
    assert 0 < r["kit"]["valid"] == _received_commands(r) <= ctrl["sent"], (r["kit"], ctrl)
    stream = StateStream(PROFILE, channels=None)
    for _ in decode_log(r["bus_log"], stream):
        pass
    stats = stream.stats()
    # one SteerReport1 per tick in the plant's own log (less any send the bus refused)
    sent_reports = stats["updates"]["angle"]
    assert stats["rejected"] == {}
    assert r["ticks"] - r["plant"]["send_errors"] <= sent_reports <= r["ticks"], (stats, r)


def test_camera_frames_stream_out_with_capture_times(runs):
    frames = runs["frames"]
    # a newest-frame subscriber gets as many of the 20 FPS as the loaded machine lets it read
    # in its 8 s: reported, not counted against 20 FPS
    print(f"camera: {len(frames)} frames in 8 s")
    assert len(frames) >= 2
    for arrived, capture_ns, _seq, shape in frames:
        assert shape == (120, 160, 3)
        # Unix-epoch capture time, taken in this run, before the frame arrived
        assert runs["launched_epoch"] <= capture_ns / 1e9 <= arrived, (capture_ns, arrived)
    seqs = [f[2] for f in frames]
    assert all(a < b for a, b in zip(seqs, seqs[1:], strict=False)), seqs  # in order, no repeat
    captures = [f[1] for f in frames]
    assert all(a < b for a, b in zip(captures, captures[1:], strict=False))


def test_zigzag_gets_interventions_and_sigint_writes_the_report(runs):
    r = runs["zigzag"]
    assert r is not None, _logs(runs)
    assert r["interventions"] >= 2, r
    assert r["interventions_by_reason"].get("off_centre", 0) >= 2
    assert r["autonomy_pct"] < 60.0
    # stopped by SIGINT, not by --duration 600: it ticked less than that in simulated time,
    # and its report's own duration fits in the process's life as this test timed it
    assert r["ticks"] < round(600 / SIM_DT), r
    assert 0.0 < r["duration_s"] <= runs["zig_lifetime_s"], (r["duration_s"], runs["zig_lifetime_s"])


def test_bad_crc_and_stuck_counter_are_ignored_and_fall_back(runs):
    r, seen = runs["fault"], runs["injector"]
    assert r is not None and seen is not None, _logs(runs)
    phase = seen["sent_by_phase"]  # what the faulty controller says it sent, by phase
    lost = seen["sent"] - _received_commands(r)  # frames the plant never got (if the bus lost any)
    print(f"faulty controller sent {phase}; plant flagged bad_crc {r['bad_crc']}, bad_rc "
          f"{r['bad_rc']}; {lost} not received")
    assert lost >= 0, (lost, phase, r["plant"])
    # every corrupted frame it received was flagged as such; of the stuck ones, all but those
    # a timeout let through again
    assert max(phase["bad_crc"] - lost, 1) <= r["bad_crc"] <= phase["bad_crc"], (r["kit"], phase)
    assert 1 <= r["bad_rc"] <= phase["stuck_rc"], (r["kit"], phase)
    assert r["interventions"] == 2 and r["interventions_by_reason"] == {"timeout": 2}, r
    assert seen["BAD_CRC"] > 0 and seen["BAD_RC"] > 0 and seen["TIMEOUT"] > 0
    assert seen["ENABLED"] > 0 and seen["OVERRIDE_ACTIVE"] > 0
    assert seen["override_torque"] > 0  # the takeover shows on the torque sensor


def test_processes_exit_cleanly(runs):
    assert runs["returncodes"] == [0] * 6, _logs(runs)
