"""The runtime and the simulated plant as separate processes on a real vcan interface.

``invehicle run`` imports torch and loads the model at start-up, which takes 1-3 minutes in the
emulated guest. So the loop is started at the beginning of the session, on its own interface
(``vcan1`` by default: the rest of the group needs a quiet vcan0), and runs in the background
while the other tests run; a thread here stops it after :data:`RUN_S` seconds of the runtime
being up, and the closed-loop test, ordered last, only judges what it left behind.

Processes: ``candump -L`` (SteerCmd only, a kernel filter) as the independent witness,
``invehicle sim run`` (the plant: SteerReport1/VehicleVelocity out, SteerCmd in, its kit checks
CRC, counter and timeout) and ``invehicle run --kernel-filters --engage auto`` (reader, state
estimator, safety, 50 Hz commander). The plant publishes no camera stream: rendering and the
model's inference at 20 FPS do not fit the emulated CPU beside the other tests, so the runtime
never engages and commands ENABLE=0 throughout; steering itself is what tests/hil proves on
the host. ``python -m cantools decode`` starts with the loop (its start-up overlaps) and gets
the capture on its stdin at the end.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from pathlib import Path

from invehicle.paths import dbc_dir, models_dir

from .helpers import DEADLINE_ENV, Proc, invehicle, raw_sockets, spawn

__all__ = ["ClosedLoop", "RUN_S", "checkpoint", "CMD_ID"]

RUN_S = 12.0  # seconds of loop after the runtime reports its run folder
# The runtime's start-up in the emulated guest (torch, the model, the bus) took 80-250 s, and
# takes as long as the host's load makes it: inside the VM it is waited for until the group's
# own deadline (the VM timeout, INVEHICLE_VCAN_VM_TIMEOUT) less what the loop and the tests
# need after it; READY_S is the least wait, and the wait where no deadline is known.
READY_S = 420.0
AFTER_S = 120.0  # the loop's RUN_S, stopping it, and the closed-loop test's own checks
CMD_ID = 0x210  # SteerCmd
_NO_PLOT = ("import runpy, sys; sys.modules['matplotlib'] = None; "
            "runpy.run_module('cantools', run_name='__main__', alter_sys=True)")


def ready_wait_s() -> float:
    """How long to wait for the runtime's start-up (see :data:`READY_S`)."""
    deadline = os.environ.get(DEADLINE_ENV)
    if not deadline:
        return READY_S
    return max(READY_S, float(deadline) - time.time() - AFTER_S)


def checkpoint() -> Path | None:
    """A model for the runtime to load: the released sim model, else a committed one."""
    for name in ("deep_steering_sim.pt", "deep_steering_hmb3.pt", "pilotnet_hmb3.pt"):
        path = models_dir() / name
        if path.is_file():
            return path
    return None


class ClosedLoop:
    """Starts the loop's processes and stops them from a thread (see the module docstring)."""

    def __init__(self, iface: str, folder: Path, model: Path, sock_dir: Path) -> None:
        self.iface, self.folder, self.model = iface, folder, model
        self.camera = f"zmq:ipc://{sock_dir / 'cam.sock'}"  # on the guest's tmpfs: 9p has no sockets
        self.run_dir = folder / "run"
        self.capture = folder / "steercmd.log"
        self.procs: dict[str, Proc] = {}
        self.error: str | None = None
        self.ready_after: float | None = None
        self.rc: dict[str, int | None] = {}
        self._thread = threading.Thread(target=self._drive, name="closed-loop", daemon=True)

    def start(self) -> None:
        bus = f"socketcan:{self.iface}"
        self.procs["cantools"] = spawn("cantools", [
            sys.executable, "-c", _NO_PLOT, "decode", "--single-line", "--no-decode-choices",
            str(dbc_dir() / "dbw.dbc")], self.folder, pipe=True)
        before = raw_sockets(self.iface)
        self.procs["candump"] = spawn("steercmd.log", [
            "candump", "-L", "-r", str(8 << 20), f"{self.iface},{CMD_ID:03X}:7FF"], self.folder)
        self._wait_sockets(before, 1, 120)
        self.ready_wait = ready_wait_s()
        lifetime = str(round(self.ready_wait + 300))  # a backstop; the thread stops them
        self.procs["runtime"] = spawn("runtime", invehicle(
            "run", "--bus", bus, "--camera", self.camera, "--checkpoint", str(self.model),
            "--engage", "auto", "--kernel-filters", "--out", str(self.run_dir),
            "--duration", lifetime), self.folder)
        self.procs["plant"] = spawn("plant", invehicle(
            "sim", "run", "--bus", bus, "--seed", "7", "--duration", lifetime,
            "--report", str(self.folder / "plant.json")), self.folder)
        self.started = time.monotonic()
        self._thread.start()

    def _wait_sockets(self, before: set[str], n: int, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while len(raw_sockets(self.iface) - before) < n:
            if time.monotonic() > deadline:
                raise AssertionError(f"candump not listening on {self.iface}")
            time.sleep(0.1)

    def _drive(self) -> None:
        try:
            runtime = self.procs["runtime"]
            deadline = self.started + self.ready_wait
            while "run folder" not in runtime.err():
                for name in ("runtime", "plant"):
                    if self.procs[name].popen.poll() is not None:
                        raise RuntimeError(f"{name} exited {self.procs[name].popen.returncode}:"
                                           f" {self.procs[name].err()[-2000:]}")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the runtime was not up after {self.ready_wait:.0f} s "
                                       f"(what the VM group's timeout left for it)")
                time.sleep(0.5)
            self.ready_after = time.monotonic() - self.started
            time.sleep(RUN_S)
        except Exception as exc:  # reported by the test; the loop is stopped either way
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            self._stop()

    def _stop(self) -> None:
        """The runtime first (its last command is ENABLE=0), then the plant, then the witness."""
        for name, sig in (("runtime", signal.SIGTERM), ("plant", signal.SIGTERM)):
            proc = self.procs[name].popen
            if proc.poll() is None:
                proc.send_signal(sig)
            try:
                self.rc[name] = proc.wait(timeout=60)
            except Exception:
                self.procs[name].stop()
                self.rc[name] = None
            time.sleep(0.3)  # the last commands reach the witness
        self.procs["candump"].stop()
        self.procs["cantools"].feed(self.capture.read_bytes())

    def wait(self, timeout: float) -> None:
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise AssertionError(f"the closed loop did not end within {timeout:.0f} s")

    def close(self) -> None:
        for proc in self.procs.values():
            proc.stop()
