"""Every fault, injected while the runtime steers the plant, ends steering within a period.

One closed loop over a real multi-process bus (udp_multicast, a group of this test's own):
the plant (``invehicle sim run --realtime``), its camera stream through a relay process that
can be unplugged (relay.py), the runtime with two switchable faults of its own
(faulty_runtime.py: NaN model, failing bus receive), a bus recorder (``invehicle record``) and
an injector process (injector.py) for CRC-corrupted frames, replayed counters and a flood.
Faults come one after another, each only once the runtime has been ENGAGED for a second, each
held for about a second, then cleared; the next waits for the recovery.

For each fault the *first faulty moment* is taken from where it happens (the recorder's kernel
receive times for bus frames, the relay's and the runtime's own event logs otherwise). The
first SteerCmd with ENABLE=0 the recorder saw after it must be the runtime's own command of
the tick that saw the fault, and no ENABLE=1 may follow until the fault was cleared. How soon
is judged in commands and against what the same run measured, never against a fixed time (the
machine is shared, and its load makes every thread late by whatever it makes it late):

* a timeout the safety layer evaluates at each tick from timestamps (camera, plant killed):
  the first command of a tick that started after the fault has ENABLE=0, exactly;
* a NaN prediction: the first command whose tick carried that prediction has ENABLE=0;
* and, for every fault, ENABLE=0 is on the bus within one command period (20 ms) plus what
  the runtime's own record (commands.csv) says held that command up: its tick's lateness
  after its deadline and its own send time, and, where another thread must see the fault
  first (the model's handoff, the reader's receive error or frame), that thread's delay, from
  its own record: for the model, frames.csv ``t_predicted``; for the reader, commands.csv
  ``reader_t`` (when it handed over the newest fact the tick acted on). An earlier version
  took the reader's delay as no longer than the commander's worst lateness in the window; a
  CI run under load showed the reader 2.4 ms later than that. The figures are printed in
  the HIL summary.

The run folder must name the reason (the failing check), and the runtime must engage again
after the fault clears.

The flood (7,407 frames/s of IDs the DBC does not know) is not a reason to stop steering:
the test demands that the runtime keeps steering through it with every flood frame counted,
or, if the load does make an input late, that it disengages for that reason as fast as for
any other fault; every command it sent meanwhile is on the bus, and every gap between two is
one its own record explains.
"""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from invehicle.bus.logio import LogReader
from invehicle.runtime.report import read_table

