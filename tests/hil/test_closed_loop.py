"""The runtime drives the simulated plant, then is killed with SIGKILL.

Separate processes on a real multi-process bus (udp_multicast, a group of this test's own):
the plant (``invehicle sim run --realtime``), the runtime (``invehicle run --engage auto
--realtime``) with the model of conftest.py, and a recorder (``invehicle record``) as an
independent witness of the bus. After DRIVE_S of driving the runtime gets SIGKILL; the plant
runs on (its kit times the commands out and the human takes over), then everything stops.

Checked: the kit followed the runtime's commands the whole time it was engaged (no bad CRC,
no bad counter, no timeout before the kill); each frame's latency row belongs to the first
command that carried its prediction; and after SIGKILL every file of the run folder is
readable and complete except for the last second: every command and every vehicle frame
the recorder saw up to one second before the kill is in the run folder's bus.log.
"""

from __future__ import annotations

import json
import signal
import time

import numpy as np
import pytest

from invehicle.bus.logio import LogReader
from invehicle.runtime.report import read_table

from .conftest import note
from .helpers import CMD_ID, REPORT_ID, Procs, bus_spec, cli, transitions, wait_engaged

pytestmark = [pytest.mark.hil, pytest.mark.slow]

DRIVE_S = 25.0
SEED = 1201


@pytest.fixture(scope="module")
def loop(tmp_path_factory, checkpoint):
    tmp = tmp_path_factory.mktemp("loop")
    bus, camera = bus_spec(), f"zmq:ipc://{tmp}/cam.sock"
    run_dir = tmp / "run"
    procs = Procs(tmp)
    out = {"tmp": tmp, "run": run_dir, "procs": procs}
    try:
        procs.spawn("recorder", cli("record", "--bus", bus, "-o", str(tmp / "bus.log")))
        runtime = procs.spawn("runtime", cli("run", "--bus", bus, "--camera", camera,
                                             "--checkpoint", str(checkpoint), "--engage",
                                             "auto", "--realtime", "--out", str(run_dir)))
        procs.wait_for_line("runtime", "run folder", 90)
        procs.spawn("plant", cli("sim", "run", "--bus", bus, "--camera-out", camera, "--seed",
                                 str(SEED), "--duration", str(DRIVE_S + 20), "--size",
                                 "320x240", "--realtime", "--report", str(tmp / "plant.json")))
        out["engaged"] = wait_engaged(run_dir, 0.0, 60, procs)
        time.sleep(DRIVE_S)
        out["kill"] = time.time()
        runtime.send_signal(signal.SIGKILL)
        out["runtime_rc"] = runtime.wait(10)
        time.sleep(1.0)  # the plant sees the commands time out
        out["plant_rc"] = procs.stop("plant", signal.SIGINT)
        procs.stop("recorder", signal.SIGINT)
        out["plant"] = json.loads((tmp / "plant.json").read_text())
        yield out
    finally:
        procs.close()


def _frames(path, frame_id: int, until: float | None = None, rx: bool | None = None) -> list:
    return [bytes(m.data) for m in LogReader(path) if m.arbitration_id == frame_id
            and (until is None or m.timestamp <= until) and (rx is None or m.is_rx == rx)]


def _is_subsequence(small: list, big: list) -> bool:
    it = iter(big)
    return all(any(x == y for y in it) for x in small)


def test_the_kit_followed_the_runtime_while_engaged(loop):
    p = loop["plant"]
    assert loop["plant_rc"] == 0, loop["procs"].tail("plant")
    assert p["engaged"] and p["engaged_ticks"] > 0, p
    assert p["bad_crc"] == 0 and p["bad_rc"] == 0, p["kit"]
    by_reason = p["interventions_by_reason"]
    assert by_reason.get("timeout", 0) <= 1, by_reason  # the kill, at the very end
    assert p["kit"]["valid"] >= 40 * DRIVE_S, p["kit"]  # 50 Hz, all of them accepted
    note(f"closed loop, seed {SEED}: {p['interventions']} interventions {by_reason} in "
         f"{p['elapsed_s']:.0f} s scored, autonomy {p['autonomy_pct']}%, lateral offset "
         f"{p['lateral_offset_m']}")


def test_latency_rows_belong_to_the_first_command_carrying_the_prediction(loop):
    frames = read_table(loop["run"] / "frames.csv")
    cmds = read_table(loop["run"] / "commands.csv")
    # the kill may fall between a frame row and its command's row: compare up to the last
    # command on disk
    done = np.isfinite(frames["cmd_t"]) & (frames["cmd_t"] <= np.nanmax(cmds["t_sent"]))
    assert done.sum() > 10 * DRIVE_S, frames.rows  # most of 20 FPS got a command
    by_prediction: dict[float, float] = {}
    for t_pred, t_sent in zip(cmds["prediction_t"], cmds["t_sent"], strict=True):
        if np.isfinite(t_pred):
            key = round(float(t_pred), 6)
            by_prediction.setdefault(key, float(t_sent))
    for t_frame, cmd_t, total in zip(frames["t_frame"][done], frames["cmd_t"][done],
                                     frames["lat_total_ms"][done], strict=True):
        assert by_prediction[round(float(t_frame), 6)] == pytest.approx(cmd_t, abs=2e-6)
        assert total == pytest.approx((cmd_t - t_frame) * 1e3, abs=0.01)
    tick = frames["lat_tick_ms"][done]
    assert np.all(tick >= 0) and np.percentile(tick, 50) < 20.0


def test_sigkill_loses_nothing_but_the_last_second(loop):
    run, kill = loop["run"], loop["kill"]
    assert loop["runtime_rc"] == -signal.SIGKILL
    summary = json.loads((run / "summary.json").read_text())  # always a whole document
    assert not summary["final"] and summary["now"] >= kill - 1.5
    assert transitions(run)[0]["to"] in ("ready", "engaged")  # every line parses
    frames = read_table(run / "frames.csv")
    assert frames.torn <= 1 and np.nanmax(frames["t_received"]) >= kill - 1.0
    cmds = read_table(run / "commands.csv")
    assert cmds.torn <= 1 and np.nanmax(cmds["t_sent"]) >= kill - 1.0
    recorded, ours = loop["tmp"] / "bus.log", run / "bus.log"
    for frame_id, rx in ((CMD_ID, False), (REPORT_ID, True)):
        witness = _frames(recorded, frame_id, until=kill - 1.0)
        logged = _frames(ours, frame_id, rx=rx)
        assert len(witness) > 40 * (DRIVE_S - 2), (frame_id, len(witness))
        assert _is_subsequence(witness, logged), (frame_id, len(witness), len(logged))
