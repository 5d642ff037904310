"""A recorded drive replayed as a live car: ``invehicle replay DRIVE`` + ``invehicle run``.

Three processes on a real multi-process bus: ``sim generate`` writes a 20 s drive (seed 1301,
never trained on), ``invehicle run --engage auto`` listens, ``invehicle replay DRIVE`` plays
its can.log and frames re-timed to now. The runtime must take it for a live car (it engages:
every input fresh; when it disengages, only because an input was late, which a loaded machine
may cause, or for the recorded human's hand on the wheel, never for an E2E, bus or model
fault), account for every frame the replay
published (received, in order, or counted as dropped by the newest-only camera stream or as
late by the aligner: how many depends on the machine's load and is reported), and its final
summary must report the RMSE of its predictions against the recorded human angle; the figure
is checked against an independent computation from the drive itself (the drive's own CAN
log, sample-and-hold at each frame's original capture time, mapped back through the shift
the replay reports).
"""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess

import numpy as np
import pytest

from invehicle.runtime.report import read_table
from invehicle.vehicle.stream import StateStream, decode_log

from .conftest import note
from .helpers import PROFILE, Procs, bus_spec, cli, transitions

pytestmark = [pytest.mark.hil, pytest.mark.slow]


@pytest.fixture(scope="module")
def replay(tmp_path_factory, checkpoint):
    tmp = tmp_path_factory.mktemp("replay")
    drive, run_dir = tmp / "drive", tmp / "run"
    subprocess.run(cli("sim", "generate", "-o", str(drive), "--minutes", str(20 / 60), "--seed",
                       "1301", "--size", "320x240", "-q"), check=True, capture_output=True)
    bus, camera = bus_spec(), f"zmq:ipc://{tmp}/cam.sock"
    procs = Procs(tmp)
    try:
        procs.spawn("runtime", cli("run", "--bus", bus, "--camera", camera, "--checkpoint",
                                   str(checkpoint), "--engage", "auto", "--realtime", "--out",
                                   str(run_dir)))
        procs.wait_for_line("runtime", "run folder", 90)
        played = subprocess.run(cli("replay", str(drive), "--bus", bus, "--camera-out", camera,
                                    "--realtime", "-q"), capture_output=True, text=True,
                                timeout=120)
        rc = procs.stop("runtime", signal.SIGINT, timeout=60)
        yield {"drive": drive, "run": run_dir, "played": played, "rc": rc, "procs": procs}
    finally:
        procs.close()


# why a live car may stop being steered here: an input made late (by a loaded machine), or the
# recorded human's own hand on the wheel; never an E2E, bus or model fault
ALLOWED_EXITS = {"state_stale", "camera_timeout", "prediction_timeout", "driver_torque",
                 "driver_override"}


def test_the_runtime_takes_the_replay_for_a_live_car(replay):
    assert replay["played"].returncode == 0, replay["played"].stderr
    assert replay["rc"] == 0, replay["procs"].tail("runtime")
    s = json.loads((replay["run"] / "summary.json").read_text())
    published = int(re.search(r"and (\d+) camera frames", replay["played"].stderr)[1])
    received, sync, camera = s["frames"]["frames_received"], s["sync"], s["camera"]
    seqs = read_table(replay["run"] / "frames.csv")["seq"]
    note(f"replay as a live car: engaged {s['engaged_s']:.1f} s of {s['duration_s']:.1f}; "
         f"{received} of {published} frames received, {camera.get('dropped', 0)} dropped by "
         f"the newest-only stream, {sync.get('late', 0)} late; exits {s['faults']}")
    assert s["final"] and s["engaged_s"] > 0.0, s["faults"]
    exits = dict(s["faults"])
    # the test's own SIGINT, if it came while the runtime was still READY or ENGAGED (within
    # the state timeout of the replay's last frame): the run's last transition, and only once
    if exits.get("shutdown") == 1 and transitions(replay["run"])[-1]["reason"] == "shutdown":
        del exits["shutdown"]
    assert set(exits) <= ALLOWED_EXITS, s["faults"]
    # every published frame between the first and the last the runtime got is accounted for
    assert 0 < received == camera["received"] <= published, (received, camera, published)
    assert np.all(np.diff(seqs) > 0) and len(seqs) <= received, "frames out of order"
    assert received + camera["dropped"] == seqs[-1] - seqs[0] + 1, (camera, seqs[0], seqs[-1])
    assert received == sum(sync.get(k, 0) for k in ("aligned", "late", "duplicate",
                                                     "out_of_order", "future")), sync


def test_rmse_against_the_human_angle_matches_the_drive(replay):
    s = json.loads((replay["run"] / "summary.json").read_text())
    rmse = s["angle_vs_bus"]["prediction"]
    shift = float(re.search(r"drive moved by ([-+]\d+\.\d+) s", replay["played"].stderr)[1])
    t_can, angle = _drive_angles(replay["drive"])
    frames = read_table(replay["run"] / "frames.csv")
    ok = np.isfinite(frames["pred_angle"])
    # the summary's figure is over the run folder's predictions (those with a bus angle)
    assert 0 < rmse["n"] <= int(ok.sum()) and math.isfinite(rmse["rmse_rad"]), (rmse, ok.sum())
    original = frames["t_frame"][ok] - shift  # back on the drive's own clock
    idx = np.searchsorted(t_can, original, side="right") - 1
    truth = angle[np.clip(idx, 0, None)]
    independent = float(np.sqrt(np.mean((frames["pred_angle"][ok] - truth) ** 2)))
    note(f"replay of a 20 s held-out drive: prediction RMSE {rmse['rmse_rad']:.4f} rad "
         f"(independent: {independent:.4f}), zero baseline "
         f"{s['angle_vs_bus']['zero_baseline']['rmse_rad']:.4f} rad")
    assert rmse["rmse_rad"] == pytest.approx(independent, rel=0.05, abs=0.003)


def _drive_angles(drive) -> tuple[np.ndarray, np.ndarray]:
    stream = StateStream(PROFILE, channels=None)
    t, a = [], []
    for _msg, _verdict, updates in decode_log(drive / "can.log", stream):
        for u in updates:
            if u.field == "angle":
                t.append(u.t)
                a.append(u.value)
    return np.asarray(t), np.asarray(a)