from .conftest import note
from .helpers import (
    CLOCK_EPS_S,
    CMD_ID,
    REPORT_ID,
    VELOCITY_ID,
    BusLog,
    CommandLog,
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
TIMED = {"camera", "plant_killed"}  # evaluated at each tick from timestamps: no other thread
READER = {"bus_error", "bad_crc", "replay_rc", "torque"}  # the reader thread must see it first
INJECTED = ("bad_crc", "replay_rc", "flood")  # injector.py processes; their files say when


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
        # the witness gets a large receive buffer: under the flood on a loaded machine it must
        # catch up, not lose commands (that would be the witness failing, not the runtime)
        procs.spawn("recorder", cli("record", "--bus", f"{bus},rcvbuf={8 << 20}", "-o",
                                    str(tmp / "bus.log")))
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
        out["commands"] = CommandLog.read(run_dir)
        out["frames"] = read_table(run_dir / "frames.csv")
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
    def step(name: str, inject, clear, hold: float = HOLD_S, prepare=None) -> None:
        """Inject while engaged; if something else (the plant's human taking over from a
        poorly steering model, say) ended the engagement first, the attempt does not count
        and the fault is injected again (up to ATTEMPTS times). ``prepare`` runs before the
        engagement is waited for (an injector process's start-up, seconds on a loaded
        machine, must not open a window for such a disturbance)."""
        for attempt in range(1, ATTEMPTS + 1):
            if prepare is not None:
                prepare()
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
        def prepare(mode=mode, seconds=seconds) -> None:  # started, waiting for SIGUSR1
            procs.spawn(mode, script("injector.py", bus, mode, str(seconds),
                                     str(tmp / f"{mode}.json"), "--on-sigusr1"), ready=True)

        def inject(mode=mode) -> float:
            return send_signal(procs.procs[mode], signal.SIGUSR1)

        def clear(mode=mode) -> float:
            procs.procs[mode].wait(30)
            return time.time()
        step(mode, inject, clear, hold=0.0, prepare=prepare)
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


def _cleared(name: str, r: dict) -> float:
    """When the fault stopped: the injector's own last injection (its process exits later),
    else when the test cleared it."""
    off = r["faults"][name]["off"]
    if name in INJECTED:
        last = json.loads((r["tmp"] / f"{name}.json").read_text())["last"]
        return min(off, last) if last is not None else off
    return off


def _nan_predictions(r: dict, t_fault: float) -> tuple[np.ndarray, float] | None:
    """The NaN predictions the model thread made from the fault on (their frames' capture
    times on the CAN clock, as commands.csv's ``prediction_t`` names them) and when it had the
    first (``t_predicted``): the runtime's own record (frames.csv)."""
    frames = r["frames"]
    t_pred = frames["t_predicted"]
    nan = (frames["ready"] == 1) & np.isnan(frames["pred_angle"]) & (t_pred >= t_fault - CLOCK_EPS_S)
    if not nan.any():
        return None
    return frames["t_frame"][nan], float(np.min(t_pred[nan]))


def _prediction_t(r: dict) -> np.ndarray:
    """commands.csv ``prediction_t``: the capture time of the prediction each tick carried."""
    return read_table(r["run"] / "commands.csv")["prediction_t"]


@pytest.mark.parametrize("name", list(EXPECTED))
def test_fault_ends_steering_within_one_period(faults, name):
    r, f = faults, faults["faults"][name]
    t_fault = _fault_moment(name, r)
    assert t_fault is not None, (name, f, r["procs"].all_tails())
    bus, cmds = r["bus"], r["commands"]
    t_off = bus.first_disable_after(t_fault)
    assert t_off is not None, (name, "no ENABLE=0 after the fault")
    k = cmds.row_of(t_off)  # the runtime's tick whose command that is
    assert k is not None and cmds.enable[k] == 0, (
        name, "the first ENABLE=0 after the fault is no command the runtime logged", t_off)
    rows = np.arange(len(cmds.t))
    # ticks that started after the fault and still sent ENABLE=1 (the counted form of "how soon")
    still = int(((cmds.t > t_fault) & (rows < k) & cmds.sent & (cmds.enable == 1)).sum())
    latency = t_off - t_fault
    own = float(cmds.lateness[k] + cmds.work[k])  # what held the ENABLE=0 tick itself up
    handoff = 0.0
    if name == "nan":
        nan = _nan_predictions(r, t_fault)
        assert nan is not None, (name, "no NaN prediction in frames.csv after the fault")
        t_frames, t_first = nan
        carrying = np.flatnonzero(np.isin(np.round(_prediction_t(r), 6), np.round(t_frames, 6)))
        assert carrying.size and cmds.enable[carrying[0]] == 0, (
            name, "the first command carrying a NaN prediction was not ENABLE=0")
        handoff = max(t_first - t_fault, 0.0)  # the model thread's own record
    elif name in READER:
        # the reader thread sees it first: its own record, commands.csv reader_t (when it
        # handed over the newest fact tick k acted on; tick k-1 started before that, so tick
        # k is at most a period and its own lateness later); for the receive error it includes
        # faulty_runtime.py's own 2 ms between logging the failure and raising it
        assert np.isfinite(cmds.reader_t[k]), (name, "tick k has no reader time", k)
        handoff = max(float(cmds.reader_t[k]) - t_fault, 0.0)
    bound = PERIOD_S + own + handoff
    late_enables = bus.enabled_between(t_off, _cleared(name, r))
    note(f"{name:<13} fault -> ENABLE=0 on the bus {latency * 1e3:6.1f} ms (bound "
         f"{bound * 1e3:5.1f}: period + tick lateness and send {own * 1e3:4.1f} + handoff "
         f"{handoff * 1e3:4.1f}); {still} command(s) still enabled after it; engaged again "
         f"{f['recovered'] - f['off']:5.2f} s after it cleared")
    if name in TIMED:
        assert still == 0, (name, "a tick after the fault still commanded ENABLE=1", still)
    assert latency <= bound + CLOCK_EPS_S, (name, latency, bound)
    assert late_enables == 0, (name, late_enables)


@pytest.mark.parametrize("name", list(EXPECTED))
def test_fault_reason_is_logged(faults, name):
    f = faults["faults"][name]
    first = f["first_exit"]
    # the exit of this episode: after the injection began, before the recovery waited for
    assert first is not None and f["on"] - 0.2 <= first["t"] <= f["recovered"], (name, f)
    assert _checks(first) & EXPECTED[name], (name, first)


@pytest.mark.parametrize("name", list(EXPECTED) + ["flood"])
def test_runtime_recovers_when_the_fault_clears(faults, name):
    f = faults["faults"][name]
    assert f["recovered"] >= f["on"] or name == "flood"
    assert faults["bus"].first_enable_after(f["off"]) is not None


def test_flood_is_counted_and_does_not_stop_steering_for_nothing(faults):
    r = faults
    sent = json.loads((r["tmp"] / "flood.json").read_text())
    planned = sent["rate"] * 2  # the injector's own plan: every 1 ms batch goes out, if late
    assert sent["sent"] + sent["errors"] == planned and sent["sent"] >= 0.9 * planned, sent
    during = [t for t in r["transitions"] if sent["first"] <= t["t"] <= sent["last"]
              and t["from"] == "engaged"]
    # what a flood of unknown IDs may cause: inputs made late by the load; the plant's human
    # taking over (off centre) is independent of it. Never an E2E, bus or model fault.
    allowed = {"state_stale", "camera_timeout", "prediction_timeout", "driver_torque",
               "driver_override"}
    for tr in during:
        assert _checks(tr) <= allowed, tr
    # every command the runtime sent during the flood is on the bus, inside its own tick's
    # send window, and every gap between two is one the commander's own record explains
    cmds, cmd_t = r["commands"], r["bus"].cmd_t
    on_bus = cmd_t[(cmd_t >= sent["first"]) & (cmd_t <= sent["last"])]
    rows = [cmds.row_of(t) for t in on_bus]
    assert on_bus.size and None not in rows, "a command on the bus that no tick of the runtime sent"
    ticked = np.flatnonzero(cmds.sent)
    ticked = ticked[(ticked >= rows[0]) & (ticked <= rows[-1])]
    # udp_multicast has no single bus: each receiver keeps its own datagrams, and a witness
    # starved of CPU under the flood drops some from its full socket buffer. Its own loss is
    # measured here, from the flood frames it recorded against those the injector sent, and a
    # missing command must be explained by it; every command it did record is in order.
    witness_lost = sent["sent"] - _flood_frames_recorded(r["tmp"] / "bus.log", sent)
    missing = sorted(set(ticked.tolist()) - set(rows))
    assert rows == sorted(set(rows)) and set(rows) <= set(ticked.tolist()), rows
    assert len(missing) <= max(witness_lost, 0), (
        f"commands the runtime sent during the flood missing on the bus: {missing}, but the "
        f"witness lost only {witness_lost} flood frames")
    explained = [cmds.grid_bound(k, PERIOD_S) - (cmds.t[k] - cmds.t[k - 1]) for k in rows[1:]]
    gaps = np.diff(on_bus)
    unknown = r["summary"]["reader"]["rejected"].get("unknown_id", 0)
    note(f"flood: {sent['sent']} frames in 2 s (injector at most {sent['max_behind_s'] * 1e3:.0f}"
         f" ms behind); runtime counted {unknown} unknown_id; {on_bus.size} SteerCmd meanwhile, "
         f"interval p99 {np.percentile(gaps, 99) * 1e3:.1f} ms, max {gaps.max() * 1e3:.1f} ms "
         f"(the kit's timeout: 100 ms), each explained by the commander's record with "
         f"{min(explained) * 1e3:.1f} ms to spare; {len(during)} disengagements during it")
    assert min(explained) >= -CLOCK_EPS_S, "the commander went silent beyond its own lateness"
    assert unknown >= 0.95 * sent["sent"], (unknown, sent)


def _flood_frames_recorded(path: Path, sent: dict) -> int:
    """Frames of IDs the DBC does not know (the flood's) that the witness recorded."""
    known = {CMD_ID, REPORT_ID, VELOCITY_ID}
    return sum(1 for msg in LogReader(path) if msg.arbitration_id not in known
               and sent["first"] - 1.0 <= msg.timestamp <= sent["last"] + 1.0)


def test_run_ends_cleanly_with_the_reasons_in_the_summary(faults):
    s = faults["summary"]
    assert faults["runtime_rc"] == 0, faults["procs"].tail("runtime")
    assert s["final"] and s["engage_state"] == "disengaged"
    assert faults["transitions"][-1]["reason"] == "shutdown"
    assert faults["bus"].cmd_enable[-1] == 0  # Ctrl-C: the last command on the bus is enable=0
    for checks in EXPECTED.values():
        assert set(s["faults"]) & checks, s["faults"]
    # both bursts were rejected, each for its own reason: at least one burst of each (how
    # many the injectors made in their second depends on how many genuine frames they saw
    # in it, a count of time: reported)
    rejected, burst = s["reader"]["rejected"], 6
    injected = {mode: json.loads((faults["tmp"] / f"{mode}.json").read_text())["injected"]
                for mode in ("bad_crc", "replay_rc")}
    note(f"E2E: injected {injected}, the runtime rejected {rejected}")
    assert injected["bad_crc"] >= burst and injected["replay_rc"] >= burst, injected
    assert rejected.get("bad_crc", 0) >= burst and rejected.get("bad_counter", 0) >= burst, (
        rejected, injected)
    # every commanded frame has its latency sample (the run's own count, not a rate)
    lat = s["latency_ms"]["total"]
    assert lat["n"] == s["frames"]["commanded"] > 0 and math.isfinite(lat["p99"]), (lat, s["frames"])
