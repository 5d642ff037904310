"""Helpers of the HIL tests: processes (always reaped by PID), bus specs, reading the logs.

Every time here is Unix-epoch seconds on this host's clock: the recorder's kernel receive
timestamps, the runtime's run folder and the injectors' event files all use it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from invehicle.bus.logio import LogReader
from invehicle.bus.spec import private_udp_spec
from invehicle.bus.validate import FrameValidator
from invehicle.vehicle.profile import load_profile

HERE = Path(__file__).parent
PROFILE = load_profile("dbw")
CODEC = PROFILE.codec()
REPORT_ID = CODEC.spec("SteerReport1").message.frame_id
CMD_SPEC = CODEC.spec("SteerCmd")
CMD_ID = CMD_SPEC.message.frame_id
VELOCITY_ID = CODEC.spec("VehicleVelocity").message.frame_id


def bus_spec() -> str:
    """A udp_multicast group and port of this test's own (no cross-talk with other runs)."""
    return private_udp_spec()


@dataclass
class Procs:
    """Child processes of one test; :meth:`close` ends every one still running, by PID."""

    logs: Path
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    ended: set[str] = field(default_factory=set)  # stopped or killed on purpose

    def spawn(self, name: str, cmd: list[str], ready: bool = False,
              timeout: float = 90.0) -> subprocess.Popen:
        """Start ``cmd``; with ``ready``, wait for it to print READY (its stdout goes to a
        log file either way)."""
        log = open(self.logs / f"{name}.log", "w")  # noqa: SIM115 - closed in close()
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
        proc.log_file = log  # type: ignore[attr-defined]
        self.procs[name] = proc
        if ready:
            self.wait_for_line(name, "READY", timeout)
        return proc

    def wait_for_line(self, name: str, text: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        path = self.logs / f"{name}.log"
        while time.monotonic() < deadline:
            if text in path.read_text(errors="replace"):
                return
            if self.procs[name].poll() is not None:
                raise AssertionError(f"{name} exited early:\n{self.tail(name)}")
            time.sleep(0.1)
        raise AssertionError(f"{name}: no {text!r} within {timeout} s:\n{self.tail(name)}")

    def stop(self, name: str, sig: int = signal.SIGINT, timeout: float = 30.0) -> int:
        proc = self.procs[name]
        self.ended.add(name)
        if proc.poll() is None:
            proc.send_signal(sig)
        try:
            return proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            return proc.wait()

    def check_alive(self) -> None:
        """Raise (with the logs) if a process that should be running has exited."""
        for name, proc in self.procs.items():
            if proc.poll() is not None and proc.returncode != 0 and name not in self.ended:
                raise AssertionError(f"{name} exited with {proc.returncode}:\n{self.tail(name)}")

    def tail(self, name: str, chars: int = 3000) -> str:
        path = self.logs / f"{name}.log"
        return path.read_text(errors="replace")[-chars:] if path.is_file() else ""

    def all_tails(self) -> str:
        return "\n".join(f"--- {n}\n{self.tail(n, 1500)}" for n in self.procs)

    def close(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs.values():
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            proc.log_file.close()


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "invehicle.cli", *args]


def script(name: str, *args: str) -> list[str]:
    return [sys.executable, str(HERE / name), *args]


def send_signal(proc: subprocess.Popen, sig: int) -> float:
    """Signal ``proc`` (by its PID); returns when."""
    t = time.time()
    os.kill(proc.pid, sig)
    return t


# -- the recorder's log ------------------------------------------------------------------------
@dataclass
class BusLog:
    """SteerCmd and SteerReport1 frames of a candump log, in arrival order."""

    cmd_t: np.ndarray
    cmd_enable: np.ndarray
    report_t: np.ndarray
    report_torque: np.ndarray
    report_override: np.ndarray
    state_t: np.ndarray  # accepted SteerReport1 and VehicleVelocity frames
    e2e_fail_t: np.ndarray  # receive times at which SteerReport1's failure run reached 5
    frames: int

    @classmethod
    def read(cls, path: Path) -> BusLog:
        validator = FrameValidator(CODEC)
        cmd_t, cmd_en, rep_t, torque, override, fail_t = [], [], [], [], [], []
        state_t: list[float] = []
        frames = 0
        for msg in LogReader(path):
            frames += 1
            if msg.arbitration_id == CMD_ID:
                sig = CMD_SPEC.message.decode(bytes(msg.data), decode_choices=False)
                cmd_t.append(msg.timestamp)
                cmd_en.append(int(sig["ENABLE"]))
            elif msg.arbitration_id == REPORT_ID:
                verdict = validator.check(msg)
                if getattr(verdict, "reason", None) is None:
                    rep_t.append(msg.timestamp)
                    torque.append(verdict.signals["TORQUE"])
                    override.append(int(verdict.signals["OVERRIDE_ACTIVE"]))
                    state_t.append(msg.timestamp)
                elif validator.e2e_failure_run("SteerReport1") == 5:
                    fail_t.append(msg.timestamp)
            elif msg.arbitration_id == VELOCITY_ID:
                if getattr(validator.check(msg), "reason", None) is None:
                    state_t.append(msg.timestamp)
        arr = np.asarray
        return cls(arr(cmd_t), arr(cmd_en), arr(rep_t), arr(torque), arr(override),
                   np.sort(arr(state_t)), arr(fail_t), frames)

    def first_disable_after(self, t: float) -> float | None:
        """Receive time of the first SteerCmd with ENABLE=0 at or after ``t``."""
        idx = np.flatnonzero((self.cmd_t >= t) & (self.cmd_enable == 0))
        return float(self.cmd_t[idx[0]]) if idx.size else None

    def enabled_between(self, t0: float, t1: float) -> int:
        return int(((self.cmd_t >= t0) & (self.cmd_t < t1) & (self.cmd_enable == 1)).sum())

    def first_enable_after(self, t: float) -> float | None:
        idx = np.flatnonzero((self.cmd_t >= t) & (self.cmd_enable == 1))
        return float(self.cmd_t[idx[0]]) if idx.size else None

    def last_state_before(self, t: float) -> float | None:
        """The last accepted vehicle-state frame (SteerReport1/VehicleVelocity) before ``t``."""
        idx = np.flatnonzero(self.state_t < t)
        return float(self.state_t[idx[-1]]) if idx.size else None

    def first_override_after(self, t: float, threshold: float) -> float | None:
        hit = (self.report_t >= t) & ((np.abs(self.report_torque) > threshold)
                                       | (self.report_override == 1))
        idx = np.flatnonzero(hit)
        return float(self.report_t[idx[0]]) if idx.size else None

    def first_e2e_fault_after(self, t: float) -> float | None:
        idx = np.flatnonzero(self.e2e_fail_t >= t)
        return float(self.e2e_fail_t[idx[0]]) if idx.size else None


# Slack between two readings of this host's clocks on either side of one system call (the
# recorder's kernel receive time of a frame and the runtime's own clock around its send) and
# for the microseconds the files keep: bookkeeping, not a tolerance for load.
CLOCK_EPS_S = 0.002


@dataclass
class CommandLog:
    """The commander's own record of its ticks (the run folder's commands.csv), in order.

    ``t``: the CAN clock when the tick read its inputs (before the send); ``t_sent``: after the
    send; ``lateness``: how late the tick woke after it was due (s); ``early``: how far before
    its grid time it was due (a fresh prediction brought it forward; negative: held after it
    for an expected prediction); ``shift``: how far the
    phase lock moved its grid time from one period after the last. Every time is Unix-epoch
    seconds, as the recorder's kernel receive times are, so a frame on the bus lies in its
    tick's ``[t, t_sent]``.
    """

    t: np.ndarray
    t_sent: np.ndarray
    lateness: np.ndarray
    enable: np.ndarray
    sent: np.ndarray
    reader_t: np.ndarray  # when the bus reader handed over the newest fact the tick acted on
    early: np.ndarray
    shift: np.ndarray

    @classmethod
    def read(cls, run_dir: Path) -> CommandLog:
        from invehicle.runtime.report import read_table

        table = read_table(Path(run_dir) / "commands.csv")
        return cls(table["t"], table["t_sent"], table["lateness_ms"] / 1e3,
                   table["enable"].astype(int), table["sent"].astype(bool), table["reader_t"],
                   table["early_ms"] / 1e3, table["shift_ms"] / 1e3)

    @property
    def work(self) -> np.ndarray:
        """Each tick's own time from reading its inputs to the end of its send (s)."""
        return self.t_sent - self.t

    def row_of(self, t_bus: float) -> int | None:
        """The tick whose frame the kernel stamped at ``t_bus`` (None if no tick explains it)."""
        k = int(np.searchsorted(self.t, t_bus + CLOCK_EPS_S, side="right")) - 1
        if k < 0 or not self.sent[k] or t_bus > self.t_sent[k] + CLOCK_EPS_S:
            return None
        return k

    def grid_bound(self, k: int, period: float) -> float:
        """The longest ``t[k] - t[k-1]`` the commander's own record explains, at any load.

        Tick k's grid time is one period plus the lock's ``shift[k]`` after tick k-1's (a
        late tick restarts the grid from itself); tick k-1 began no sooner than ``early[k-1]``
        before its grid time, and tick k no later than its own lateness after its grid time.
        Whatever held tick k up between waking and reading the clock also delays tick k+1,
        which was due at most ``period + shift[k+1] + early[k]`` after tick k began, by as
        much less its own work. So ``t[k] - t[k-1] <= 2 * period + lateness[k] +
        lateness[k+1] - work[k] + early[k-1] + early[k] + shift[k] + shift[k+1]``. A tick held
        past its grid time (negative ``early``) was due that much later: ``held = max(-early,
        0)`` of ticks k and k+1 is added and ``early`` counts only where positive. The last
        row (stop's ENABLE=0, or the last tick before a kill) has no next tick: the worst
        lateness and the largest shift of the run stand in for it, and for its hold the
        longest a hold can be, half a period.
        """
        e = self.early
        if k + 1 < len(self.t):
            after, next_shift = self.lateness[k + 1], self.shift[k + 1]
            next_held = max(-float(e[k + 1]), 0.0)
        else:
            after, next_shift = float(self.lateness.max()), max(float(self.shift.max()), 0.0)
            next_held = period / 2
        # early counts where positive, the hold where negative: |early| for tick k itself
        return 2 * period + float(self.lateness[k] + after - self.work[k]
                                  + max(float(e[k - 1]), 0.0) + abs(float(e[k]))
                                  + self.shift[k] + next_shift + next_held)


def transitions(run_dir: Path) -> list[dict]:
    path = run_dir / "transitions.jsonl"
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def engaged_since(run_dir: Path) -> float | None:
    """When the runtime last became ENGAGED, if it still is (None otherwise)."""
    trs = transitions(run_dir)
    if trs and trs[-1]["to"] == "engaged":
        return float(trs[-1]["t"])
    return None


def wait_engaged(run_dir: Path, hold_s: float, timeout: float, procs: Procs) -> float:
    """Wait until the runtime has been ENGAGED for ``hold_s``; returns since when. Fails at
    once if one of ``procs`` has died."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        procs.check_alive()
        since = engaged_since(run_dir)
        if since is not None and time.time() - since >= hold_s:
            return since
        time.sleep(0.05)
    raise AssertionError(f"not engaged for {hold_s} s within {timeout} s; transitions: "
                         f"{transitions(run_dir)[-6:]}")


def events(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
