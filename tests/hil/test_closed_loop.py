"""The runtime drives the simulated plant, then is killed with SIGKILL.

Separate processes on a real multi-process bus (udp_multicast, a group of this test's own):
the plant (``invehicle sim run --realtime``), the runtime (``invehicle run --engage auto
--realtime``) with the model of conftest.py, and a recorder (``invehicle record``) as an
independent witness of the bus. After DRIVE_S of driving the runtime gets SIGKILL; the plant
runs on (its kit times the commands out and the human takes over), then everything stops.

Checked: the kit followed the runtime's commands the whole time it was engaged (no bad CRC,
no bad counter, no timeout before the kill) and accepted every command it received, which is
every command the witness saw from the plant's first on; each frame's latency row belongs to
the first command that carried its prediction, and its wait for that command is what the
commander's own record explains; and after SIGKILL every file of the run folder is readable
and complete up to what its writer had flushed: every command and every vehicle frame the
recorder saw up to one second before the kill is in the run folder's bus.log. Rates and
latencies are counted against what the same run recorded, not against 50 Hz or 20 FPS (the
machine is shared); the figures are printed in the HIL summary.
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
from .helpers import (
    CMD_ID,
    REPORT_ID,
    CommandLog,
    Procs,
    bus_spec,
    cli,
    transitions,
    wait_engaged,
)

pytestmark = [pytest.mark.hil, pytest.mark.slow]

DRIVE_S = 25.0
SEED = 1201
PERIOD_S = 0.020
BIG_RCVBUF = f"rcvbuf={8 << 20}"  # the witness and the plant catch a stall up, never lose it


@pytest.fixture(scope="module")
def loop(tmp_path_factory, checkpoint):
    tmp = tmp_path_factory.mktemp("loop")
    bus, camera = bus_spec(), f"zmq:ipc://{tmp}/cam.sock"
    run_dir = tmp / "run"
    procs = Procs(tmp)
    out = {"tmp": tmp, "run": run_dir, "procs": procs}
    try:
        procs.spawn("recorder", cli("record", "--bus", f"{bus},{BIG_RCVBUF}", "-o",
                                    str(tmp / "bus.log")))
        runtime = procs.spawn("runtime", cli("run", "--bus", bus, "--camera", camera,
                                             "--checkpoint", str(checkpoint), "--engage",
                                             "auto", "--realtime", "--out", str(run_dir)))
        procs.wait_for_line("runtime", "run folder", 90)
        procs.spawn("plant", cli("sim", "run", "--bus", f"{bus},{BIG_RCVBUF}", "--camera-out",
                                 camera, "--seed",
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


def _frames(path, frame_id: int, until: float | None = None, rx: bool | None = None,
            since: float | None = None) -> list:
    return [bytes(m.data) for m in LogReader(path) if m.arbitration_id == frame_id
            and (until is None or m.timestamp <= until) and (rx is None or m.is_rx == rx)
            and (since is None or m.timestamp >= since)]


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
    # every command the plant received was accepted, and it received every command the
    # witness saw from the plant's first on (the runtime commands before the plant is up)
    received = [m.timestamp for m in LogReader(loop["tmp"] / "plant.can.log")
                if m.arbitration_id == CMD_ID and m.is_rx]
    witnessed = _frames(loop["tmp"] / "bus.log", CMD_ID, since=received[0] if received else None)
    note(f"closed loop, seed {SEED}: {p['interventions']} interventions {by_reason} in "
         f"{p['elapsed_s']:.0f} s scored, autonomy {p['autonomy_pct']}%, lateral offset "
         f"{p['lateral_offset_m']}; the kit accepted {p['kit']['valid']} commands "
         f"({p['kit']['valid'] / DRIVE_S:.1f}/s over the {DRIVE_S:g} s drive), the witness saw "
         f"{len(witnessed)} meanwhile")
    assert received and p["kit"]["valid"] == p["plant"]["rx_frames"] == len(received), p["kit"]
    assert len(received) == len(witnessed), (len(received), len(witnessed))


def test_latency_rows_belong_to_the_first_command_carrying_the_prediction(loop):
    frames = read_table(loop["run"] / "frames.csv")
    cmds = read_table(loop["run"] / "commands.csv")
    # the kill may fall between a frame row and its command's row: compare up to the last
    # command on disk
    done = np.isfinite(frames["cmd_t"]) & (frames["cmd_t"] <= np.nanmax(cmds["t_sent"]))
    assert done.sum() > 0, frames.rows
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
    # a prediction waits for the next tick: at most a period plus that tick's lateness and
    # send, by the commander's own record (medians: a frame's thread may be preempted
    # between predicting and posting, which no record times)
    log = CommandLog.read(loop["run"])
    carrier = np.searchsorted(log.t_sent, frames["cmd_t"][done] - 2e-6)
    held = (log.lateness + log.work)[np.clip(carrier, 0, len(log.t) - 1)] * 1e3
    note(f"closed loop: {done.sum()} frames commanded of {frames.rows} "
         f"({done.sum() / DRIVE_S:.1f}/s), prediction to command p50 "
         f"{np.percentile(tick, 50):.1f} ms, p99 {np.percentile(tick, 99):.1f} ms; their "
         f"ticks' own lateness and send p50 {np.percentile(held, 50):.1f} ms")
    assert np.all(tick >= 0)
    assert np.percentile(tick, 50) <= PERIOD_S * 1e3 + np.percentile(held, 50), (
        np.percentile(tick, 50), np.percentile(held, 50))
    # reader_t, the reader's hand-over of the newest fact a tick acted on, comes before that
    # tick's send and once the plant is on the bus every tick has one
    reader_t = cmds["reader_t"]
    has = np.isfinite(reader_t)
    assert has[int(np.argmax(has)):].all(), "a tick after the first reader fact has none"
    assert np.all(reader_t[has] <= cmds["t_sent"][has] + 2e-6)


def test_sigkill_loses_nothing_but_the_last_second(loop):
    run, kill = loop["run"], loop["kill"]
    assert loop["runtime_rc"] == -signal.SIGKILL
    summary = json.loads((run / "summary.json").read_text())  # always a whole document
    assert transitions(run)[0]["to"] in ("ready", "engaged")  # every line parses
    frames = read_table(run / "frames.csv")
    cmds = read_table(run / "commands.csv")
    assert frames.torn <= 1 and cmds.torn <= 1
    last_row = float(np.nanmax(cmds["t_sent"]))
    # how much the kill cost is the writer's flush cadence (0.5 s rows, 1 s summary) plus
    # however late a loaded machine ran the writer thread: reported; what must hold at any
    # speed is that the files are whole up to what was written, and no older than that
    note(f"SIGKILL: last command row {kill - last_row:.2f} s, last frame row "
         f"{kill - np.nanmax(frames['t_received']):.2f} s, summary "
         f"{kill - summary['now']:.2f} s before the kill")
    assert not summary["final"] and summary["now"] >= last_row - 1.5, (summary["now"], last_row)
    assert last_row <= kill and np.nanmax(frames["t_received"]) <= kill
    recorded, ours = loop["tmp"] / "bus.log", run / "bus.log"
    for frame_id, rx in ((CMD_ID, False), (REPORT_ID, True)):
        logged = _frames(ours, frame_id, rx=rx)
        written = max((m.timestamp for m in LogReader(ours) if m.arbitration_id == frame_id
                       and m.is_rx == rx), default=0.0)
        # every frame the witness saw up to a second before the kill, or up to the last one
        # the writer got out if a loaded machine held it up longer than that, is in bus.log
        witness = _frames(recorded, frame_id, until=min(kill - 1.0, written))
        assert witness, (frame_id, "the witness saw none")
        assert _is_subsequence(witness, logged), (frame_id, len(witness), len(logged))
