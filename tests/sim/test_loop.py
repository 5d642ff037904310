"""Closed loop over a real multi-process bus (udp_multicast): plant + controllers.

Three runs go at once (they are real time, so the suite waits for the longest only):
the reference controller must drive with 100% autonomy; the zig-zag controller must get
interventions counted (and that plant is stopped with SIGINT, which must still write the
report); a third plant gets commands from tests/sim/injector.py (its own process): valid, then
bad CRC, then valid, then a stuck rolling counter, and must ignore the bad ones, flag them, time
out and hand the car to the human each time, as the kit would. The plants and controllers ask
for real-time scheduling (--realtime), as control loops on a car do: this machine is shared.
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
    try:
        procs.append(_cli("run", "--bus", specs["reference"], "--seed", "21",
                          "--duration", str(REFERENCE_S), "--size", "160x120",
                          "--camera-out", camera, "--truth-out", f"zmq:ipc://{tmp}/t1.sock",
                          "--report", str(tmp / "reference.json"), log=tmp / "p1.log"))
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
    out["returncodes"] = [p.returncode for p in procs]
    return out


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
    r = runs["reference"]
    assert r is not None, _logs(runs)
    assert r["engaged"] and r["interventions"] == 0, (r, _logs(runs))
    assert r["scheduling"] != "normal"
    assert r["autonomy_pct"] == 100.0
    assert r["elapsed_s"] > REFERENCE_S - 5 and r["distance_m"] > 150.0
    assert r["lateral_offset_m"]["max_abs"] < 0.6
    assert r["bad_crc"] == 0 and r["bad_rc"] == 0
    assert r["kit"]["valid"] > 40 * (REFERENCE_S - 5)
    stream = StateStream(PROFILE, channels=None)
    for _ in decode_log(r["bus_log"], stream):
        pass
    stats = stream.stats()
    assert stats["rejected"] == {} and stats["updates"]["angle"] > 90 * REFERENCE_S


def test_camera_frames_stream_out_with_capture_times(runs):
    frames = runs["frames"]
    assert len(frames) > 60  # 8 s at 20 FPS, a newest-frame subscriber may skip some
    for arrived, capture_ns, _seq, shape in frames:
        assert shape == (120, 160, 3)
        assert 0.0 <= arrived - capture_ns / 1e9 < 2.0  # Unix-epoch capture time, fresh
    seqs = [f[2] for f in frames]
    assert seqs == sorted(seqs)


def test_zigzag_gets_interventions_and_sigint_writes_the_report(runs):
    r = runs["zigzag"]
    assert r is not None, _logs(runs)
    assert r["interventions"] >= 2, r
    assert r["interventions_by_reason"].get("off_centre", 0) >= 2
    assert r["autonomy_pct"] < 60.0
    assert 10.0 < r["duration_s"] < ZIGZAG_S + 15  # stopped by SIGINT, not by --duration 600


def test_bad_crc_and_stuck_counter_are_ignored_and_fall_back(runs):
    r, seen = runs["fault"], runs["injector"]
    assert r is not None and seen is not None, _logs(runs)
    assert r["bad_crc"] >= 50 and r["bad_rc"] >= 30, r["kit"]
    assert r["interventions"] == 2 and r["interventions_by_reason"] == {"timeout": 2}, r
    assert seen["BAD_CRC"] > 0 and seen["BAD_RC"] > 0 and seen["TIMEOUT"] > 0
    assert seen["ENABLED"] > 0 and seen["OVERRIDE_ACTIVE"] > 0
    assert seen["override_torque"] > 0  # the takeover shows on the torque sensor


def test_processes_exit_cleanly(runs):
    assert runs["returncodes"] == [0] * 6, _logs(runs)
