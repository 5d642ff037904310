"""Guest-side helpers of the vcan tests: start bus processes, know when they listen, compare logs.

A process "listens" once its raw CAN socket is bound to the interface, which the kernel shows in
``/proc/net/can/rcvlist_*`` (one line per receive filter, the socket in the ``userdata``
column). Waiting for that instead of sleeping makes the tests independent of how slowly the
emulated guest starts Python: frames sent before the socket exists would be lost; frames sent
after it is bound queue in the socket even if the process has not called recv yet.
"""

from __future__ import annotations

import functools
import os
import re
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from invehicle.bus.logio import LogReader

__all__ = ["raw_sockets", "Proc", "spawn", "start_listening", "invehicle", "run", "Frame", "read_frames",
           "frame_keys", "first_mismatch", "timing", "timing_text", "SOCKET_WAIT_S",
           "TOLERANCE", "check_timing", "cantools_line", "cantools_signals"]

SOCKET_WAIT_S = 180.0  # a Python CLI starts in 5-30 s in the emulated guest, depending on load
_RCVLISTS = Path("/proc/net/can")
# Timing tolerances of played logs, as (drift, p50, p99) in seconds (see :func:`timing`), for
# the two players in the emulated guest; the figures measured there, with the 2-core host at
# load average 1-8 (2026-12-12), are in the comments and in docs/vcan.md. Both players schedule
# on absolute deadlines, so they do not drift even when single frames are late. Single frames
# wait whenever the host preempts the guest's vCPU (up to ~0.3 s here). invehicle replay
# parses and sends in Python at 300-1,200 frames/s flat out in the guest, so its frames run
# late in bursts where canplayer's do not; on real hardware both are within milliseconds
# (tests/bus/test_replay.py measures the player's drift precisely, on the host).
TOLERANCE = {
    "canplayer": (0.10, 0.05, 0.50),  # measured: p50 0.3-5 ms, p99 4-190 ms
    "invehicle replay": (1.00, 0.25, 2.00),  # at speed 0.1: p50 4-165 ms, p99 29-525 ms
}


def raw_sockets(iface: str) -> set[str]:
    """Sockets with a receive filter on ``iface`` right now (kernel ``userdata`` ids)."""
    found: set[str] = set()
    for path in _RCVLISTS.glob("rcvlist_*"):
        for line in path.read_text().splitlines():
            cols = line.split()
            if len(cols) >= 5 and cols[0] == iface:
                found.add(cols[4])
    return found


@dataclass
class Proc:
    """A started process with its output files; stopped only by its own PID."""

    name: str
    popen: subprocess.Popen
    stdout: Path
    stderr: Path
    started: float

    def wait(self, timeout: float) -> int:
        """Exit status; a process still running after ``timeout`` s is stopped and reported."""
        try:
            return self.popen.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            raise AssertionError(f"{self.name} did not finish within {timeout:.0f} s; "
                                 f"stderr: {self.err()[-2000:]}") from None

    def feed(self, data: bytes) -> threading.Thread:
        """Write ``data`` to the process's stdin pipe and close it, from a thread (a full pipe
        must not block the test while the process is still starting)."""
        assert self.popen.stdin is not None, f"{self.name} was not started with pipe=True"

        def write() -> None:
            with self.popen.stdin:
                self.popen.stdin.write(data)
        thread = threading.Thread(target=write, name=f"feed-{self.name}", daemon=True)
        thread.start()
        return thread

    def stop(self) -> None:
        """SIGTERM (candump and invehicle record then flush their files), SIGKILL if ignored."""
        if self.popen.poll() is None:
            if self.popen.stdin is not None:
                self.popen.stdin.close()
            os.kill(self.popen.pid, signal.SIGTERM)
            try:
                self.popen.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.kill(self.popen.pid, signal.SIGKILL)
                self.popen.wait()

    def out(self) -> str:
        return self.stdout.read_text(errors="replace")

    def err(self) -> str:
        return self.stderr.read_text(errors="replace")


def spawn(name: str, cmd: list[str], folder: Path, stdin: Path | None = None,
          pipe: bool = False) -> Proc:
    """Start ``cmd`` with its output in ``folder``: stdout in ``name`` if it has a suffix
    (``candump.log``: readable as a log), else ``name.out``; stderr in ``<stem>.err``.

    ``stdin``: a file to read; ``pipe``: a pipe instead, to feed later with :meth:`Proc.feed`
    (so a slow-starting reader can start before its input exists).
    """
    out = folder / (name if "." in name else f"{name}.out")
    err = folder / f"{out.stem}.err"
    with open(out, "w") as fo, open(err, "w") as fe, \
            (open(stdin) if stdin else open(os.devnull)) as fi:
        popen = subprocess.Popen(cmd, stdout=fo, stderr=fe,
                                 stdin=subprocess.PIPE if pipe else fi)
    return Proc(out.stem, popen, out, err, time.monotonic())


def start_listening(procs: Sequence[tuple[str, list[str]]], iface: str,
                    folder: Path) -> list[Proc]:
    """Start every command, then wait until each has bound one more raw socket on ``iface``.

    Started together, so their (slow, emulated) start-ups overlap on the guest's vCPUs.
    """
    before = raw_sockets(iface)
    started = [spawn(name, cmd, folder) for name, cmd in procs]
    deadline = time.monotonic() + SOCKET_WAIT_S
    while len(raw_sockets(iface) - before) < len(started):
        dead = [p for p in started if p.popen.poll() is not None]
        if dead or time.monotonic() > deadline:
            for p in started:
                p.stop()
            what = (f"{dead[0].name} exited {dead[0].popen.returncode}: {dead[0].err()[-2000:]}"
                    if dead else f"not listening on {iface} after {SOCKET_WAIT_S:.0f} s")
            raise AssertionError(f"starting {[p.name for p in started]}: {what}")
        time.sleep(0.1)
    return started


