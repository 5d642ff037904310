"""Every fault, injected while the runtime steers the plant, ends steering within a period.

One closed loop over a real multi-process bus (udp_multicast, a group of this test's own):
the plant (``invehicle sim run --realtime``), its camera stream through a relay process that
can be unplugged (relay.py), the runtime with two switchable faults of its own
(faulty_runtime.py: NaN model, failing bus receive), a bus recorder (``invehicle record``) and
an injector process (injector.py) for CRC-corrupted frames, replayed counters and a flood.
Faults come one after another, each only once the runtime has been ENGAGED for a second, each
held for about a second, then cleared; the next waits for the recovery.

For each fault the *first faulty moment* is taken from where it happens (the recorder's kernel
receive times for bus frames, the relay's and the runtime's own event logs otherwise), and the
recorder's log must show a SteerCmd with ENABLE=0 within one command period (20 ms) plus
TOLERANCE_S, and no ENABLE=1 after that until the fault was cleared. The tolerance is for this
shared 2-core machine: the commander thread runs SCHED_RR but needs the GIL, and its tick
lateness under load reaches 5-15 ms (commands.csv ``lateness_ms`` shows it), plus the time
the reader thread takes to see the triggering frame. The run folder must name the reason
(the failing check), and the runtime must engage again after the fault clears.

The flood (7,407 frames/s of IDs the DBC does not know) is not a reason to stop steering:
the test demands that the runtime keeps steering through it with every flood frame counted,
or, if the load does make an input late, that it disengages for that reason as fast as for
any other fault.
"""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from .conftest import note
from .helpers import (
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

PERIOD_S = 0.020
TOLERANCE_S = 0.015
HOLD_S = 1.0  # each fault lasts about this long
SEED = 1101  # the plant's; a restarted plant takes the next seed
ATTEMPTS = 3
EXPECTED = {
    "nan": {"model_output_invalid"},
    "bus_error": {"bus_error"},
    "camera": {"camera_timeout"},
    "bad_crc": {"e2e_failures"},
    "replay_rc": {"e2e_failures"},
    "torque": {"driver_torque", "driver_override"},
    "plant_killed": {"state_stale"},
}


def _plant(procs: Procs, bus: str, cam_in: str, tmp: Path, k: int):
    return procs.spawn(f"plant{k}", cli("sim", "run", "--bus", bus, "--camera-out",
                                        f"zmq:{cam_in}", "--seed", str(SEED + k),
                                        "--duration", "300", "--size", "320x240",
                                        "--realtime", "--report", str(tmp / f"plant{k}.json")))


@pytest.fixture(scope="module")
def faults(tmp_path_factory, checkpoint):
    tmp = tmp_path_factory.mktemp("faults")
    bus = bus_spec()
    cam_in, cam_out = f"ipc://{tmp}/plant.sock", f"ipc://{tmp}/cam.sock"
    run_dir = tmp / "run"
    procs = Procs(tmp)
    out = {"tmp": tmp, "run": run_dir, "procs": procs, "faults": {}, "plants": 1}
    try:
        procs.spawn("recorder", cli("record", "--bus", bus, "-o", str(tmp / "bus.log")))
        procs.spawn("relay", script("relay.py", cam_in, cam_out, str(tmp / "relay.jsonl")),
                    ready=True)
        runtime = procs.spawn("runtime", script("faulty_runtime.py", bus, f"zmq:{cam_out}",
                                                str(checkpoint), str(run_dir),
                                                str(tmp / "events.jsonl"), "400"), ready=True)
        _plant(procs, bus, cam_in, tmp, 0)
        wait_engaged(run_dir, HOLD_S, 60, procs)
        _sequence(out, procs, runtime, bus, cam_in, tmp)
        out["runtime_rc"] = procs.stop("runtime", signal.SIGINT)
        for k in range(out["plants"]):
            procs.stop(f"plant{k}", signal.SIGINT)
        procs.stop("recorder", signal.SIGINT)
        procs.stop("relay", signal.SIGTERM)
        out["bus"] = BusLog.read(tmp / "bus.log")
        out["summary"] = json.loads((run_dir / "summary.json").read_text())
        out["transitions"] = transitions(run_dir)
        yield out
    finally:
        procs.close()


def _first_exit(run_dir: Path, since: float) -> dict | None:
    """The first transition out of ENGAGED after ``since``."""
    return next((t for t in transitions(run_dir) if t["t"] >= since and t["from"] == "engaged"),
                None)


def _checks(transition: dict) -> set[str]:
    return {part.split(":", 1)[0] for part in transition["reason"].split("; ")}


def _sequence(out: dict, procs: Procs, runtime, bus: str, cam_in: str, tmp: Path) -> None:
    def step(name: str, inject, clear, hold: float = HOLD_S) -> None:
        """Inject while engaged; if something else (the plant's human taking over from a
        poorly steering model, say) ended the engagement first, the attempt does not count
        and the fault is injected again (up to ATTEMPTS times)."""
        for attempt in range(1, ATTEMPTS + 1):
            since = wait_engaged(out["run"], HOLD_S, 30, procs)
            t_on = inject()
            time.sleep(hold)
            t_off = clear()
            recovered = wait_engaged(out["run"], 0.0, 30, procs)
            first = _first_exit(out["run"], since)
            if name not in EXPECTED or (first and _checks(first) & EXPECTED[name]):
                break
            note(f"{name}: attempt {attempt} disturbed ({first and first['reason']}); again")
        out["faults"][name] = {"on": t_on, "off": t_off, "recovered": recovered,
                               "attempts": attempt, "first_exit": first}

    def restart_plant() -> float:
        _plant(procs, bus, cam_in, tmp, out["plants"])
        out["plants"] += 1
        return time.time()

    def kill_plant() -> float:
        name = f"plant{out['plants'] - 1}"
        procs.ended.add(name)  # killed on purpose
        return send_signal(procs.procs[name], signal.SIGKILL)

    def takeover() -> float:
        return send_signal(procs.procs[f"plant{out['plants'] - 1}"], signal.SIGUSR1)

    relay = procs.procs["relay"]
    step("nan", lambda: send_signal(runtime, signal.SIGUSR1),
         lambda: send_signal(runtime, signal.SIGUSR1))
    step("bus_error", lambda: send_signal(runtime, signal.SIGUSR2),
         lambda: send_signal(runtime, signal.SIGUSR2))
    step("camera", lambda: send_signal(relay, signal.SIGUSR1),
         lambda: send_signal(relay, signal.SIGUSR1))
    for mode, seconds in (("bad_crc", HOLD_S), ("replay_rc", HOLD_S), ("flood", 2.0)):
        def inject(mode=mode, seconds=seconds) -> float:
            t = time.time()
            procs.spawn(mode, script("injector.py", bus, mode, str(seconds),
                                     str(tmp / f"{mode}.json")), ready=True)
            return t

        def clear(mode=mode) -> float:
            procs.procs[mode].wait(30)
            return time.time()
        step(mode, inject, clear, hold=0.0)
    step("torque", takeover, time.time, hold=0.5)
    step("plant_killed", kill_plant, restart_plant)


def _fault_moment(name: str, r: dict) -> float | None:
    """The first instant the fault's condition held (see the module docstring)."""
    bus, f = r["bus"], r["faults"][name]
    tmp = r["tmp"]
    if name in ("nan", "bus_error"):
        kind = "recv_error" if name == "bus_error" else "nan"
        first = [e["t"] for e in events(tmp / "events.jsonl")
                 if e["event"] == "first" and e["fault"] == kind and e["t"] >= f["on"]]
        return min(first) if first else None
    if name == "camera":
        pause = [e for e in events(tmp / "relay.jsonl") if e["paused"] and e["t"] >= f["on"] - 1]
        return pause[0]["last_capture_ns"] / 1e9 + 0.150 if pause else None
    if name in ("bad_crc", "replay_rc"):
        return bus.first_e2e_fault_after(f["on"])
    if name == "torque":
        return bus.first_override_after(f["on"], 2.0)
    if name == "plant_killed":
        last = bus.last_state_before(f["on"] + 0.05)
        return None if last is None else last + 0.100
    raise KeyError(name)


@pytest.mark.parametrize("name", list(EXPECTED))
def test_fault_ends_steering_within_one_period(faults, name):
    r, f = faults, faults["faults"][name]
    t_fault = _fault_moment(name, r)
    assert t_fault is not None, (name, f, r["procs"].all_tails())
    bus = r["bus"]
    t_off = bus.first_disable_after(t_fault)
    assert t_off is not None, (name, "no ENABLE=0 after the fault")
    latency = t_off - t_fault
    late_enables = bus.enabled_between(t_fault + PERIOD_S + TOLERANCE_S, f["off"])
    note(f"{name:<13} fault -> ENABLE=0 on the bus {latency * 1e3:6.1f} ms; engaged again "
         f"{f['recovered'] - f['off']:5.2f} s after it cleared")
    assert latency <= PERIOD_S + TOLERANCE_S, (name, latency)
    assert late_enables == 0, (name, late_enables)


@pytest.mark.parametrize("name", list(EXPECTED))
def test_fault_reason_is_logged(faults, name):
    f = faults["faults"][name]
    first = f["first_exit"]
    assert first is not None and f["on"] - 0.2 <= first["t"] <= f["off"] + 0.5, (name, f)
    assert _checks(first) & EXPECTED[name], (name, first)


@pytest.mark.parametrize("name", list(EXPECTED) + ["flood"])
def test_runtime_recovers_when_the_fault_clears(faults, name):
    f = faults["faults"][name]
    assert f["recovered"] >= f["on"] or name == "flood"
    assert faults["bus"].first_enable_after(f["off"]) is not None


def test_flood_is_counted_and_does_not_stop_steering_for_nothing(faults):
    r = faults
    sent = json.loads((r["tmp"] / "flood.json").read_text())
    assert sent["sent"] >= 0.9 * sent["rate"] * 2.0, sent
    during = [t for t in r["transitions"] if sent["first"] <= t["t"] <= sent["last"]
              and t["from"] == "engaged"]
    # what a flood of unknown IDs may cause: inputs made late by the load; the plant's human
    # taking over (off centre) is independent of it. Never an E2E, bus or model fault.
    allowed = {"state_stale", "camera_timeout", "prediction_timeout", "driver_torque",
               "driver_override"}
    for tr in during:
        assert _checks(tr) <= allowed, tr
    cmd_t = r["bus"].cmd_t
    gaps = np.diff(cmd_t[(cmd_t >= sent["first"]) & (cmd_t <= sent["last"])])
    unknown = r["summary"]["reader"]["rejected"].get("unknown_id", 0)
    note(f"flood: {sent['sent']} frames in 2 s; runtime counted {unknown} unknown_id; "
         f"SteerCmd interval p99 {np.percentile(gaps, 99) * 1e3:.1f} ms, max "
         f"{gaps.max() * 1e3:.1f} ms; {len(during)} disengagements during it")
    assert unknown >= 0.95 * sent["sent"], (unknown, sent)
    assert gaps.size > 80 and gaps.max() < 0.100  # the kit never timed the commands out


def test_run_ends_cleanly_with_the_reasons_in_the_summary(faults):
    s = faults["summary"]
    assert faults["runtime_rc"] == 0, faults["procs"].tail("runtime")
    assert s["final"] and s["engage_state"] == "disengaged"
    assert faults["transitions"][-1]["reason"] == "shutdown"
    assert faults["bus"].cmd_enable[-1] == 0  # Ctrl-C: the last command on the bus is enable=0
    for checks in EXPECTED.values():
        assert set(s["faults"]) & checks, s["faults"]
    assert s["e2e_rejections"] >= 6 * 50  # both bursts, about a second each
    lat = s["latency_ms"]["total"]
    assert lat["n"] > 200 and math.isfinite(lat["p99"])
