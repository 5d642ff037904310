"""The runtime and the simulated plant as separate processes on a real vcan interface.

The loop is started early in the session, on its own interface (``vcan1`` by default: the rest
of the group needs a quiet vcan0), and runs in the background while the other tests run; a
thread here stops it once the runtime has been engaged for :data:`ENGAGED_S` seconds (at
least :data:`RUN_S` after it came up, at most :data:`MAX_RUN_S`), and the closed-loop test,
ordered last, only judges what it left behind.

Processes: ``candump -L`` (SteerCmd only, a kernel filter) as the independent witness,
``invehicle sim run`` (the plant, started first; SteerReport1/VehicleVelocity out, SteerCmd
in, its kit checks CRC, counter and timeout; camera frames on an ipc:// stream) and, once the
plant's socket is open, ``invehicle run
--kernel-filters --engage auto`` (reader, state estimator, ONNX model, safety, 50 Hz
commander). ``python -m cantools decode`` starts with the loop (its start-up overlaps) and gets
the capture on its stdin at the end.

What the emulated CPU needs, and only here: the guest runs tens of times slower than the host
(one model step 80-500 ms, one rendered frame 45-65 ms, against 0.5 and 3 ms on the host), so
the plant streams 5 frames a second instead of 20 (``--camera-fps 5``, the same frames taken
less often) at a lower priority than the runtime (:data:`PLANT_NICE`), and the runtime runs with :data:`SAFETY` (input timeouts of 1 s instead of
0.1-0.15 s), ``--max-late 2`` (a frame is aligned even when it arrives 2 s after capture) and
``--max-gap 2`` (the model is not reset between frames 200 ms apart). The kit, its 100 ms
command timeout, the E2E checks and every other safety check are the car's own.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from invehicle.paths import dbc_dir, models_dir

from .helpers import DEADLINE_ENV, Proc, invehicle, raw_sockets, spawn

__all__ = ["ClosedLoop", "RUN_S", "checkpoint", "CMD_ID"]

RUN_S = 12.0  # the least loop after the runtime reports its run folder (s)
ENGAGED_S = 3.0  # the loop stops once the runtime has been engaged this long (s) ...
# ... or this long after it came up, engaged or not (the test then fails). Long, because the
# guest runs at the lowest priority beside the host's own tests: while they keep both cores
# busy the plant stalls for minutes and the runtime's reader falls seconds behind (state_stale),
# and the loop engages only once the host's load lets it run (on a quiet host within 30 s).
MAX_RUN_S = 1200.0
SAFETY = Path(__file__).with_name("emulated_safety.toml")
CAMERA_FPS = 5
# The plant yields the guest's CPU to the runtime under test: when there is not enough for
# both, the plant stalls (its simulated time pauses, the kit's clocks too) and sends less,
# instead of the runtime's reader falling seconds behind a plant that runs on.
PLANT_NICE = 10
# ... and so it reads its SteerCmd frames late, in bursts: an 8 MiB receive buffer keeps every
# one of them while it waits (with the default, about 200 KiB, a niced plant starved by the
# host's tests lost 4,130 of 9,285 in one run), so the kit still judges each frame sent.
PLANT_RCVBUF = 8 << 20
# The runtime's start-up in the emulated guest (imports, the ONNX model, the bus) took 40 s on a
# half-busy host (80-250 s with torch), and takes as long as the host's load makes it: inside
# the VM it is waited for until the group's
# own deadline (the VM timeout, INVEHICLE_VCAN_VM_TIMEOUT) less what the loop and the tests
# need after it; READY_S is the least wait, and the wait where no deadline is known.
READY_S = 420.0
AFTER_S = MAX_RUN_S + 120.0  # the loop's run, stopping it, and the closed-loop test's checks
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
        self.ran_s: float | None = None  # how long the loop ran after the runtime was up
        self.rc: dict[str, int | None] = {}
        self._thread = threading.Thread(target=self._drive, name="closed-loop", daemon=True)

    def start(self) -> None:
        self.procs["cantools"] = spawn("cantools", [
            sys.executable, "-c", _NO_PLOT, "decode", "--single-line", "--no-decode-choices",
            str(dbc_dir() / "dbw.dbc")], self.folder, pipe=True)
        before = raw_sockets(self.iface)
        self.procs["candump"] = spawn("steercmd.log", [
            "candump", "-L", "-r", str(8 << 20), f"{self.iface},{CMD_ID:03X}:7FF"], self.folder)
        self._wait_sockets(before, 1, 120, "candump")
        self.ready_wait = ready_wait_s()
        self.lifetime = str(round(self.ready_wait * 2 + MAX_RUN_S + 300))  # a backstop only
        self._before_plant = raw_sockets(self.iface)
        # The plant first, and the runtime only once the plant's socket is open (in the
        # thread): a command sent before the plant listens is on the bus (candump has it) but
        # never reaches the kit, and in the guest the plant's start-up (the world, the
        # renderer) can take longer than the ONNX runtime's.
        self.procs["plant"] = spawn("plant", ["nice", "-n", str(PLANT_NICE), *invehicle(
            "sim", "run", "--bus", f"socketcan:{self.iface},rcvbuf={PLANT_RCVBUF}",
            "--seed", "7", "--duration", self.lifetime,
            "--camera-out", self.camera, "--camera-fps", str(CAMERA_FPS), "--size", "320x240",
            "--report", str(self.folder / "plant.json"))], self.folder)
        self._thread.start()

    def _start_runtime(self) -> None:
        self._wait_sockets(self._before_plant, 1, self.ready_wait, "the plant")
        self.procs["runtime"] = spawn("runtime", invehicle(
            "run", "--bus", f"socketcan:{self.iface}", "--camera", self.camera,
            "--checkpoint", str(self.model),
            "--engage", "auto", "--kernel-filters", "--out", str(self.run_dir),
            "--safety", str(SAFETY), "--max-late", "2", "--max-gap", "2",
            # the default scheduling (phase lock, early ticks): the gap check
            # (helpers.check_commander_gaps) credits each tick's recorded early start and the
            # lock's recorded move of its grid time
            "--duration", self.lifetime), self.folder)
        self.started = time.monotonic()

    def _wait_sockets(self, before: set[str], n: int, timeout: float, who: str) -> None:
        deadline = time.monotonic() + timeout
        while len(raw_sockets(self.iface) - before) < n:
            if time.monotonic() > deadline:
                raise AssertionError(f"{who} not listening on {self.iface} after {timeout:.0f} s")
            plant = self.procs.get("plant")
            if plant is not None and plant.popen.poll() is not None:
                raise AssertionError(f"the plant exited {plant.popen.returncode}: "
                                     f"{plant.err()[-2000:]}")
            time.sleep(0.1)

    def _drive(self) -> None:
        try:
            self._start_runtime()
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
            up = time.monotonic()
            while (elapsed := time.monotonic() - up) < MAX_RUN_S:
                if elapsed >= RUN_S and self.engaged_s() >= ENGAGED_S:
                    break
                for name in ("runtime", "plant"):
                    if self.procs[name].popen.poll() is not None:
                        raise RuntimeError(f"{name} exited {self.procs[name].popen.returncode}:"
                                           f" {self.procs[name].err()[-2000:]}")
                time.sleep(0.5)
            self.ran_s = time.monotonic() - up
        except Exception as exc:  # reported by the test; the loop is stopped either way
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            self._stop()

    def engaged_s(self) -> float:
        """Engaged time so far, from the runtime's summary.json (replaced atomically every
        second); 0 while there is none yet."""
        try:
            return float(json.loads((self.run_dir / "summary.json").read_text())["engaged_s"])
        except (OSError, ValueError, KeyError, TypeError):
            return 0.0

    def _stop(self) -> None:
        """The runtime first (its last command is ENABLE=0), then the plant, then the witness."""
        for name, sig in (("runtime", signal.SIGTERM), ("plant", signal.SIGTERM)):
            if name not in self.procs:  # the runtime, when the plant never came up
                continue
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
