"""Lossless at full bus load, across processes: 7,407 frames/s for 30 s over udp_multicast.

One process sends the dbw vehicle-state messages at their real rates plus filler up to 100% of a
1 Mbit/s bus (7,407 frames/s, worst-case stuffing); the real VehicleReader in another process
must accept every vehicle-state frame, none out of order. Pacing is by absolute deadlines, so a
busy machine makes the sender late, never the check wrong: the check is losslessness.
INVEHICLE_FULLLOAD_S shortens or lengthens the run (default 30 s).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from invehicle.bus.spec import open_bus
from invehicle.errors import BusError

from .helpers import report

PEER = Path(__file__).with_name("fullload_peer.py")
SECONDS = float(os.environ.get("INVEHICLE_FULLLOAD_S", "30"))
RATE = 7407.0


def _peer(role: str, spec: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(PEER), role, "--bus", spec, *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.slow
@pytest.mark.hil
def test_reader_is_lossless_at_full_bus_load_across_processes(mcast_group):
    try:
        open_bus(mcast_group).shutdown()
    except BusError as exc:
        pytest.skip(f"no multicast here: {exc}")
    receiver = _peer("receive", mcast_group, "--timeout", str(SECONDS * 3 + 60))
    try:
        assert receiver.stdout.readline().strip() == "READY", receiver.stderr.read()
        sender = _peer("send", mcast_group, "--seconds", str(SECONDS), "--rate", str(RATE))
        out, err = sender.communicate(timeout=SECONDS * 3 + 60)
        assert sender.returncode == 0, err
        sent = json.loads(out.splitlines()[-1])
        out, err = receiver.communicate(timeout=SECONDS + 60)
    finally:
        for proc in (receiver, locals().get("sender")):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    assert receiver.returncode == 0, err
    got = json.loads(out.splitlines()[-1])
    report(f"full load: sender {sent['total']} frames in {sent['wall_s']:.2f} s = "
           f"{sent['rate_fps']:.0f} frames/s (target {RATE:.0f}), {sent['report']} SteerReport1 + "
           f"{sent['velocity']} VehicleVelocity; sender CPU {sent['cpu_s']:.2f} s, at most "
           f"{sent['max_behind_s'] * 1e3:.1f} ms behind schedule")
    report(f"full load: reader lost {got['lost']}, out of order {got['out_of_order']}; CPU "
           f"{got['cpu_s']:.2f} s over {got['wall_s']:.2f} s = "
           f"{100 * got['cpu_s'] / got['wall_s']:.0f}% of one core, "
           f"{got['cpu_us_per_frame']:.1f} us per frame")
    assert got["finished"], got
    assert got["sent"] == {k: sent[k] for k in ("report", "velocity", "filler")}
    assert got["lost"] == {"report": 0, "velocity": 0, "filler": 0}
    assert got["out_of_order"] == {"report": 0, "velocity": 0, "filler": 0}
    assert got["accepted"] == sent["report"] + sent["velocity"]
    assert got["rejected"] == {"unknown_id": sent["filler"] + 1}  # + the end marker
    assert got["field_updates"] == 4 * sent["report"] + sent["velocity"]  # angle torque 2 flags
    assert got["bus_errors"] == 0
    assert sent["report"] == int(SECONDS * 100) and sent["velocity"] == int(SECONDS * 50)