def invehicle(*args: str) -> list[str]:
    """The ``invehicle`` command of this venv (the console script users run)."""
    return [str(Path(sys.executable).parent / "invehicle"), *args]


def run(cmd: list[str], timeout: float, **kwargs) -> subprocess.CompletedProcess:
    """Run to completion; a non-zero exit fails the test with the command's stderr."""
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kwargs)
    assert proc.returncode == 0, f"{cmd} exited {proc.returncode}: {proc.stderr[-3000:]}"
    return proc


@dataclass(frozen=True)
class Frame:
    """One frame as read back from a log: what must survive any tool unchanged."""

    t: float
    channel: str
    can_id: int
    extended: bool
    remote: bool
    dlc: int
    data: bytes


def read_frames(path: Path | str) -> list[Frame]:
    """Every frame of a log through the project's LogReader; a bad line fails the test.

    Cached per file and modification time: several tests compare against the same capture,
    and parsing costs ~0.3 ms a frame in the emulated guest.
    """
    stat = Path(path).stat()
    return list(_read_frames(str(path), stat.st_mtime_ns, stat.st_size))


@functools.lru_cache(maxsize=16)
def _read_frames(path: str, _mtime_ns: int, _size: int) -> tuple[Frame, ...]:
    reader = LogReader(path)
    frames = [Frame(m.timestamp, str(m.channel), m.arbitration_id, m.is_extended_id,
                    m.is_remote_frame, m.dlc, bytes(m.data)) for m in reader]
    assert reader.problem_count == 0, [str(p) for p in reader.problems[:5]]
    return tuple(frames)


def frame_keys(frames: Sequence[Frame]) -> list[tuple[int, bool, bool, int, bytes]]:
    """What exact frame equality compares: ID, format, remote flag, DLC and payload, in order."""
    return [(f.can_id, f.extended, f.remote, f.dlc, f.data) for f in frames]


def first_mismatch(sent: Sequence[Frame], got: Sequence[Frame]) -> str:
    """'' when both carry the same frames in the same order, else where they part (short).

    A plain ``==`` assertion would make pytest diff two lists of ~20,000 frames, which takes
    minutes in the emulated guest.
    """
    a, b = frame_keys(sent), frame_keys(got)
    if a == b:
        return ""
    i = next((k for k, (x, y) in enumerate(zip(a, b, strict=False)) if x != y),
             min(len(a), len(b)))
    return (f"{len(a)} frames vs {len(b)}; first difference at frame {i}: "
            f"{a[i] if i < len(a) else None} vs {b[i] if i < len(b) else None}")


def timing(sent: Sequence[Frame], got: Sequence[Frame], speed: float = 1.0) -> dict[str, float]:
    """How the received timeline follows the logged one played at ``speed`` (seconds).

    A frame's offset is its receive time minus its log time / speed, less the median offset:
    the constant latency (start-up, the first frame's own delay) is taken out, what remains is
    how early (negative) or late each frame was against the typical one. ``drift`` is the
    drift: the median offset of the last 5% of frames less that of the first 5% (a median, so
    one frame held up by the host does not count as drift); ``p50``/``p99``/``max`` describe
    |offset|.
    """
    assert len(sent) == len(got) and sent
    t0, r0 = sent[0].t, got[0].t
    raw = [(g.t - r0) - (s.t - t0) / speed for s, g in zip(sent, got, strict=True)]
    typical = statistics.median(raw)
    offsets = [o - typical for o in raw]
    edge = max(1, len(offsets) // 20)
    magnitude = sorted(abs(o) for o in offsets)
    return {"drift": statistics.median(offsets[-edge:]) - statistics.median(offsets[:edge]),
            "p50": statistics.median(magnitude),
            "p99": magnitude[int(0.99 * (len(magnitude) - 1))], "max": magnitude[-1],
            "log_span": sent[-1].t - t0, "bus_span": got[-1].t - r0}


def timing_text(t: dict[str, float]) -> str:
    """One line of :func:`timing`'s figures in ms, for the summary."""
    return (f"drift {t['drift'] * 1e3:+.1f} ms, |offset| p50 {t['p50'] * 1e3:.1f} ms, "
            f"p99 {t['p99'] * 1e3:.1f} ms, max {t['max'] * 1e3:.1f} ms")


def check_timing(player: str, t: dict[str, float]) -> None:
    """Fail unless :func:`timing`'s figures are within ``player``'s :data:`TOLERANCE`."""
    span, p50, p99 = TOLERANCE[player]
    assert abs(t["drift"]) <= span, f"{player}: drift beyond {span} s: {t}"
    assert t["p50"] <= p50, f"{player}: median offset beyond {p50} s: {t}"
    assert t["p99"] <= p99, f"{player}: 99th-percentile offset beyond {p99} s: {t}"


_CANTOOLS = re.compile(r"^\((?P<t>[\d.]+)\)\s+\S+\s+(?P<wire>\S+)(?:\s+[RT])?\s+::\s+"
                       r"(?P<name>\w+)\((?P<sigs>.*)\)$")


def cantools_line(line: str) -> re.Match | None:
    """One line of ``cantools decode --single-line``: t, wire (ID#DATA), name and sigs."""
    return _CANTOOLS.match(line)


def cantools_signals(text: str) -> dict[str, float]:
    """``ANGLE: 1.5 deg, RC: 2`` (``--no-decode-choices``) -> {"ANGLE": 1.5, "RC": 2.0}."""
    out = {}
    for item in text.split(", "):
        name, _, value = item.partition(": ")
        out[name] = float(value.split()[0])
    return out
